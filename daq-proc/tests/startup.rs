//! daq-proc started the way its systemd unit starts it, on a configuration it cannot run:
//! it stops before it samples anything, says which file and key, and leaves no shared memory.

use sma_runtime::startup;
use std::ffi::OsStr;

#[test]
fn a_bad_key_in_the_config_stops_it_naming_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rig.toml");
    std::fs::write(&cfg, "[run]\nrate_hz = -1000.0\n").unwrap();
    let args = [OsStr::new("--config"), cfg.as_os_str()];
    let r = startup::start(env!("CARGO_BIN_EXE_daq-proc"), "key", dir.path(), &args);
    r.assert_refused("a negative rate", &["rig.toml", "run.rate_hz"]);
}
