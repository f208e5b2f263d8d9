//! The sans-IO core driven frame by frame: engagement, failsafes, hand-over, restarts, parameters.

use super::*;
use crate::config::daemon::{self as daemon_config, Overrides};
use crate::link::dialect::{self as d, MavModeFlag, MavState};
use crate::link::Auth;
use mavlink::{MavHeader, MavlinkVersion};

const AP: Ident = Ident::new(1, 1);
const GCS: Ident = Ident::new(255, 190);

fn config(extra: &str) -> DaemonConfig {
    let text = format!("[estimate]\nsurface_pressure_pa = 101325.0\n{extra}");
    let doc = crate::config::Document {
        origin: crate::config::Origin::Builtin("test.toml"),
        text,
    };
    daemon_config::resolve(
        doc.parse().unwrap(),
        &doc.origin,
        std::path::Path::new(""),
        &Overrides::default(),
    )
    .unwrap()
}

fn core(extra: &str) -> Core {
    let cfg = config(extra);
    let stack = super::super::stack::build(&cfg).unwrap();
    let controllers = Controllers::new(stack, ControllerKind::Pid, 1.0 / cfg.rate_hz);
    Core::new(cfg, controllers, AP, 255, 0.0).unwrap()
}

fn frame(from: Ident, msg: MavMessage) -> Frame {
    Frame {
        header: MavHeader {
            system_id: from.system_id.into(),
            component_id: from.component_id,
            sequence: 0,
        },
        msg,
        version: MavlinkVersion::V2,
        auth: Auth::Unsigned,
    }
}

fn heartbeat(armed: bool) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
        custom_mode: 19,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: d::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn attitude(t_ms: u32) -> MavMessage {
    MavMessage::ATTITUDE(d::ATTITUDE_DATA {
        time_boot_ms: t_ms,
        ..d::ATTITUDE_DATA::DEFAULT
    })
}

/// SCALED_PRESSURE2 at `depth_m` of fresh water below 101 325 Pa.
fn pressure(t_ms: u32, depth_m: f64) -> MavMessage {
    let pa = 101_325.0 + 997.0 * 9.80665 * depth_m;
    MavMessage::SCALED_PRESSURE2(d::SCALED_PRESSURE2_DATA {
        time_boot_ms: t_ms,
        press_abs: (pa / 100.0) as f32,
        ..d::SCALED_PRESSURE2_DATA::DEFAULT
    })
}

fn servo(pwm: [u16; 8]) -> MavMessage {
    MavMessage::SERVO_OUTPUT_RAW(d::SERVO_OUTPUT_RAW_DATA {
        servo1_raw: pwm[0],
        servo2_raw: pwm[1],
        servo3_raw: pwm[2],
        servo4_raw: pwm[3],
        servo5_raw: pwm[4],
        servo6_raw: pwm[5],
        servo7_raw: pwm[6],
        servo8_raw: pwm[7],
        ..d::SERVO_OUTPUT_RAW_DATA::DEFAULT
    })
}

fn setpoint(n: f32, e: f32, z: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(d::SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: n,
        y: e,
        z,
        type_mask: status::position_yaw_mask(),
        target_system: 1,
        target_component: 191,
        coordinate_frame: d::MavFrame::MAV_FRAME_LOCAL_NED,
        ..d::SET_POSITION_TARGET_LOCAL_NED_DATA::DEFAULT
    })
}

fn local_position(t_ms: u32, depth_m: f64) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(d::LOCAL_POSITION_NED_DATA {
        time_boot_ms: t_ms,
        z: depth_m as f32,
        ..d::LOCAL_POSITION_NED_DATA::DEFAULT
    })
}

/// Feeds the autopilot's telemetry (with LOCAL_POSITION_NED at the origin) from `t0` to `t1` (s) at
/// 20 Hz with `depth_m`, ticking the core at every sample; returns the last PWMs. SERVO_OUTPUT_RAW
/// reports what the core last commanded (`servo_us` before the first command), or 0 throughout
/// when `servo_us` is 0 (the deadman script is not running).
fn fly(
    c: &mut Core,
    t0: f64,
    t1: f64,
    armed: bool,
    depth_m: f64,
    servo_us: u16,
) -> Option<[u16; 8]> {
    fly_with(c, t0, t1, armed, depth_m, servo_us, true)
}

