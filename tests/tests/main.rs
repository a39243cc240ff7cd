//! The multi-process integration tests, one module per capability (run one with
//! `cargo test --release -p sma-tests --test integration MODULE::`).

mod batched_law;
mod bench;
mod calibrate;
mod deploy;
mod disturbances;
mod docs;
mod drills;
mod faults;
mod live;
mod matrix;
mod paper_cases;
mod pipeline;
mod privileges;
mod recording;
mod safety;
mod soak;
