//! The configured zstd level reaches the compressor, negative ("fast") levels included.

mod synth;

use std::collections::BTreeMap;

/// Write `ticks` ticks of synthetic traffic at `level`; (file bytes, message data bytes).
fn record(dir: &std::path::Path, level: i32, ticks: u64) -> (u64, u64) {
    let p = dir.join(format!("level{level}.mcap"));
    let mut r = sma_recorder::Recorder::create_with(&p, BTreeMap::new(), level).unwrap();
    let topics = synth::Topics::add(&mut r);
    let mut traffic = synth::Traffic::new(7, 10_000.0);
    for k in 0..ticks {
        topics.write(&mut r, traffic.tick(k));
    }
    let raw = r.message_bytes;
    r.finish().unwrap();
    // an independent check that every message reads back
    let bytes = std::fs::read(&p).unwrap();
    let mut n = 0u64;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        m.unwrap();
        n += 1;
    }
    assert_eq!(n, 5 * ticks, "level {level}: every message reads back");
    (bytes.len() as u64, raw)
}

/// mcap 0.26 takes the level as a u32 and casts it back to i32 for zstd. If a release
/// clamped or rejected it instead, level -5 would come out as level 0 (zstd's default, 3)
/// or fail, and its file would be no bigger than level 1's: here it must be bigger than
/// level 1's, and level 1's bigger than level 9's, while every level still compresses.
#[test]
fn a_fast_level_reaches_zstd() {
    let dir = std::env::temp_dir().join(format!("rec-level-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (fast, raw) = record(&dir, -5, 2000);
    let (one, _) = record(&dir, 1, 2000);
    let (nine, _) = record(&dir, 9, 2000);
    eprintln!("message data {raw} B; file at level -5: {fast} B, 1: {one} B, 9: {nine} B");
    assert!(fast > one, "level -5 ({fast} B) must compress less than level 1 ({one} B)");
    assert!(one > nine, "level 1 ({one} B) must compress less than level 9 ({nine} B)");
    assert!(fast < raw * 9 / 10, "level -5 still compresses: {fast} B of {raw} B");
    std::fs::remove_dir_all(&dir).unwrap();
}