fn fly_with(
    c: &mut Core,
    t0: f64,
    t1: f64,
    armed: bool,
    depth_m: f64,
    servo_us: u16,
    position: bool,
) -> Option<[u16; 8]> {
    let mut t = t0;
    let mut last = None;
    let mut outputs = [servo_us; 8];
    while t < t1 {
        let ms = (t * 1e3) as u32;
        if ((t * 20.0).round() as u64) % 20 == 0 {
            c.on_frame(LinkId::Autopilot, &frame(AP, heartbeat(armed)), t);
            c.on_frame(LinkId::Operator, &frame(GCS, gcs_heartbeat()), t);
        }
        c.on_frame(LinkId::Autopilot, &frame(AP, attitude(ms)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, pressure(ms, depth_m)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, servo(outputs)), t);
        if position {
            c.on_frame(
                LinkId::Autopilot,
                &frame(AP, local_position(ms, depth_m)),
                t,
            );
        }
        last = c.tick(t);
        if let (Some(p), true) = (last, servo_us != 0) {
            outputs = p;
        }
        t += 0.05;
    }
    last
}

/// The STATUSTEXTs in the outbox, chunks joined.
fn texts(c: &mut Core) -> Vec<String> {
    let mut out: Vec<(u16, String)> = Vec::new();
    for o in c.outbox() {
        if let MavMessage::STATUSTEXT(d) = o.msg {
            let t = d.text.to_str().unwrap_or("").to_string();
            match out.last_mut() {
                Some((id, acc)) if d.id != 0 && *id == d.id => acc.push_str(&t),
                _ => out.push((d.id, t)),
            }
        }
    }
    out.into_iter().map(|(_, t)| t).collect()
}

fn command(cmd: d::MavCmd, p1: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
        command: cmd,
        param1: p1,
        target_system: 1,
        target_component: 191,
        ..d::COMMAND_LONG_DATA::DEFAULT
    })
}

#[test]
fn identification_run_flies_the_pid_without_its_observer_until_release() {
    let mut c = core("");
    c.controllers.select(ControllerKind::Mpc);
    fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
    let identify = command(d::MavCmd::MAV_CMD_USER_1, 2.0);
    c.on_frame(LinkId::Operator, &frame(GCS, identify), 1.0);
    let t = texts(&mut c).join("|");
    assert!(t.contains("identification run"), "{t}");
    assert_eq!(c.controller(), ControllerKind::Pid);
    assert!(c.controllers.identification());
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 1.0)), 1.0);
    fly(&mut c, 1.0, 3.0, true, 0.5, 1500);
    assert_eq!(c.mode(), Mode::Engaged);
    assert_eq!(c.controllers.disturbance(Used::Pid), None, "observer off");
    assert!(
        c.describe(3.0).contains("| pid (identification) |"),
        "{}",
        c.describe(3.0)
    );

    let release = command(d::MavCmd::MAV_CMD_NAV_GUIDED_ENABLE, 0.0);
    c.on_frame(LinkId::Operator, &frame(GCS, release), 3.0);
    fly(&mut c, 3.0, 4.0, true, 0.5, 1500);
    let t = texts(&mut c).join("|");
    assert!(t.contains("identification run ended"), "{t}");
    assert!(!c.controllers.identification());
    assert!(
        c.controllers.disturbance(Used::Pid).is_some(),
        "observer back"
    );
}

