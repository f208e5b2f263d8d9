//! rovctl: the onboard control daemon for a BlueROV2 Heavy.
//!
//! The chain, one module per link (see `README.md` and the architecture table there):
//!
//! ```text
//! link ──► estimate ──► control (reference → PID | MPC) ──► actuation (allocate → saturate → T200 PWM)
//!   ▲                                                                     │
//!   └──────────────────── RC_CHANNELS_OVERRIDE (8 PWM) ◄──────────────────┘
//! ```
//!
//! `model` holds the Fossen 6-DOF equations of motion, `sim` a built-in plant that speaks ArduSub's
//! MAVLink, `daemon` the 20 Hz loop and its failsafes, `bench` the in-process closed-loop benchmark and
//! `config` the only code that reads files. Stages are plain value-in, value-out code: time comes in as a
//! value, never from a clock, so everything but `daemon`, `sim` and `link` is deterministic.

pub mod actuation;
pub mod bench;
pub mod config;
pub mod control;
pub mod daemon;
pub mod demo;
pub mod estimate;
pub mod identify;
pub mod link;
pub mod model;
#[cfg(feature = "plots")]
pub mod plot;
pub mod sim;
pub mod telemetry;
