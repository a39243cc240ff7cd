//! ctrl-proc asked for a controller instance the configuration does not have (a unit file
//! out of step with the config): it stops before it commands anything, naming the key.

use sma_runtime::startup;
use std::ffi::OsStr;

#[test]
fn an_instance_the_config_lacks_stops_it_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    // the built-in fig11 scenario has one controller instance
    let args = ["--instance", "3"].map(OsStr::new);
    let r = startup::start(env!("CARGO_BIN_EXE_ctrl-proc"), "instance", dir.path(), &args);
    r.assert_refused("instance 3 of 1", &["--instance 3", "pipeline.ctrl_instances"]);
}