#[test]
fn refuses_to_engage_while_disarmed_then_engages_armed() {
    let mut c = core("");
    fly(&mut c, 0.0, 1.0, false, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
    let t = texts(&mut c).join("|");
    assert!(t.contains("refused") && t.contains("disarmed"), "{t}");
    fly(&mut c, 1.0, 2.0, true, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 2.0);
    let pwm = fly(&mut c, 2.0, 4.0, true, 0.5, 1500).unwrap();
    assert_eq!(c.mode(), Mode::Engaged);
    assert!(
        pwm.iter().any(|&p| p != 1500),
        "the vehicle is 1.5 m above its goal: {pwm:?}"
    );
    let t = texts(&mut c).join("|");
    assert!(t.contains("accepted goto") && t.contains("engaged"), "{t}");
}

#[test]
fn stale_attitude_goes_neutral_and_stays_latched() {
    let mut c = core("");
    fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
    fly(&mut c, 1.0, 2.0, true, 0.5, 1500);
    assert_eq!(c.mode(), Mode::Engaged);
    // Depth keeps coming, ATTITUDE stops at t = 2 s.
    let mut t = 2.0;
    let mut pwm = None;
    while t < 2.7 {
        c.on_frame(
            LinkId::Autopilot,
            &frame(AP, pressure((t * 1e3) as u32, 0.5)),
            t,
        );
        pwm = c.tick(t);
        t += 0.05;
    }
    assert!(matches!(
        c.mode(),
        Mode::Faulted(super::super::supervisor::Fault::AttitudeStale { .. })
    ));
    assert_eq!(pwm, Some(ALL_NEUTRAL_US));
    assert_eq!(c.target(), None, "no active setpoint while neutral");
    let pwm = fly(&mut c, 2.7, 3.5, true, 0.5, 1500);
    assert_eq!(
        pwm,
        Some(ALL_NEUTRAL_US),
        "fresh telemetry alone does not re-engage"
    );
}

#[test]
fn refused_setpoint_leaves_the_active_one() {
    let mut c = core("");
    fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
    fly(&mut c, 1.0, 1.5, true, 0.5, 1500);
    let before = c.target();
    assert!(before.is_some());
    for bad in [
        setpoint(0.0, 0.0, 150.0),
        setpoint(f32::NAN, 0.0, 2.0),
        setpoint(60.0, 0.0, 2.0),
    ] {
        c.on_frame(LinkId::Operator, &frame(GCS, bad), 1.5);
    }
    let t = texts(&mut c).join("|");
    assert!(
        t.contains("max_depth_m") && t.contains("not finite") && t.contains("max_radius_m"),
        "{t}"
    );
    assert_eq!(c.target(), before);
}

#[test]
fn pilot_joystick_hands_over_and_an_explicit_command_takes_back() {
    let mut c = core("");
    fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
    fly(&mut c, 1.0, 1.5, true, 0.5, 1500);
    let stick = MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
        x: 0,
        y: 0,
        z: 900,
        r: 0,
        target: 1,
        ..d::MANUAL_CONTROL_DATA::DEFAULT
    });
    c.on_frame(LinkId::Autopilot, &frame(GCS, stick), 1.5);
    assert_eq!(c.tick(1.55), Some(ALL_NEUTRAL_US));
    assert_eq!(c.mode(), Mode::Yielded);
    assert_eq!(
        c.jobs().collect::<Vec<_>>(),
        vec![Job::RestoreMotorFunctions]
    );
    c.on_job_done(Job::RestoreMotorFunctions, JobResult::Done, 1.6);
    assert_eq!(c.outputs(), Outputs::Pilot);
    assert_eq!(
        c.tick(1.65),
        None,
        "no overrides while the pilot has the motors"
    );
    // A goto re-applies the output functions first, then engages.
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 1.0)), 1.7);
    assert_eq!(c.jobs().collect::<Vec<_>>(), vec![Job::ApplyOutputMode]);
    assert_eq!(c.tick(1.75), Some(ALL_NEUTRAL_US));
    c.on_job_done(Job::ApplyOutputMode, JobResult::Done, 1.8);
    fly(&mut c, 1.8, 2.2, true, 0.5, 1500);
    assert_eq!(c.mode(), Mode::Engaged);
}

