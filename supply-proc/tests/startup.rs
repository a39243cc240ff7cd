//! supply-proc told to keep its commands where it cannot write them: it refuses to start,
//! instead of running the whole experiment and losing them at the end.

use sma_runtime::startup;
use std::ffi::OsStr;

#[test]
fn an_unwritable_dump_path_stops_it_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("no-such-dir").join("commands.bin");
    let args = [OsStr::new("--dump-commands"), dump.as_os_str()];
    let r = startup::start(env!("CARGO_BIN_EXE_supply-proc"), "dump", dir.path(), &args);
    r.assert_refused("an unwritable dump", &["--dump-commands", "no-such-dir"]);
}
