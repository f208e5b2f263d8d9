//! The output check on ArduSub's real traffic: `station-keeping.tlog` (ArduSub SITL with rovctl's
//! deadman script, 129 s: 7.5 s disarmed, then 120 s of station keeping; tests/data/ardusub-sitl/README.md)
//! replayed through the daemon's [`OutputMonitor`] with the shipped config's tolerance, limit and
//! window: rovctl's RC_CHANNELS_OVERRIDE as it sent them, ArduSub's SERVO_OUTPUT_RAW as it received
//! them, in recorded order. Legitimate traffic must never come near the fault (the false-positive
//! side); the same traffic with an intruder showing in one report of three must trip (the detector is
//! not blind on it).

use std::path::Path;

use rovctl::config::daemon::{self as daemon_config, Overrides};
use rovctl::link::telemetry::servo_outputs;
use rovctl::link::{Ident, MavMessage, OutputCheck, OutputMonitor};
use rovctl::sim::rc::override_fields;
use rovctl::telemetry::tlog::Reader;

const TLOG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/ardusub-sitl/station-keeping.tlog"
);

const AUTOPILOT: Ident = Ident::new(1, 1);
/// rovctl's overrides go out as the ground station's system (MAV_GCS_SYSID) from rovctl's component.
const OVERRIDE_SOURCE: Ident = Ident::new(255, 191);

enum Event {
    /// Outputs 1..8 as rovctl commanded them (identity channel map, as the daemon sends).
    Sent([u16; 8]),
    /// Outputs 1..8 as SERVO_OUTPUT_RAW (port 0) reported them.
    Seen([u16; 8]),
}

fn events() -> Vec<Event> {
    let mut out = Vec::new();
    for r in Reader::open(TLOG).expect("station-keeping.tlog") {
        let r = r.expect("tlog record");
        let from = Ident::new(r.header.system_id as u8, r.header.component_id);
        match &r.msg {
            MavMessage::RC_CHANNELS_OVERRIDE(d) if from == OVERRIDE_SOURCE => {
                let channels = override_fields(d);
                let mut first8 = [0; 8];
                first8.copy_from_slice(&channels[..8]);
                out.push(Event::Sent(first8))
            }
            MavMessage::SERVO_OUTPUT_RAW(d) if from == AUTOPILOT && d.port == 0 => {
                out.push(Event::Seen(servo_outputs(d).pwm_us))
            }
            _ => {}
        }
    }
    out
}

/// What one replay saw.
#[derive(Debug, Default)]
struct Outcome {
    /// Reports compared (after the first override).
    reports: usize,
    /// Reports whose latest command differed from the one before: ones a stale output would fail.
    discriminating: usize,
    mismatches: usize,
    /// The largest count of the window over the replay.
    worst_window: u32,
    /// Report index (1-based, of those compared) at which the count first reached the limit.
    tripped_at: Option<usize>,
}

/// Replays `events`; `intrude(i)` puts 1800 µs on output 1 of compared report i (1-based).
fn replay(events: &[Event], intrude: impl Fn(usize) -> bool) -> Outcome {
    let cfg = daemon_config::load(
        Some(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rovctl.toml")),
        &Overrides::default(),
    )
    .expect("config/rovctl.toml");
    let limit = cfg.output.servo_mismatch_limit;
    let mut m = OutputMonitor::new(
        cfg.output.servo_tolerance_us,
        cfg.output.servo_mismatch_window,
    );
    let mut o = Outcome::default();
    let (mut last, mut before) = (None, None);
    for e in events {
        match e {
            Event::Sent(pwm) => {
                m.record_sent(pwm);
                before = last;
                last = Some(*pwm);
            }
            Event::Seen(pwm) => {
                let mut seen = *pwm;
                if last.is_some() {
                    o.reports += 1;
                    if intrude(o.reports) {
                        seen[0] = 1800;
                    }
                }
                match m.check(&seen) {
                    OutputCheck::NothingSent => continue,
                    OutputCheck::Match => {}
                    _ => o.mismatches += 1,
                }
                o.discriminating += usize::from(before.is_some() && before != last);
                let n = m.mismatches_in_window();
                o.worst_window = o.worst_window.max(n);
                if n >= limit && o.tripped_at.is_none() {
                    o.tripped_at = Some(o.reports);
                }
            }
        }
    }
    o
}

#[test]
fn sitl_traffic_never_nears_the_fault() {
    let events = events();
    let o = replay(&events, |_| false);
    // 129 s of SERVO_OUTPUT_RAW at 10 Hz; the commands change at nearly every report once armed.
    assert!(o.reports >= 1200, "{o:?}");
    assert!(o.discriminating >= 1100, "{o:?}");
    // On SITL every report equals one of the recent commands (in fact the latest, 15-35 ms after it):
    // not one mismatch, so the window's count stays at 0, far from the limit.
    assert_eq!(o.mismatches, 0, "{o:?}");
    assert_eq!(o.worst_window, 0, "{o:?}");
    assert_eq!(o.tripped_at, None, "{o:?}");
}

#[test]
fn sitl_traffic_with_an_intermittent_intruder_trips() {
    let events = events();
    // From report 200 on (armed and station keeping), output 1 shows 1800 µs in one report of three:
    // never two in a row, so a count of consecutive mismatches would stay at 1. The window counts
    // reports 201, 204, ..., 228: its tenth is report 228.
    let o = replay(&events, |i| i > 200 && i % 3 == 0);
    assert_eq!(o.tripped_at, Some(228), "{o:?}");
}
