//! The estimator on ArduSub's real telemetry: `station-keeping.tlog` (ArduSub SITL, 129 s: 7.5 s
//! disarmed at the surface, then station keeping at 1.5 m with the PID and the MPC; see
//! tests/data/ardusub-sitl/README.md) replayed through the daemon's own [`Core`], frame by frame at
//! the recorded receive times, with rovctl's ticks where it sent its overrides. Only the autopilot's
//! frames are fed (the operator's commands and rovctl's own frames do not reach the estimator), so
//! the estimator sees exactly what the daemon's estimator saw, through the same decoding.
//!
//! The figures asserted come from χ² tables and the recording, not from this code's output: a
//! consistent filter has a mean normalised innovation squared (NIS) equal to the measurement's
//! dimension and about 1 % of samples beyond the χ² 99 % point.

use std::path::Path;

use rovctl::config::daemon::{self as daemon_config, Overrides};
use rovctl::daemon::control::{ControllerKind, Controllers};
use rovctl::daemon::core::{Core, LinkId};
use rovctl::daemon::stack;
use rovctl::estimate::NisStats;
use rovctl::link::dialect::MavModeFlag;
use rovctl::link::{Auth, Frame, Ident, MavMessage};
use rovctl::telemetry::tlog::{Reader, Record};

const TLOG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/ardusub-sitl/station-keeping.tlog"
);

/// ArduSub in the recording.
const AUTOPILOT: Ident = Ident::new(1, 1);
/// rovctl's overrides go out as the ground station's system (MAV_GCS_SYSID) from rovctl's component.
const OVERRIDE_SOURCE: Ident = Ident::new(255, 191);

/// What the replay saw.
struct Replay {
    core: Core,
    /// Outliers refused while ArduSub reported itself disarmed (the vehicle at rest at the surface).
    outliers_at_rest: u64,
    /// Depth samples refused as outliers, with their time (s).
    depth_outliers_s: Vec<f64>,
    /// The depth estimate after every SCALED_PRESSURE2 (s, m).
    depth_m: Vec<(f64, f64)>,
    /// Frames ArduSub sent that were fed to the core.
    autopilot_frames: u64,
    scaled_pressure3: u64,
    /// After every LOCAL_POSITION_NED: (s, the filter's x, y less the fix's, m).
    horizontal_gap_m: Vec<(f64, [f64; 2])>,
    end_s: f64,
}

fn daemon_core() -> Core {
    daemon_core_with(|_| {})
}

/// The daemon's core on config/rovctl.toml as changed by `tweak`.
fn daemon_core_with(tweak: impl FnOnce(&mut daemon_config::DaemonConfig)) -> Core {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rovctl.toml");
    let mut cfg =
        daemon_config::load(Some(&path), &Overrides::default()).expect("config/rovctl.toml");
    tweak(&mut cfg);
    let stack = stack::build(&cfg).expect("controller stack");
    let controllers = Controllers::new(stack, ControllerKind::Pid, 1.0 / cfg.rate_hz);
    Core::new(cfg, controllers, AUTOPILOT, 255, 0.0).expect("core")
}

fn source(r: &Record) -> Ident {
    Ident::new(r.header.system_id as u8, r.header.component_id)
}

/// Replays the recording; `tamper` may change each autopilot message (at its replay time) first.
fn replay(tamper: impl FnMut(f64, &mut MavMessage)) -> Replay {
    replay_on(daemon_core(), tamper)
}

