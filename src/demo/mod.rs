//! `rovctl demo`: the main job on the built-in plant, in one command.
//!
//! It starts the built-in plant (`rovctl sim`) and the daemon (`rovctl run`) as child processes of the
//! current executable, on free loopback UDP ports, speaking real MAVLink to each other; arms the plant
//! and flies a scripted mission through the daemon's operator interface, as a ground station would:
//! dive to 2 m, a 4 m square at constant depth with a 90° heading change at each corner, back over
//! the start, surface. It judges progress from the plant's own telemetry, shows a live line on stderr,
//! and ends with a summary table, `summary.json`, `samples.csv` and PNG plots in its output folder.
//!
//! | module | what |
//! |---|---|
//! | [`mission`] | waypoints, the reached test (error < tolerance held for 2 s), leg timeouts |
//! | [`setup`] | output folder, free ports, the daemon's config for the run |
//! | [`children`] | the child processes: SIGTERM, grace, SIGKILL; own process group; PDEATHSIG |
//! | [`gcs`] | the demo as a ground station on the plant's link (255/190): arm, rates, params |
//! | [`observe`] | telemetry and daemon status → latest values, samples, events (failsafes) |
//! | [`record`] | samples, CSV, energy ∫ V·I dt, percentiles |
//! | [`summary`] | per-leg figures, the table, `summary.json` |
//! | [`progress`] | the live line |
//! | [`plot`] | PNGs (feature `plots`) |
//! | [`run`] | the run: start, fly, stop, check, write |
//!
//! Exit status (in `cli::demo`): 0 only when every waypoint was reached within tolerance, no failsafe
//! or fault occurred, and after the daemon's SIGTERM the plant showed 1500 µs on all eight outputs
//! with SERVO1..8_FUNCTION back to what they were before the daemon started.

pub mod children;
pub mod gcs;
pub mod mission;
pub mod observe;
#[cfg(feature = "plots")]
pub mod plot;
pub mod progress;
pub mod record;
pub mod run;
pub mod setup;
pub mod soak;
pub mod summary;

pub use mission::{MissionKind, MissionSettings};
pub use progress::LiveMode;
pub use run::{run, Controller, DemoOptions, StopSignal};
pub use summary::Summary;
