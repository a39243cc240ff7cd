//! The MCAP reader (replay, recover) survives 100 000 mutated recordings without a panic.

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use sma_wire::DaqFrame;
use std::collections::BTreeMap;

/// 100 000 mutations (byte overwrites, bit flips, truncations) of a small recording. The mcap
/// 0.26 reader sizes allocations from lengths inside records and aborted the process on
/// corrupted ones (8.4e18 bytes asked for); `safe_prefix` now checks every record's
/// variable-length fields, inside chunks too, before the crate sees them.
/// `FUZZ_DUMP=1` leaves the input being read in /tmp/fuzz-last.mcap (for a crash).
#[test]
fn recording_reader_survives_100k_mutated_files() {
    let dir = std::env::temp_dir().join(format!("rec-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("base.mcap");
    let mut r = sma_recorder::Recorder::create(&p, BTreeMap::from([("config_toml".into(), "x".into())])).unwrap();
    let ch = r.channel::<DaqFrame>("/daq").unwrap();
    let mut f = DaqFrame::zeroed();
    for k in 0..20u64 {
        f.seq = k;
        r.write(ch, k as u32, k, &f).unwrap();
    }
    r.finish().unwrap();
    let base = std::fs::read(&p).unwrap();
    assert!(sma_recorder::read::Recording::from_bytes(&base, &p).is_ok(), "the unmutated file reads");
    let q = dir.join("m.mcap");
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    let (mut ok, mut bad) = (0, 0);
    for _ in 0..100_000 {
        let mut v = base.clone();
        for _ in 0..rng.random_range(1..4) {
            let i = rng.random_range(0..v.len());
            match rng.random_range(0..3) {
                0 => v[i] = rng.random(),
                1 => v.truncate(i.max(1)),
                _ => v[i] ^= 1 << rng.random_range(0..8),
            }
        }
        if std::env::var_os("FUZZ_DUMP").is_some() {
            std::fs::write("/tmp/fuzz-last.mcap", &v).unwrap();
        }
        match std::panic::catch_unwind(|| sma_recorder::read::Recording::from_bytes(&v, &q)) {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(_)) => bad += 1,
            Err(_) => panic!("the recording reader panicked on a mutated file"),
        }
    }
    println!("{ok} read, {bad} refused with a message");
    std::fs::remove_dir_all(&dir).unwrap();
}
