//! logger-proc told to record where it cannot write: it refuses to start (a run that
//! cannot be recorded is not started unrecorded), naming the path.

use sma_runtime::startup;
use std::ffi::OsStr;

#[test]
fn an_unwritable_recording_path_stops_it_naming_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("no-such-dir").join("run.mcap");
    let args = [OsStr::new("--record"), rec.as_os_str()];
    let r = startup::start(env!("CARGO_BIN_EXE_logger-proc"), "record", dir.path(), &args);
    r.assert_refused("an unwritable recording", &["no-such-dir", "cannot write there"]);
}