#[test]
fn a_reboot_is_detected_and_start_up_redone() {
    let mut c = core("");
    fly(&mut c, 0.0, 5.0, true, 0.5, 1500);
    // time_boot_ms starts again near zero and counts on: three samples in a row make a reboot.
    c.on_frame(LinkId::Autopilot, &frame(AP, attitude(20)), 5.05);
    c.on_frame(LinkId::Autopilot, &frame(AP, attitude(40)), 5.07);
    assert!(
        c.jobs().next().is_none(),
        "two samples are not yet evidence"
    );
    c.on_frame(LinkId::Autopilot, &frame(AP, attitude(60)), 5.09);
    let jobs: Vec<_> = c.jobs().collect();
    assert_eq!(
        jobs,
        vec![Job::Restart {
            apply_outputs: true
        }]
    );
    let est = c.estimate(5.1);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 5.1);
    let t = texts(&mut c).join("|");
    assert!(
        t.contains("restart"),
        "engage refused during the restart: {t}"
    );
    c.on_job_done(
        Job::Restart {
            apply_outputs: true,
        },
        JobResult::Restarted { gcs_sysid: 250 },
        5.2,
    );
    assert_eq!(c.gcs_sysid(), 250);
    assert_eq!(c.outputs(), Outputs::Ours);
    assert!(est.valid.depth());
}

#[test]
fn without_a_horizontal_position_only_depth_and_yaw_are_taken() {
    let mut c = core("");
    fly_with(&mut c, 0.0, 1.0, true, 0.5, 1500, false);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(3.0, 0.0, 2.0)), 1.0);
    let t = texts(&mut c).join("|");
    assert!(
        t.contains("refused") && t.contains("no horizontal position"),
        "{t}"
    );
    // Depth and yaw only (x, y ignored by the type_mask): accepted, and the loop pushes down.
    let mut depth_only = setpoint(0.0, 0.0, 2.0);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = &mut depth_only {
        sp.type_mask |= d::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | d::PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE;
    }
    c.on_frame(LinkId::Operator, &frame(GCS, depth_only), 1.0);
    fly_with(&mut c, 1.0, 3.0, true, 0.5, 1500, false);
    assert_eq!(c.mode(), Mode::Engaged);
    let step = c.last_step().copied().unwrap();
    assert!(
        step.tau[2] > 0.0,
        "heave towards the deeper goal: {}",
        step.tau
    );
    assert!(
        step.tau[0].abs() < 1e-9 && step.tau[1].abs() < 1e-9,
        "no horizontal control: {}",
        step.tau
    );
}

#[test]
fn dead_deadman_script_refuses_with_the_install_hint() {
    let mut c = core("");
    fly(&mut c, 0.0, 1.0, true, 0.5, 0);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
    let t = texts(&mut c).join("|");
    assert!(t.contains("refused") && t.contains("hil/README.md"), "{t}");
}

#[test]
fn parameter_changes_apply_and_inconsistent_ones_revert() {
    let mut c = core("");
    let set = |name: &str, v: f32| {
        MavMessage::PARAM_SET(d::PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: 191,
            param_id: name.into(),
            param_type: d::MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    };
    c.on_frame(
        LinkId::Operator,
        &frame(GCS, set(param::MAX_DEPTH, 10.0)),
        0.0,
    );
    assert_eq!(c.envelope.max_depth_m, 10.0);
    c.on_frame(
        LinkId::Operator,
        &frame(GCS, set(param::MIN_DEPTH, 20.0)),
        0.0,
    );
    assert_eq!(
        c.envelope.min_depth_m, 0.0,
        "min deeper than max is reverted"
    );
    let echoed: Vec<f32> = c
        .outbox()
        .filter_map(|o| match o.msg {
            MavMessage::PARAM_VALUE(p) => Some(p.param_value),
            _ => None,
        })
        .collect();
    assert_eq!(echoed, vec![10.0, 0.0]);
    c.on_frame(
        LinkId::Operator,
        &frame(GCS, set(param::CONTROLLER, 1.0)),
        0.0,
    );
    assert_eq!(c.controller(), ControllerKind::Mpc);
}

fn attitude_rp(t_ms: u32, roll_rad: f32, pitch_rad: f32) -> MavMessage {
    MavMessage::ATTITUDE(d::ATTITUDE_DATA {
        time_boot_ms: t_ms,
        roll: roll_rad,
        pitch: pitch_rad,
        ..d::ATTITUDE_DATA::DEFAULT
    })
}

/// Engaged at 0.5 m, then the vehicle rolls over (ATTITUDE ramps to 60° in 0.5 s and stays):
/// neutral once it has lasted failsafe.max_tilt_s, with a critical STATUSTEXT; latched.
#[test]
fn sustained_roll_goes_neutral_with_a_statustext() {
    let mut c = core("[failsafe]\nmax_tilt_deg = 45.0\nmax_tilt_s = 1.0\n");
    fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 0.5)), 1.0);
    fly(&mut c, 1.0, 2.0, true, 0.5, 1500);
    assert_eq!(c.mode(), Mode::Engaged);
    let _ = texts(&mut c);
    let mut t: f64 = 2.0;
    let mut pwm = None;
    let mut outputs = [1500u16; 8];
    let mut faulted_at = None;
    while t < 5.0 {
        let ms = (t * 1e3) as u32;
        let roll = (60f64.to_radians() * ((t - 2.0) / 0.5).min(1.0)) as f32;
        if ((t * 20.0).round() as u64) % 20 == 0 {
            c.on_frame(LinkId::Autopilot, &frame(AP, heartbeat(true)), t);
            c.on_frame(LinkId::Operator, &frame(GCS, gcs_heartbeat()), t);
        }
        c.on_frame(LinkId::Autopilot, &frame(AP, attitude_rp(ms, roll, 0.0)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, pressure(ms, 0.5)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, servo(outputs)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, local_position(ms, 0.5)), t);
        pwm = c.tick(t);
        if let Some(p) = pwm {
            outputs = p;
        }
        if faulted_at.is_none() && matches!(c.mode(), Mode::Faulted(_)) {
            faulted_at = Some(t);
        }
        t += 0.05;
    }
    assert!(
        matches!(
            c.mode(),
            Mode::Faulted(super::super::supervisor::Fault::Tilt { .. })
        ),
        "{:?}",
        c.mode()
    );
    // Beyond 45° from about t = 2.37 s; the fault one max_tilt_s later, not before.
    let at = faulted_at.unwrap();
    assert!((3.3..3.6).contains(&at), "faulted at {at:.2} s");
    assert_eq!(pwm, Some(ALL_NEUTRAL_US));
    let t = texts(&mut c).join("|");
    assert!(t.contains("tilt") && t.contains("roll 60"), "{t}");
}

