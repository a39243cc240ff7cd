//! Every file reader survives 100 000+ mutated inputs without a panic: the config parser and
//! the KP model file. (The MCAP reader has its own in sma-recorder.)

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// Byte-level and token-level mutations of a valid input.
pub fn mutate(rng: &mut Xoshiro256PlusPlus, base: &[u8], tokens: &[&[u8]]) -> Vec<u8> {
    let mut v = base.to_vec();
    for _ in 0..rng.random_range(1..6) {
        if v.is_empty() {
            v.push(b'x');
        }
        let i = rng.random_range(0..v.len());
        match rng.random_range(0..6) {
            0 => v[i] = rng.random(),
            1 => {
                v.remove(i);
            }
            2 => v.insert(i, rng.random()),
            3 => {
                let t = tokens[rng.random_range(0..tokens.len())];
                for (k, b) in t.iter().enumerate() {
                    v.insert((i + k).min(v.len()), *b);
                }
            }
            4 => {
                let j = rng.random_range(i..v.len().min(i + 40) + 1).min(v.len());
                v.drain(i..j);
            }
            _ => {
                let j = rng.random_range(0..v.len());
                v.swap(i, j);
            }
        }
    }
    v
}

#[test]
fn config_parser_survives_100k_mutated_configs() {
    let base = sma_settings::scenario::find("fish-wave").unwrap().config().to_toml();
    let tokens: &[&[u8]] =
        &[b"nan", b"inf", b"-1", b"1e308", b"[[channel]]\nindex = 99\n", b"\"", b"[", b"=", b"\n[rig]\n", b"0", b"k = 1", b"-9e9"];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
    let (mut ok, mut err) = (0, 0);
    for _ in 0..100_000 {
        let m = mutate(&mut rng, base.as_bytes(), tokens);
        let text = String::from_utf8_lossy(&m);
        let r = std::panic::catch_unwind(|| sma_settings::Config::parse(&text, "fuzz.toml", std::path::Path::new("/nonexistent")));
        match r {
            Ok(Ok(c)) => {
                ok += 1;
                // a config that validates must also build every channel's law
                for ch in 0..c.run.channels {
                    c.law_params(ch).validate().expect("validated config builds its law");
                }
            }
            Ok(Err(e)) => {
                err += 1;
                assert!(e.to_string().starts_with("fuzz.toml: "), "error names the file: {e}");
            }
            Err(_) => panic!("the config parser panicked on:\n{text}"),
        }
    }
    println!("{ok} accepted, {err} rejected with a message");
    assert!(err > 50_000 && ok > 100);
}

#[test]
fn model_file_reader_survives_100k_mutated_models() {
    let mf = sma_law::model_file::ModelFile {
        s_min: -10.0,
        s_max: 60.0,
        k: 13,
        operator_range: sma_law::OperatorRange::Unit,
        bias: 0.0,
        weights: (0..91).map(|i| i as f64 * 1e-4).collect(),
    };
    let base = serde_json::to_vec(&mf).unwrap();
    let tokens: &[&[u8]] = &[b"-1", b"1e999", b"null", b"\"signed\"", b"[", b"]", b",", b"\"k\":1", b"\"k\":65", b"NaN"];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    let mut built = 0;
    for _ in 0..100_000 {
        let m = mutate(&mut rng, &base, tokens);
        let r = std::panic::catch_unwind(|| {
            serde_json::from_slice::<sma_law::model_file::ModelFile>(&m).ok().and_then(|f| f.to_model().ok()).map(|mut model| {
                // a model that builds must also evaluate and invert
                let y = model.update(30.0);
                let t = model.inverse(y);
                assert!(y.is_finite() && t.is_finite());
            })
        });
        match r {
            Ok(Some(())) => built += 1,
            Ok(None) => {}
            Err(_) => panic!("the model reader panicked on: {}", String::from_utf8_lossy(&m)),
        }
    }
    println!("{built} mutated models built and evaluated");
}
