//! The daemon: the 20 Hz loop, failsafes, start-up and shutdown. (Being written.)

pub mod state_file;
pub mod stats;
pub mod supervisor;