/// Engaged, then output 1 reads 1800 µs in one SERVO_OUTPUT_RAW of three (an intruder that writes
/// more often than rovctl and wins a third of the time), never two in a row: with the shipped 10 of
/// 40 the tenth such report (the 30th) faults, the PWMs go neutral, and engaging is refused while the
/// window still holds 10; once 40 clean reports have passed it engages again.
#[test]
fn intermittent_intruder_faults_and_engaging_waits_for_agreement() {
    let mut c = core("");
    fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
    let mut last = fly(&mut c, 1.0, 2.0, true, 0.5, 1500);
    assert_eq!(c.mode(), Mode::Engaged);
    let _ = texts(&mut c);
    let mut t: f64 = 2.0;
    let mut faulted_at = None;
    for report in 1..=60 {
        let ms = (t * 1e3) as u32;
        if report % 20 == 0 {
            c.on_frame(LinkId::Autopilot, &frame(AP, heartbeat(true)), t);
            c.on_frame(LinkId::Operator, &frame(GCS, gcs_heartbeat()), t);
        }
        let mut seen = last.unwrap_or(ALL_NEUTRAL_US);
        if report % 3 == 0 {
            seen[0] = 1800;
        }
        c.on_frame(LinkId::Autopilot, &frame(AP, attitude(ms)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, pressure(ms, 0.5)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, servo(seen)), t);
        c.on_frame(LinkId::Autopilot, &frame(AP, local_position(ms, 0.5)), t);
        last = c.tick(t);
        if faulted_at.is_none() && matches!(c.mode(), Mode::Faulted(_)) {
            faulted_at = Some(report);
            assert_eq!(
                last,
                Some(ALL_NEUTRAL_US),
                "neutral in the tick that faults"
            );
        }
        t += 0.05;
    }
    assert_eq!(faulted_at, Some(30));
    assert_eq!(
        c.mode(),
        Mode::Faulted(super::super::supervisor::Fault::OutputMismatch {
            reports: 10,
            window: 40
        })
    );
    assert_eq!(last, Some(ALL_NEUTRAL_US));
    let texts_now = texts(&mut c).join("|");
    assert!(
        texts_now.contains("SERVO_OUTPUT_RAW disagrees") && texts_now.contains("of the last 40"),
        "{texts_now}"
    );
    // Reports 21..60 hold 14 of the intruder's: engaging now would fault at once, so it is refused.
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), t);
    let refusal = texts(&mut c).join("|");
    assert!(
        refusal.contains("refused") && refusal.contains("SERVO_OUTPUT_RAW"),
        "{refusal}"
    );
    fly(&mut c, t, t + 2.0, true, 0.5, 1500);
    assert!(matches!(c.mode(), Mode::Faulted(_)), "{:?}", c.mode());
    c.on_frame(
        LinkId::Operator,
        &frame(GCS, setpoint(0.0, 0.0, 2.0)),
        t + 2.0,
    );
    let pwm = fly(&mut c, t + 2.0, t + 3.0, true, 0.5, 1500).unwrap();
    assert_eq!(c.mode(), Mode::Engaged);
    assert!(pwm.iter().any(|&p| p != 1500), "{pwm:?}");
}

