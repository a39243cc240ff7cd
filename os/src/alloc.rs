//! The global allocator every pipeline process installs: it counts heap allocations, and once
//! a process arms it for its tick loop ([`arm_pool`]) it serves small allocations from a
//! preallocated, lock-free pool of fixed blocks instead of the heap.
//!
//! Why: iceoryx2 0.10 allocates on its own inside the tick path (`Publisher::loan_uninit`
//! creates one `Rc` per sample, `ChunkMutSharedState::new`, and `Subscriber::receive` does so
//! now and then). Those allocations cannot be removed from outside the library, so the tick
//! path takes them from this pool: O(1), no lock, no system call, memory that `mlockall`
//! already locked. This is the same answer real-time frameworks give (OROCOS uses TLSF).
//!
//! What is counted:
//! - [`allocations`]: every call into the system allocator. A tick loop must add none after
//!   its warm-up; the processes report it as `loop_allocs` and the tests assert 0.
//! - [`pool_allocations`]: blocks handed out by the pool (bounded by the pool's size, returned
//!   on free), reported as `loop_pool_allocs`.
//!
//! A pool that runs dry falls back to the system allocator, which [`allocations`] then shows.
//!
//! A helper thread that does I/O off the tick path (ctrl-proc's model saver) calls
//! [`exempt_this_thread`]: its allocations go to the system allocator uncounted, so the
//! counts stay those of the tick loop's thread. A process whose libraries start threads it
//! cannot reach (bridge-proc's network engines) calls [`count_only_this_thread`] from its
//! loop's thread instead: every other thread is then exempt.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// Size of one pool block (bytes).
pub const BLOCK: usize = 256;
/// Number of pool blocks.
pub const BLOCKS: usize = 4096;

#[repr(C, align(64))]
struct Blocks(UnsafeCell<[[u8; BLOCK]; BLOCKS]>);
// SAFETY: a block is owned by exactly one holder between pop and push; the free list is
// lock-free and tagged against ABA.
unsafe impl Sync for Blocks {}

static POOL: Blocks = Blocks(UnsafeCell::new([[0; BLOCK]; BLOCKS]));
/// Free-list link of each block: index + 1 of the next free block, 0 = none.
static NEXT: [AtomicU32; BLOCKS] = [const { AtomicU32::new(0) }; BLOCKS];
/// Head of the free list: (tag << 32) | (index + 1); 0 in the low half = empty.
static HEAD: AtomicU64 = AtomicU64::new(0);
static ARMED: AtomicBool = AtomicBool::new(false);
static SYS: AtomicU64 = AtomicU64::new(0);
static POOLED: AtomicU64 = AtomicU64::new(0);

static ONLY_MARKED: AtomicBool = AtomicBool::new(false);

thread_local! {
    // const-initialised, no destructor: safe to read from inside the allocator
    static EXEMPT: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    static MARKED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Take this thread's allocations out of the counts and the pool (helper threads only).
pub fn exempt_this_thread() {
    EXEMPT.with(|e| e.set(true));
}

/// Count (and serve from the pool) this thread's allocations only: every other thread of
/// the process, started before or after, is exempt.
pub fn count_only_this_thread() {
    MARKED.with(|m| m.set(true));
    ONLY_MARKED.store(true, Ordering::Relaxed);
}

#[inline]
fn exempt() -> bool {
    EXEMPT.try_with(|e| e.get()).unwrap_or(false) || (ONLY_MARKED.load(Ordering::Relaxed) && !MARKED.try_with(|m| m.get()).unwrap_or(false))
}

fn base() -> usize {
    POOL.0.get() as usize
}

#[inline]
fn in_pool(p: *mut u8) -> Option<usize> {
    let a = p as usize;
    let b = base();
    if a >= b && a < b + BLOCK * BLOCKS {
        Some((a - b) / BLOCK)
    } else {
        None
    }
}

#[inline]
fn push(i: usize) {
    loop {
        let h = HEAD.load(Ordering::Acquire);
        NEXT[i].store(h as u32, Ordering::Relaxed);
        let new = ((h >> 32).wrapping_add(1) << 32) | (i as u64 + 1);
        if HEAD.compare_exchange_weak(h, new, Ordering::AcqRel, Ordering::Acquire).is_ok() {
            return;
        }
    }
}

#[inline]
fn pop() -> Option<usize> {
    loop {
        let h = HEAD.load(Ordering::Acquire);
        let idx = (h & 0xffff_ffff) as usize;
        if idx == 0 {
            return None;
        }
        let next = NEXT[idx - 1].load(Ordering::Relaxed) as u64;
        let new = ((h >> 32).wrapping_add(1) << 32) | next;
        if HEAD.compare_exchange_weak(h, new, Ordering::AcqRel, Ordering::Acquire).is_ok() {
            return Some(idx - 1);
        }
    }
}

/// Start serving small allocations from the pool (call once, before the tick loop; after
/// mlockall, so the pool's pages are locked too). Idempotent.
pub fn arm_pool() {
    if ARMED.swap(true, Ordering::SeqCst) {
        return;
    }
    for i in (0..BLOCKS).rev() {
        // SAFETY: touching our own static memory to fault it in.
        unsafe { (*POOL.0.get())[i][0] = 0 };
        push(i);
    }
}

/// The allocator: `#[global_allocator] static A: sma_os::alloc::Counting = sma_os::alloc::Counting;`
pub struct Counting;

#[inline]
fn fits(l: &Layout) -> bool {
    l.size() <= BLOCK && l.align() <= 64
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if exempt() {
            // SAFETY: forwarded unchanged to the system allocator.
            return unsafe { System.alloc(l) };
        }
        if ARMED.load(Ordering::Relaxed) && fits(&l) {
            if let Some(i) = pop() {
                POOLED.fetch_add(1, Ordering::Relaxed);
                return (base() + i * BLOCK) as *mut u8;
            }
        }
        SYS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        // SAFETY: `alloc` returns a block of at least `l.size()` bytes.
        let p = unsafe { self.alloc(l) };
        if !p.is_null() {
            // SAFETY: as above.
            unsafe { std::ptr::write_bytes(p, 0, l.size()) };
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        match in_pool(p) {
            Some(i) => push(i),
            // SAFETY: not ours, so it came from the system allocator.
            None => unsafe { System.dealloc(p, l) },
        }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        match in_pool(p) {
            Some(i) => {
                if n <= BLOCK {
                    return p;
                }
                // SAFETY: a layout of the new size with the old alignment is valid (GlobalAlloc contract).
                let new_l = unsafe { Layout::from_size_align_unchecked(n, l.align()) };
                SYS.fetch_add(1, Ordering::Relaxed);
                // SAFETY: fresh system block, copy the old contents, free the pool block.
                let q = unsafe { System.alloc(new_l) };
                if !q.is_null() {
                    unsafe { std::ptr::copy_nonoverlapping(p, q, l.size().min(n)) };
                    push(i);
                }
                q
            }
            None => {
                if !exempt() {
                    SYS.fetch_add(1, Ordering::Relaxed);
                }
                // SAFETY: a system block.
                unsafe { System.realloc(p, l, n) }
            }
        }
    }
}

/// Calls into the system allocator so far (only meaningful where [`Counting`] is installed).
pub fn allocations() -> u64 {
    SYS.load(Ordering::Relaxed)
}

/// Blocks handed out by the pool so far.
pub fn pool_allocations() -> u64 {
    POOLED.load(Ordering::Relaxed)
}
