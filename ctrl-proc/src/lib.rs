//! ctrl-proc's work, independent of the transport: the control tick of one controller
//! instance's channels ([`tick::CtrlTick`]) and the checkpoints of its adapted models.

pub mod checkpoint;
pub mod stage;
pub mod tick;