/// The voltage for the T200 curves: implausible reports are unknown, and unknown takes the safe
/// side. Judged on Blue Robotics' data: the PWM chosen for a force, applied to a full 4S battery
/// (16.8 V), must deliver no more than the force asked, and be no farther from 1500 µs than that
/// battery's own curve asks. Both up to the published data's scatter: between 1600 and 1670 µs the
/// 20 V sheet lies up to ~3 % below the 16 and 18 V ones (0.01 kgf resolution), which is 3 µs, 0.3 N.
/// The old behaviour, 0 V clamped to the 10 V curve, delivers 1.8x the force there.
#[test]
fn implausible_battery_voltage_is_unknown_and_safe() {
    let actuation = crate::config::actuation::load(None)
        .unwrap()
        .build()
        .unwrap();
    let c = core("");
    let (lo, hi) = c.voltage_range_v;
    assert_eq!((lo, hi), (10.0, 20.0), "the shipped T200 tables");
    assert_eq!(
        c.assumed_voltage_v, hi,
        "no nominal configured: the highest table"
    );
    for reported in [
        Some(0.0),
        Some(f64::NAN),
        Some(f64::INFINITY),
        Some(5.0),
        Some(25.2),
        None,
    ] {
        let b = battery_voltage([reported, None], (lo, hi), c.assumed_voltage_v);
        assert_eq!(b.voltage_v, hi, "{reported:?}");
        assert_ne!(b.source, VoltageSource::Reported, "{reported:?}");
        for k in -16..=20 {
            let force_n = 2.5 * f64::from(k);
            let pwm = actuation.curves.pwm_us(force_n, b.voltage_v);
            let used = i32::from(pwm) - 1500;
            let full = i32::from(actuation.curves.pwm_us(force_n, 16.8)) - 1500;
            assert!(
                used.abs() <= full.abs() + 3,
                "{reported:?}, {force_n} N: {used} µs vs {full} µs at 16.8 V"
            );
            let delivered_n = actuation.curves.force_n(f64::from(pwm), 16.8);
            assert!(
                delivered_n.abs() <= 1.03 * force_n.abs() + 0.05,
                "{reported:?}: {force_n} N asked, {delivered_n:.2} N on a full battery"
            );
        }
    }
    // A plausible SYS_STATUS wins; an implausible one falls to BATTERY_STATUS.
    let b = battery_voltage([Some(15.8), Some(15.9)], (lo, hi), hi);
    assert_eq!((b.voltage_v, b.source), (15.8, VoltageSource::Reported));
    let b = battery_voltage([Some(0.0), Some(15.9)], (lo, hi), hi);
    assert_eq!((b.voltage_v, b.source), (15.9, VoltageSource::Reported));
    // A configured nominal is the assumption instead.
    let c = core("[output]\nnominal_battery_v = 16.8\n");
    assert_eq!(c.assumed_voltage_v, 16.8);
    assert_eq!(c.voltage_v(), 16.8);
}