/// Replays the recording into `core`.
fn replay_on(core: Core, mut tamper: impl FnMut(f64, &mut MavMessage)) -> Replay {
    let mut reader = Reader::open(TLOG).expect("the recording is in tests/data");
    let mut out = Replay {
        core,
        outliers_at_rest: 0,
        depth_outliers_s: Vec::new(),
        depth_m: Vec::new(),
        autopilot_frames: 0,
        scaled_pressure3: 0,
        horizontal_gap_m: Vec::new(),
        end_s: 0.0,
    };
    let (mut t0_us, mut armed) = (None, false);
    for record in reader.by_ref() {
        let mut r = record.expect("a readable tlog");
        let t_s = (r.time_us - *t0_us.get_or_insert(r.time_us)) as f64 * 1e-6;
        out.end_s = t_s;
        let core = &mut out.core;
        let from = source(&r);
        if from == OVERRIDE_SOURCE && matches!(r.msg, MavMessage::RC_CHANNELS_OVERRIDE(_)) {
            core.tick(t_s);
            core.outbox().for_each(drop);
            core.jobs().for_each(drop);
            continue;
        }
        if from != AUTOPILOT {
            continue;
        }
        tamper(t_s, &mut r.msg);
        match &r.msg {
            MavMessage::HEARTBEAT(h) => {
                armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
            }
            MavMessage::SCALED_PRESSURE3(_) => out.scaled_pressure3 += 1,
            _ => {}
        }
        let is_depth = matches!(r.msg, MavMessage::SCALED_PRESSURE2(_));
        let fix = match &r.msg {
            MavMessage::LOCAL_POSITION_NED(p) => Some([f64::from(p.x), f64::from(p.y)]),
            _ => None,
        };
        let before = core.estimator().rejections().outlier;
        let frame = Frame {
            header: r.header,
            msg: r.msg,
            version: r.version,
            auth: Auth::Unsigned,
        };
        core.on_frame(LinkId::Autopilot, &frame, t_s);
        out.autopilot_frames += 1;
        let new_outliers = core.estimator().rejections().outlier - before;
        if !armed {
            out.outliers_at_rest += new_outliers;
        }
        if let Some(fix) = fix {
            let eta = core.estimate(t_s).eta();
            out.horizontal_gap_m
                .push((t_s, [eta[0] - fix[0], eta[1] - fix[1]]));
        }
        if is_depth {
            if new_outliers > 0 {
                out.depth_outliers_s.push(t_s);
            }
            out.depth_m.push((t_s, core.estimate(t_s).eta()[2]));
        }
    }
    assert_eq!(reader.skipped(), 0, "every frame of the recording parses");
    out
}

/// The two-sided 95 % interval of the mean of `n` independent χ²_k samples: Σ is χ²_{nk}, by the
/// Wilson–Hilferty cube-root normal approximation (exact to a fraction of a percent for nk > 100).
fn mean_nis_interval(k: usize, n: u64) -> (f64, f64) {
    let nu = (k as f64) * n as f64;
    let c = 2.0 / (9.0 * nu);
    let q = |z: f64| nu * (1.0 - c + z * c.sqrt()).powi(3) / n as f64;
    (q(-1.959_964), q(1.959_964))
}

/// χ² 99 % points (Abramowitz & Stegun table 26.8) for 1..=6 dof.
const CHI2_P99: [f64; 6] = [6.635, 9.210, 11.345, 13.277, 15.086, 16.812];

/// At most this fraction of samples beyond the 99 % point: 1 % expected; the excess allowed covers
/// the bursts of the PID's and MPC's limit cycles, which a random walk of constant intensity
/// cannot follow.
const BEYOND_P99_MAX: f64 = 0.05;

fn report(name: &str, s: &NisStats) -> String {
    format!(
        "{name}: {} samples, mean NIS {:.3} (dof {}), {:.2} % beyond the 99 % point, max {:.1}",
        s.samples,
        s.mean(),
        s.dof,
        100.0 * s.fraction_beyond_p99(),
        s.nis_max
    )
}

fn check_common(line: &str, s: &NisStats, dof: usize, min_samples: u64) {
    assert_eq!(s.dof, dof, "{line}");
    assert!(s.samples >= min_samples, "{line}");
    assert!((s.p99 - CHI2_P99[dof - 1]).abs() < 5e-3, "{line}");
    assert!(s.fraction_beyond_p99() <= BEYOND_P99_MAX, "{line}");
}

/// A measurement whose noise is the whole story (the barometer: white, measured at rest): the mean
/// NIS within the two-sided 95 % interval for its dof and sample count.
fn assert_consistent(name: &str, s: &NisStats, dof: usize, min_samples: u64) {
    let line = report(name, s);
    println!("{line}");
    check_common(&line, s, dof, min_samples);
    let (lo, hi) = mean_nis_interval(dof, s.samples);
    assert!(
        (lo..=hi).contains(&s.mean()),
        "{line}: mean outside the 95 % interval [{lo:.3}, {hi:.3}]"
    );
}

