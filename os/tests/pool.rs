//! The real-time pool behind the counting allocator.

use sma_os::alloc::{allocations, arm_pool, pool_allocations, BLOCKS};

#[global_allocator]
static A: sma_os::alloc::Counting = sma_os::alloc::Counting;

#[test]
fn small_allocations_come_from_the_pool_and_large_ones_from_the_heap() {
    arm_pool();
    // single test in this binary: nothing else allocates concurrently
    let (h0, p0) = (allocations(), pool_allocations());
    let boxes: Vec<Box<[u8; 64]>> = Vec::with_capacity(1000);
    let (h1, _) = (allocations(), pool_allocations());
    assert_eq!(h1 - h0, 1, "the 64 KB vector is a heap allocation");
    let mut boxes = boxes;
    for i in 0..1000u32 {
        boxes.push(Box::new([(i % 251) as u8; 64]));
    }
    assert_eq!(allocations(), h1, "small boxes never reach the heap");
    assert_eq!(pool_allocations() - p0, 1000);
    for (i, b) in boxes.iter().enumerate() {
        assert!(b.iter().all(|&x| x == (i as u32 % 251) as u8), "block {i} intact");
    }
    // freeing returns blocks: the same 1000 fit again without the heap
    drop(boxes);
    let h2 = allocations();
    let again: Vec<Box<u64>> = (0..1000).map(Box::new).collect();
    assert_eq!(allocations() - h2, 1, "only the vector");
    assert_eq!(again.iter().map(|b| **b).sum::<u64>(), 999 * 1000 / 2);
    drop(again);

    // growing out of a block moves to the heap and keeps the contents
    let mut v: Vec<u8> = Vec::with_capacity(100);
    v.extend(0..100u8);
    let h3 = allocations();
    v.extend(100..=255u8);
    v.extend(0..100u8);
    assert!(allocations() > h3);
    assert!(v[..256].iter().enumerate().all(|(i, &x)| x == i as u8));

    // exhaustion falls back to the heap, visibly
    let h4 = allocations();
    let many: Vec<Box<u32>> = (0..(BLOCKS as u32 + 10)).map(Box::new).collect();
    let heap = allocations() - h4;
    assert!(heap >= 10, "{heap} heap allocations once the pool ran dry");
    assert_eq!(many[BLOCKS + 5].as_ref(), &(BLOCKS as u32 + 5));
}
