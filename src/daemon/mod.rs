//! The daemon (`rovctl run`): the link to ArduSub, the state estimate, the 20 Hz control loop, eight
//! PWMs out as RC_CHANNELS_OVERRIDE, operator setpoints, the failsafes, start-up and shutdown.
//!
//! | module | what |
//! |---|---|
//! | [`stack`] | the controller stack built from the config before anything touches the vehicle |
//! | [`control`] | one control step: estimate → reference → PID or MPC → allocation → PWM |
//! | [`supervisor`] | the engagement and failsafe state machine (pure, tested without a clock) |
//! | [`core`] | the running daemon as a synchronous state machine: frames and ticks in, PWMs and replies out |
//! | [`params`] | the autopilot parameters rovctl changes: save, set confirmed, restore |
//! | [`state_file`] | the saved originals on disk, for restore after a crash |
//! | [`thrust_memory`] | the thrust-effectiveness estimate kept between runs |
//! | [`stats`] | loop timing windows (p50 / p99 / max) without allocation |
//! | [`run`] | the async driver: start-up, the loop, shutdown, `rovctl neutral` |

pub mod battery;
pub mod control;
pub mod core;
pub mod params;
pub mod run;
pub mod stack;
pub mod state_file;
pub mod stats;
pub mod supervisor;
pub mod surface;
pub mod thrust_memory;