/// A measurement dominated by the process noise (ArduSub's EKF outputs: the innovation is mostly
/// the vehicle's unmodelled acceleration): the filter must not be overconfident (mean NIS at most
/// the 95 % interval's upper end), nor blind to it (mean at least a fifth of the dof; a filter that
/// ignored the measurement would approach 0). One constant intensity must cover both the vehicle at
/// rest and its limit cycles, so the mean lies below the dof while the tail stays within
/// [`BEYOND_P99_MAX`]. x, y sit lowest: the velocity from the same EKF has already corrected them.
fn assert_not_overconfident(name: &str, s: &NisStats, dof: usize, min_samples: u64) {
    assert_not_overconfident_above(name, s, dof, min_samples, dof as f64 / 5.0);
}

/// [`assert_not_overconfident`] with the lower bound on the mean NIS given.
fn assert_not_overconfident_above(name: &str, s: &NisStats, dof: usize, min_samples: u64, lo: f64) {
    let line = report(name, s);
    println!("{line}");
    check_common(&line, s, dof, min_samples);
    let (_, hi) = mean_nis_interval(dof, s.samples);
    assert!(
        (lo..=hi).contains(&s.mean()),
        "{line}: mean outside [{lo:.3}, {hi:.3}]"
    );
}

#[test]
fn station_keeping_replay_is_consistent() {
    let r = replay(|_, _| {});
    let est = r.core.estimator();
    let inn = est.innovations();
    println!(
        "{:.1} s, {} autopilot frames, rejections {:?}, restarts {:?}, {} pressure repeats",
        r.end_s,
        r.autopilot_frames,
        est.rejections(),
        est.restarts(),
        est.pressure_repeats()
    );
    // SCALED_PRESSURE2 at 20 Hz carrying ArduSub's 10 Hz barometer readings: about 1290 distinct;
    // LOCAL_POSITION_NED at 10 Hz, ATTITUDE at 50 Hz over 129 s.
    assert_consistent("depth", &inn.depth, 1, 1200);
    assert_not_overconfident("local velocity", &inn.local_velocity, 3, 1200);
    // x, y: with the velocity's offset taken off (local_velocity_bias_time_constant_s) SITL's smooth
    // fixes (0.4 mm of scatter) innovate far below what σ 0.05 m predicts (mean NIS 0.23 of 2).
    // The shipped figure stays general on purpose: the built-in plant sends 5 cm of white noise on its
    // fixes, which σ 0.01 m already gates out (tests/bench_grid.rs, the estimator in the loop), and a
    // USBL-fed EKF is noisier still. So x, y are held only to a twentieth of their dof from below.
    assert_not_overconfident_above("local position", &inn.local_position, 2, 1200, 0.1);
    assert_not_overconfident("attitude", &inn.attitude, 6, 6000);
    assert!(
        (1250..=1300).contains(&est.pressure_repeats()),
        "{} repeats",
        est.pressure_repeats()
    );
    assert_eq!(est.restarts().depth, 0, "depth restarts");
    assert_eq!(est.restarts().local_position, 0, "local position restarts");
    assert_eq!(est.resets(), 0, "filter resets");
    assert_eq!(r.outliers_at_rest, 0, "outliers at rest");
    assert_eq!(
        est.rejections().total(),
        est.rejections().outlier,
        "nothing but outliers refused: {:?}",
        est.rejections()
    );
    // The recording has 257 SCALED_PRESSURE3 at 0 hPa: ArduSub SITL has no third barometer.
    assert_eq!(r.scaled_pressure3, 257);
    assert_eq!(r.core.rejected_telemetry(), 0, "refused telemetry");
    // The shipped config measures the depth sensor's noise from a 50 Pa floor: SITL's SIM_BARO_RND
    // 0.2 m is uniform ±1961 Pa, σ 1132 Pa (1218 Pa std at rest in the recording, with the motion).
    let measured = est.pressure_std_pa();
    println!(
        "measured pressure noise {measured:.0} Pa; {}",
        report("depth", &inn.depth)
    );
    assert!(
        (1000.0..1400.0).contains(&measured),
        "measured pressure noise {measured} Pa"
    );
}