/// Through the link: SYS_STATUS at 0 V (no power module) is unknown, 5 V passes the decoder but is
/// outside the tables: both leave the safe assumption; 15.8 V is used once three reports said so, and
/// then one outlier (5 V, 30 V) moves nothing: the curves follow the median of the last five.
#[test]
fn sys_status_voltage_reaches_the_curves_only_when_plausible_and_filtered() {
    let mut c = core("");
    let sys = |mv: u16| {
        MavMessage::SYS_STATUS(d::SYS_STATUS_DATA {
            voltage_battery: mv,
            current_battery: -1,
            battery_remaining: -1,
            ..d::SYS_STATUS_DATA::DEFAULT
        })
    };
    let feed = |c: &mut Core, mv: u16, n: usize| {
        for _ in 0..n {
            c.on_frame(LinkId::Autopilot, &frame(AP, sys(mv)), 0.1);
        }
        c.voltage_v()
    };
    assert_eq!(feed(&mut c, 0, 3), 20.0);
    assert_eq!(feed(&mut c, 5000, 5), 20.0);
    assert_eq!(feed(&mut c, 15_800, 2), 20.0, "two reports are a minority");
    assert_eq!(feed(&mut c, 15_800, 3), 15.8);
    for outlier_mv in [5000, 30_000, 11_000] {
        assert_eq!(feed(&mut c, outlier_mv, 1), 15.8, "{outlier_mv} mV once");
        assert_eq!(feed(&mut c, 15_800, 4), 15.8);
    }
    assert_eq!(
        feed(&mut c, 5000, 3),
        20.0,
        "a majority of implausible reports"
    );
}

/// MANUAL_CONTROL is the pilot only from the GCS system id ArduSub takes overrides from, addressed
/// to the autopilot; other senders or targets are counted and change nothing.
#[test]
fn manual_control_from_others_is_ignored_and_counted() {
    let mut c = core("");
    fly(&mut c, 0.0, 1.0, true, 0.5, 1500);
    c.on_frame(LinkId::Operator, &frame(GCS, setpoint(0.0, 0.0, 2.0)), 1.0);
    fly(&mut c, 1.0, 1.5, true, 0.5, 1500);
    assert_eq!(c.mode(), Mode::Engaged);
    let stick = |target: u8| {
        MavMessage::MANUAL_CONTROL(d::MANUAL_CONTROL_DATA {
            target,
            x: 800,
            z: 500,
            ..d::MANUAL_CONTROL_DATA::DEFAULT
        })
    };
    for (from, target) in [(Ident::new(42, 190), 1), (GCS, 7), (Ident::new(1, 1), 1)] {
        c.on_frame(LinkId::Operator, &frame(from, stick(target)), 1.5);
        fly(&mut c, 1.5, 1.6, true, 0.5, 1500);
        assert_eq!(c.mode(), Mode::Engaged, "{from} → {target}");
    }
    assert_eq!(c.ignored_manual_control, 3);
    assert!(c.describe(1.6).contains("3 MANUAL_CONTROL ignored"));
    c.on_frame(LinkId::Operator, &frame(GCS, stick(1)), 1.6);
    fly(&mut c, 1.6, 1.7, true, 0.5, 1500);
    assert_eq!(c.mode(), Mode::Yielded, "the pilot's stick takes over");
}

/// One ATTITUDE with time_boot_ms going backwards (a stray or replayed frame) is not fused and redoes
/// nothing; three in a row on a new timeline are a reboot.
#[test]
fn one_backwards_attitude_is_not_a_reboot_three_in_a_row_are() {
    let mut c = core("");
    fly(&mut c, 0.0, 3.0, true, 0.5, 1500);
    c.on_frame(LinkId::Autopilot, &frame(AP, attitude(100)), 3.0);
    fly(&mut c, 3.0, 3.5, true, 0.5, 1500);
    assert!(
        c.jobs().next().is_none(),
        "no restart job for one stray frame"
    );
    assert!(!c.restart_due);
    assert_eq!(c.stale_attitude, 1);
    // A reboot: the autopilot's clock starts again and keeps counting.
    for (k, t) in [3.50, 3.55, 3.60].iter().enumerate() {
        c.on_frame(
            LinkId::Autopilot,
            &frame(AP, attitude(200 + 50 * k as u32)),
            *t,
        );
    }
    let jobs: Vec<Job> = c.jobs().collect();
    assert!(matches!(jobs.as_slice(), [Job::Restart { .. }]), "{jobs:?}");
}
