//! docs/configuration.md documents every key a configuration can hold: each dotted key of
//! the default configuration and of every built-in scenario (which between them use every
//! reference kind but a CSV file) must appear in it, in backticks (or, for a section, as
//! its TOML header).

use std::collections::BTreeSet;

fn keys(v: &toml::Value, path: &str, out: &mut BTreeSet<String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                out.insert(p.clone());
                keys(v, &p, out);
            }
        }
        toml::Value::Array(a) => {
            for v in a.iter().filter(|v| v.is_table()) {
                keys(v, path, out);
            }
        }
        _ => {}
    }
}

#[test]
fn every_configuration_key_is_documented() {
    let doc_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/configuration.md");
    let doc = std::fs::read_to_string(doc_path).expect("docs/configuration.md");
    let mut all = BTreeSet::new();
    let mut cfgs = vec![sma_settings::Config::default()];
    cfgs.extend(sma_settings::scenario::SCENARIOS.iter().map(|s| s.config()));
    for c in &cfgs {
        let v: toml::Value = toml::from_str(&c.to_toml()).unwrap();
        keys(&v, "", &mut all);
    }
    assert!(all.len() > 50, "only {} keys found", all.len());
    // a key in backticks, or a section as its TOML header (`## [run]`, `## [[channel]]`)
    let missing: Vec<_> = all.iter().filter(|k| !doc.contains(&format!("`{k}`")) && !doc.contains(&format!("[{k}]"))).collect();
    assert!(missing.is_empty(), "{} keys not in docs/configuration.md: {missing:?}", missing.len());
}