/// 1 m of water on the pressure in the configured water (ρ g · 1 m), in hPa.
fn one_metre_hpa() -> f32 {
    let cfg = daemon_config::load(
        Some(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/rovctl.toml")),
        &Overrides::default(),
    )
    .expect("config");
    (cfg.estimate.water_density_kg_m3 * cfg.estimate.gravity_m_s2 / 100.0) as f32
}

fn add_depth(msg: &mut MavMessage, hpa: f32) {
    if let MavMessage::SCALED_PRESSURE2(d) = msg {
        d.press_abs += hpa;
    }
}

fn depth_at(r: &Replay, t_s: f64) -> f64 {
    r.depth_m
        .iter()
        .take_while(|(t, _)| *t <= t_s)
        .last()
        .map(|&(_, z)| z)
        .expect("a depth estimate before t")
}

/// A 1 m glitch of the depth sensor for 0.3 s at rest (three readings, each sent twice) is refused
/// every time and leaves the depth estimate where it was: the gate is not simply open.
#[test]
fn a_one_metre_depth_glitch_is_refused() {
    let step = one_metre_hpa();
    let (from_s, to_s) = (4.0, 4.3);
    let r = replay(|t, m| {
        if (from_s..to_s).contains(&t) {
            add_depth(m, step)
        }
    });
    let refused: Vec<_> = r
        .depth_outliers_s
        .iter()
        .filter(|t| (from_s..to_s + 0.05).contains(*t))
        .collect();
    assert!(refused.len() >= 2, "glitch samples refused at {refused:?}");
    let before = depth_at(&r, from_s - 0.01);
    let worst = r
        .depth_m
        .iter()
        .filter(|(t, _)| (from_s..to_s + 0.2).contains(t))
        .map(|(_, z)| (z - before).abs())
        .fold(0.0, f64::max);
    assert!(
        worst < 0.1,
        "depth estimate moved {worst:.3} m during the glitch"
    );
    assert_eq!(r.core.estimator().restarts().depth, 0);
}

/// A lasting 1 m step (the sensor really reads 1 m more from t = 4 s) is refused at first, then,
/// once it has disagreed the same way `outlier_reinit_count` times in a row, believed: exactly one
/// restart, and the estimate follows within a second.
#[test]
fn a_lasting_one_metre_step_restarts_depth_once() {
    let step = one_metre_hpa();
    let from_s = 4.0;
    let r = replay(|t, m| {
        if t >= from_s {
            add_depth(m, step)
        }
    });
    let first = r
        .depth_outliers_s
        .iter()
        .find(|t| **t >= from_s)
        .copied()
        .expect("the step is refused first");
    assert!(first < from_s + 0.15, "first refused at {first:.2} s");
    assert_eq!(r.core.estimator().restarts().depth, 1);
    let before = depth_at(&r, from_s - 0.01);
    let after = depth_at(&r, from_s + 1.0);
    assert!(
        (after - before - 1.0).abs() < 0.3,
        "depth {before:.3} m before, {after:.3} m 1 s after the step"
    );
}

/// The filter's horizontal position against the LOCAL_POSITION_NED fixes it fuses. ArduSub SITL's
/// velocity in the recording reads 1-3 cm/s while its position stands still (10 s windows); taken as
/// it is, the filter reconciles the two by running its position ahead of the fixes, and the controller
/// holds that estimate, not the vehicle. With the offset taken off (`local_velocity_bias_time_constant_s`)
/// the filter stays on the fixes: over the last 60 s (station keeping, armed) its mean gap is within
/// 1 cm, a fifth of the fixes' noise figure (local_position_std_m, 5 cm), and under half the gap with
/// the velocity fused as it is.
#[test]
fn the_horizontal_estimate_stays_on_the_fixes_despite_their_velocity_offset() {
    let mean_gap = |r: &Replay| {
        let tail: Vec<_> = r
            .horizontal_gap_m
            .iter()
            .filter(|(t, _)| *t > r.end_s - 60.0)
            .collect();
        let n = tail.len() as f64;
        let mx = tail.iter().map(|(_, g)| g[0]).sum::<f64>() / n;
        let my = tail.iter().map(|(_, g)| g[1]).sum::<f64>() / n;
        (mx.hypot(my), tail.len())
    };
    let (with, n) = mean_gap(&replay(|_, _| {}));
    let raw = replay_on(
        daemon_core_with(|c| c.estimate.local_velocity_bias_time_constant_s = 0.0),
        |_, _| {},
    );
    let (without, _) = mean_gap(&raw);
    println!(
        "mean gap over the last 60 s ({n} fixes): {with:.4} m, velocity as it is {without:.4} m"
    );
    assert!(n > 500, "{n} fixes");
    assert!(with < 0.01, "{with} m");
    assert!(with < 0.5 * without, "{with} m vs {without} m");
}
