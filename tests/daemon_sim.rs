//! `rovctl run` against `rovctl sim` over real sockets: the daemon as a pilot would trust it.
//!
//! Each test starts its own plant and daemon on free loopback ports (with its own state file and
//! telemetry directory), so the tests run in parallel. The plant is watched through an independent
//! MAVLink peer (SERVO_OUTPUT_RAW, PARAM_VALUE, SCALED_PRESSURE2, LOCAL_POSITION_NED); depths are
//! computed from the raw pressure with the sim's own world (101 325 Pa at the surface, fresh water,
//! g = 9.80665), not from anything the daemon reports. Real time throughout (no `--speed`).

mod daemon_support;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use daemon_support::*;
use rovctl::link::dialect::*;

/// The thruster outputs' original functions in the sim (Motor1..8).
const MOTORS: [f32; 8] = [33.0, 34.0, 35.0, 36.0, 37.0, 38.0, 39.0, 40.0];
const SCRIPTS: [f32; 8] = [94.0, 95.0, 96.0, 97.0, 98.0, 99.0, 100.0, 101.0];

fn secs(s: f64) -> Duration {
    Duration::from_secs_f64(s)
}

/// Depth samples over the last `window_s` seconds.
fn recent_depths(s: &Scenario, from: usize, window_s: f64) -> Vec<f64> {
    let now = Instant::now();
    s.plant
        .depths(from)
        .into_iter()
        .filter(|(t, _)| now.duration_since(*t).as_secs_f64() <= window_s)
        .map(|(_, d)| d)
        .collect()
}

/// Settles at 2 m and checks the last 5 s are within ±5 cm.
fn assert_holds_two_metres(s: &Scenario) {
    let t0 = Instant::now();
    // The reference reaches 2 m in about 8 s (0.3 m/s, 0.15 m/s²); give it 25 s to settle.
    std::thread::sleep(secs(25.0));
    let mark = s.plant.peer.mark();
    std::thread::sleep(secs(5.0));
    let depths = recent_depths(s, mark, 5.0);
    assert!(depths.len() > 20, "{} depth samples", depths.len());
    let worst = depths.iter().map(|d| (d - 2.0).abs()).fold(0.0, f64::max);
    assert!(
        worst <= 0.05,
        "depth hold: worst |z − 2| = {worst:.3} m over 5 s after {:.0} s (mean {:.3})",
        t0.elapsed().as_secs_f64(),
        mean(&depths),
    );
}

/// The MPC holds 2 m within ±5 cm against the plant (T200s with a first-order lag, config/sim.toml;
/// noisy sensors, the estimator in the loop). Before the MPC modelled the lag (mpc.toml
/// `thruster_lag_s`) the vehicle pitched by ±0.6 rad and sank past 5 m here.
#[test]
fn mpc_holds_depth() {
    let s = Scenario::start("mpc", "[control]\ncontroller = \"mpc\"\n", &[]);
    s.arm_and_go(2.0);
    assert_holds_two_metres(&s);
}

/// With the PID: engage at 2 m and hold it within ±5 cm; a 2 m step north; envelope and non-finite
/// setpoints refused with the active setpoint unchanged; rovctl's parameters; hand-over to the pilot's
/// joystick and back; SIGTERM leaves 1500 µs on all eight and the original functions.
#[test]
fn depth_hold_step_refusals_handover_and_sigterm() {
    let mut s = Scenario::start("main", "[control]\ncontroller = \"pid\"\n", &[]);
    let p = &s.plant;
    assert_eq!(p.servo_functions(), SCRIPTS, "deadman output functions");
    assert!(
        s.files.state.exists(),
        "state file written before changing anything"
    );

    // --- engage and hold 2 m
    s.arm_and_go(2.0);
    assert_holds_two_metres(&s);

    // --- a 2 m horizontal step north
    let start = s
        .plant
        .positions(0)
        .last()
        .map(|p| p.1)
        .expect("LOCAL_POSITION_NED");
    let verdict = s
        .operator
        .goto(&setpoint(start[0] as f32 + 2.0, start[1] as f32, 2.0, 0.0));
    assert!(verdict.contains("accepted"), "{verdict}");
    // 2 m at ≤ 0.5 m/s with 0.2 m/s² takes about 6.5 s.
    std::thread::sleep(secs(20.0));
    let mark = s.plant.peer.mark();
    std::thread::sleep(secs(3.0));
    let pos = s.plant.positions(mark);
    assert!(!pos.is_empty());
    let n = mean(&pos.iter().map(|p| p.1[0]).collect::<Vec<_>>());
    let e = mean(&pos.iter().map(|p| p.1[1]).collect::<Vec<_>>());
    assert!(
        (n - (start[0] + 2.0)).abs() < 0.15 && (e - start[1]).abs() < 0.15,
        "step: at N{n:.2} E{e:.2}, wanted N{:.2} E{:.2}\n{}",
        start[0] + 2.0,
        start[1],
        s.dump()
    );
    let target_before = s
        .operator
        .target(s.operator.peer.mark().saturating_sub(200));

    // --- refusals: outside the envelope, non-finite; the active setpoint does not change
    let mark = s.operator.peer.mark();
    let verdict = s
        .operator
        .goto(&setpoint(start[0] as f32, start[1] as f32, 250.0, 0.0));
    assert!(
        verdict.contains("refused") && verdict.contains("max_depth_m"),
        "{verdict}"
    );
    let verdict = s.operator.goto(&setpoint(f32::NAN, 0.0, 2.0, 0.0));
    assert!(
        verdict.contains("refused") && verdict.contains("not finite"),
        "{verdict}"
    );
    let verdict = s
        .operator
        .goto(&setpoint(start[0] as f32 + 500.0, 0.0, 2.0, 0.0));
    assert!(
        verdict.contains("refused") && verdict.contains("max_radius_m"),
        "{verdict}"
    );
    std::thread::sleep(secs(1.0));
    let target_after = s.operator.target(mark);
    assert_eq!(
        target_after, target_before,
        "active setpoint changed by a refused one"
    );
    assert_eq!(
        s.operator.hold().map(|a| a.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );

    // --- rovctl's own parameters: list, read, a refused out-of-range set
    let mark = s.operator.peer.mark();
    s.operator
        .peer
        .send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: ROVCTL.0,
            target_component: ROVCTL.1,
        }));
    std::thread::sleep(secs(1.0));
    let names = s.operator.peer.collect(mark, |r| match &r.msg {
        MavMessage::PARAM_VALUE(d) if r.from == ROVCTL => {
            Some((text16(&d.param_id), d.param_value, d.param_count))
        }
        _ => None,
    });
    assert!(
        names
            .iter()
            .any(|(n, v, _)| n == "ROV_MAX_DEPTH" && *v == 100.0),
        "{names:?}"
    );
    assert_eq!(
        names.len(),
        usize::from(names[0].2),
        "every parameter listed once"
    );
    let mark = s.operator.peer.mark();
    s.operator
        .peer
        .send(&param_set(ROVCTL, "ROV_MAX_DEPTH", 1000.0));
    let echoed = s.operator.peer.wait_for(mark, secs(2.0), |r| match &r.msg {
        MavMessage::PARAM_VALUE(d)
            if r.from == ROVCTL && text16(&d.param_id) == "ROV_MAX_DEPTH" =>
        {
            Some(d.param_value)
        }
        _ => None,
    });
    assert_eq!(
        echoed,
        Some(100.0),
        "out-of-range set refused, old value echoed"
    );

    // --- the pilot takes the joystick: neutral, motor functions back, no overrides
    let mark = s.operator.peer.mark();
    let joystick = manual_control(600, 0, 500, 0);
    for _ in 0..5 {
        s.operator.peer.send(&joystick);
        s.plant.peer.send(&joystick);
        std::thread::sleep(secs(0.1));
    }
    assert!(
        s.operator
            .peer
            .wait_text(mark, ROVCTL, "yielded to pilot", secs(3.0))
            .is_some(),
        "{:?}",
        s.operator.peer.texts(mark, ROVCTL)
    );
    assert!(
        s.operator
            .peer
            .wait_text(mark, ROVCTL, "motor functions restored", secs(10.0))
            .is_some(),
        "{:?}",
        s.operator.peer.texts(mark, ROVCTL)
    );
    assert_eq!(
        s.plant.servo_functions(),
        MOTORS,
        "motor functions after hand-over"
    );
    // Re-engage only on an explicit command, which re-applies the output functions.
    let mark = s.operator.peer.mark();
    assert_eq!(
        s.operator.hold().map(|a| a.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert!(
        s.operator
            .peer
            .wait_text(mark, ROVCTL, "engaged", secs(10.0))
            .is_some(),
        "{:?}",
        s.operator.peer.texts(mark, ROVCTL)
    );
    assert_eq!(s.plant.servo_functions(), SCRIPTS);

    // --- SIGTERM: neutral on all eight, originals back, state file gone, exit 0
    s.plant.set_rate(36, 20.0); // SERVO_OUTPUT_RAW
    s.daemon().signal("TERM");
    let code = s.daemon.as_mut().unwrap().wait_exit(secs(20.0));
    assert_eq!(code, Some(0), "exit code\n{}", s.dump());
    std::thread::sleep(secs(0.3));
    assert!(
        all_neutral(&s.plant.last_servo().unwrap()),
        "{:?}",
        s.plant.last_servo()
    );
    assert_eq!(s.plant.servo_functions(), MOTORS);
    assert!(!s.files.state.exists(), "state file removed");
}

fn text16(id: &mavlink::types::CharArray<16>) -> String {
    let n = id.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&id[..n]).into_owned()
}

/// Each failsafe ends in neutral within its stated time: ATTITUDE stale (0.5 s), operator heartbeat
/// lost (hold for `operator_lost_hold_s`, then neutral), autopilot reboot with its parameters reset
/// (neutral, start-up redone: the output functions are rovctl's again).
#[test]
fn failsafes_stale_telemetry_operator_loss_and_reboot() {
    let config = r#"
[control]
controller = "pid"
[failsafe]
operator_timeout_s = 1.0
operator_lost_hold_s = 2.0
"#;
    let s = Scenario::start("failsafes", config, &[]);
    s.plant.set_rate(36, 20.0); // SERVO_OUTPUT_RAW at 20 Hz for the timing
    s.arm_and_go(1.5);
    std::thread::sleep(secs(4.0));
    let moving = s.plant.last_servo().unwrap();
    assert!(
        !all_neutral(&moving),
        "thrusters should be working: {moving:?}"
    );

    // --- ATTITUDE stops: neutral within the 0.5 s age limit (+ a control period and a report)
    let mark_op = s.operator.peer.mark();
    let mark = s.plant.peer.mark();
    let cut = Instant::now();
    assert_eq!(
        s.plant.set_rate(30, 0.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let text = s
        .operator
        .peer
        .wait_text(mark_op, ROVCTL, "ATTITUDE stale", secs(3.0));
    assert!(
        text.is_some(),
        "{:?}",
        s.operator.peer.texts(mark_op, ROVCTL)
    );
    let neutral_at = s
        .plant
        .peer
        .wait_for(mark, secs(3.0), |r| match &r.msg {
            MavMessage::SERVO_OUTPUT_RAW(d) if all_neutral(&servo8(d)) => Some(r.at),
            _ => None,
        })
        .expect("neutral after stale ATTITUDE");
    let dt = neutral_at.duration_since(cut).as_secs_f64();
    assert!(
        dt <= 0.5 + 0.05 + 0.1 + 0.1,
        "neutral {dt:.2} s after ATTITUDE stopped"
    );
    // Fresh telemetry alone does not re-engage.
    assert_eq!(
        s.plant.set_rate(30, 50.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    std::thread::sleep(secs(1.5));
    assert!(
        all_neutral(&s.plant.last_servo().unwrap()),
        "re-engaged by itself"
    );

    // --- operator heartbeat lost: hold for 2 s, then neutral
    assert_eq!(
        s.operator.hold().map(|a| a.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    std::thread::sleep(secs(1.0));
    let mark_op = s.operator.peer.mark();
    s.operator
        .peer
        .heartbeat
        .store(false, std::sync::atomic::Ordering::Relaxed);
    let silent = Instant::now();
    let holding = s
        .operator
        .peer
        .wait_text(mark_op, ROVCTL, "operator lost: holding", secs(4.0));
    assert!(
        holding.is_some(),
        "{:?}",
        s.operator.peer.texts(mark_op, ROVCTL)
    );
    let mark = s.plant.peer.mark();
    let faulted = s
        .operator
        .peer
        .wait_text(mark_op, ROVCTL, "fault: operator lost", secs(5.0));
    assert!(
        faulted.is_some(),
        "{:?}",
        s.operator.peer.texts(mark_op, ROVCTL)
    );
    let after = silent.elapsed().as_secs_f64();
    // The last heartbeat was up to 0.5 s before `silent`; lost after 1 s, neutral 2 s later.
    assert!(
        (2.4..=4.2).contains(&after),
        "neutral {after:.2} s after the operator went silent"
    );
    assert!(
        s.plant
            .peer
            .wait_for(mark, secs(1.0), |r| match &r.msg {
                MavMessage::SERVO_OUTPUT_RAW(d) if all_neutral(&servo8(d)) => Some(()),
                _ => None,
            })
            .is_some(),
        "outputs neutral after the operator-lost hold"
    );
    s.operator
        .peer
        .heartbeat
        .store(true, std::sync::atomic::Ordering::Relaxed);
    std::thread::sleep(secs(1.0));

    // --- the autopilot reboots with its parameters reset
    assert_eq!(
        s.operator.hold().map(|a| a.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    std::thread::sleep(secs(1.0));
    let mark_op = s.operator.peer.mark();
    s.plant.set_param("SIM_REBOOT", 2.0);
    // Silence: the telemetry goes stale first (0.5 s), well before the heartbeat times out (3 s).
    let lost = s
        .operator
        .peer
        .wait_text(mark_op, ROVCTL, "rovctl: fault:", secs(3.0));
    assert!(
        lost.is_some(),
        "{:?}",
        s.operator.peer.texts(mark_op, ROVCTL)
    );
    let restarted = s
        .operator
        .peer
        .wait_text(mark_op, ROVCTL, "autopilot restarted", secs(10.0));
    assert!(
        restarted.is_some(),
        "{:?}",
        s.operator.peer.texts(mark_op, ROVCTL)
    );
    let redone = s
        .operator
        .peer
        .wait_text(mark_op, ROVCTL, "start-up redone", secs(20.0));
    assert!(
        redone.is_some(),
        "{:?}\n{}",
        s.operator.peer.texts(mark_op, ROVCTL),
        s.dump()
    );
    assert_eq!(
        s.plant.servo_functions(),
        SCRIPTS,
        "output functions re-applied after the reset"
    );
    s.plant.set_rate(36, 20.0);
    std::thread::sleep(secs(1.0));
    assert!(all_neutral(&s.plant.last_servo().unwrap()));
    // Latched: the operator engages again explicitly (the autopilot came back disarmed).
    s.plant.arm();
    let verdict = s.operator.goto(&setpoint(0.0, 0.0, 1.0, 0.0));
    assert!(verdict.contains("accepted"), "{verdict}");
}

/// Deadman mode: after SIGKILL alone the thrusters are at 1500 within 0.5 s (the script's hold runs
/// out); `rovctl neutral` then restores the original functions from the state file.
#[test]
fn deadman_sigkill_then_neutral() {
    let mut s = Scenario::start("sigkill", "[control]\ncontroller = \"pid\"\n", &[]);
    s.plant.set_rate(36, 50.0);
    s.arm_and_go(2.0);
    std::thread::sleep(secs(3.0));
    assert!(
        !all_neutral(&s.plant.last_servo().unwrap()),
        "thrusters should be working"
    );
    let mark = s.plant.peer.mark();
    let killed = Instant::now();
    s.daemon().signal("KILL");
    assert!(s.daemon.as_mut().unwrap().wait_exit(secs(5.0)).is_some());
    let neutral_at = s
        .plant
        .peer
        .wait_for(mark, secs(2.0), |r| match &r.msg {
            MavMessage::SERVO_OUTPUT_RAW(d) if r.at > killed && all_neutral(&servo8(d)) => {
                Some(r.at)
            }
            _ => None,
        })
        .expect("neutral after SIGKILL");
    let dt = neutral_at.duration_since(killed).as_secs_f64();
    assert!(dt <= 0.5, "all eight at 1500 {dt:.3} s after SIGKILL");
    // The crashed daemon left its functions and the state file; `rovctl neutral` puts them back.
    assert_eq!(s.plant.servo_functions(), SCRIPTS);
    assert!(s.files.state.exists());
    let (code, log) = run_neutral(&s.files, s.plant.port);
    assert_eq!(code, 0, "{log}");
    assert_eq!(s.plant.servo_functions(), MOTORS, "{log}");
    assert!(!s.files.state.exists());
    assert!(all_neutral(&s.plant.last_servo().unwrap()));
}

/// Passthrough mode: someone else driving the outputs is a fault; after SIGKILL the outputs keep the
/// last PWM (the hazard, reproduced), and `rovctl neutral` brings 1500 on all eight and the original
/// functions back.
#[test]
fn passthrough_mismatch_sigkill_hazard_and_neutral() {
    let config = r#"
[control]
controller = "pid"
[output]
mode = "passthrough"
servo_mismatch_limit = 3
"#;
    let mut s = Scenario::start("passthrough", config, &[]);
    assert!(
        s.daemon().log_contains("HAZARD"),
        "the passthrough hazard is stated at start"
    );
    assert_eq!(
        s.plant.servo_functions(),
        [51.0, 52.0, 53.0, 54.0, 55.0, 56.0, 57.0, 58.0]
    );
    s.plant.set_rate(36, 20.0);
    s.arm_and_go(2.0);
    std::thread::sleep(secs(2.0));

    // --- another sender drives channel 1, from its own socket and thread every 0.5 ms: it is the last
    // writer before nearly every SERVO_OUTPUT_RAW whatever the phase of rovctl's 20 Hz against the
    // stream's (the old loop, a 5 ms sleep between STATUSTEXT scans, once showed in only 17 isolated
    // reports of 200: the fault never came), and the count is over the last 40 reports, so even a
    // fraction of them (3 of 40 here) is caught.
    let mark_op = s.operator.peer.mark();
    let mut intruder = Intruder::start(s.plant.port, |_| true);
    // 10 s: the detection takes ~servo_mismatch_limit SERVO_OUTPUT_RAW samples, but on a loaded CI
    // machine (six daemon scenarios on two cores) 4 s once saw no answer at all.
    let fault = wait_mismatch_fault(&s, mark_op, secs(10.0));
    let (text, at) = fault.unwrap_or_else(|| {
        panic!(
            "no OutputMismatch fault: {:?}",
            s.operator.peer.texts(mark_op, ROVCTL)
        )
    });
    assert!(text.contains("of the last 40 reports"), "{text}");
    eprintln!(
        "fault {:.2} s after the intruder started",
        at.duration_since(intruder.started).as_secs_f64()
    );
    assert_neutral_after_fault(&s, &mut intruder);

    // --- engage again once SERVO_OUTPUT_RAW agrees with rovctl again (the window of 40 reports no
    // longer holds 3 of the intruder's; until then the goto is refused, naming SERVO_OUTPUT_RAW)
    let verdict = goto_once_agreed(&s, &setpoint(0.0, 0.0, 3.0, 0.0));
    assert!(verdict.contains("accepted"), "{verdict}");
    // --- then SIGKILL: the outputs keep their last PWM
    std::thread::sleep(secs(2.0));
    let last = s.plant.last_servo().unwrap();
    assert!(!all_neutral(&last), "thrusters should be working: {last:?}");
    s.daemon().signal("KILL");
    assert!(s.daemon.as_mut().unwrap().wait_exit(secs(5.0)).is_some());
    std::thread::sleep(secs(1.5));
    let stuck = s.plant.last_servo().unwrap();
    assert!(
        !all_neutral(&stuck),
        "passthrough should keep the last PWM after SIGKILL: {stuck:?}"
    );
    let (code, log) = run_neutral(&s.files, s.plant.port);
    assert_eq!(code, 0, "{log}");
    std::thread::sleep(secs(0.3));
    assert!(
        all_neutral(&s.plant.last_servo().unwrap()),
        "{:?}",
        s.plant.last_servo()
    );
    assert_eq!(s.plant.servo_functions(), MOTORS);
    assert!(!s.files.state.exists());
}

/// Passthrough mode, the shipped output check (10 mismatches in the last 40 SERVO_OUTPUT_RAW, at the
/// 10 Hz rovctl asks for): an intruder that drives channel 1 in bursts (0.13 s of every 0.37 s, a
/// period that drifts against the reports' 0.1 s) shows in about 40 % of the reports and never in
/// more than three in a row, which the old count of consecutive mismatches (10 in a row) never
/// caught. The fault and neutral thrust follow within bounded time.
#[test]
fn passthrough_intermittent_intruder_faults_and_neutral() {
    let config = r#"
[control]
controller = "pid"
[output]
mode = "passthrough"
"#;
    let s = Scenario::start("intermittent", config, &[]);
    s.arm_and_go(2.0);
    std::thread::sleep(secs(2.0));
    let mark_op = s.operator.peer.mark();
    let mark_plant = s.plant.peer.mark();
    let mut intruder = Intruder::start(s.plant.port, |t| t.as_millis() % 370 < 130);
    let started = intruder.started;
    // Expected by the 25th report or so (2.5 s); 15 s for a loaded machine.
    let fault = wait_mismatch_fault(&s, mark_op, secs(15.0));
    let reports: Vec<[u16; 8]> = s
        .plant
        .servos(mark_plant)
        .into_iter()
        .filter(|(at, _)| *at > started)
        .map(|(_, pwm)| pwm)
        .collect();
    let intruded: Vec<bool> = reports.iter().map(|p| p[0] == 1800).collect();
    let longest = intruded
        .split(|&b| !b)
        .map(<[bool]>::len)
        .max()
        .unwrap_or(0);
    let seen = intruded.iter().filter(|&&b| b).count();
    eprintln!(
        "intruder seen in {seen} of {} SERVO_OUTPUT_RAW, longest run {longest}",
        reports.len()
    );
    let (text, at) = fault.unwrap_or_else(|| {
        panic!(
            "no OutputMismatch fault: intruder seen in {seen} of {} reports (longest run \
             {longest})\n{}",
            reports.len(),
            s.dump()
        )
    });
    assert!(text.contains("of the last 40 reports"), "{text}");
    assert!(
        longest < 10,
        "the intruder must be intermittent for this test: {longest} reports in a row"
    );
    let dt = at.duration_since(started).as_secs_f64();
    eprintln!("fault {dt:.2} s after the intruder started");
    assert!(dt <= 15.0, "fault {dt:.1} s after the intruder started");
    assert!(s.daemon().log_contains("in the last 40 reports"));
    assert_neutral_after_fault(&s, &mut intruder);
}

/// Waits for rovctl's OutputMismatch fault STATUSTEXT since `mark`: its text and when it was seen.
fn wait_mismatch_fault(s: &Scenario, mark: usize, timeout: Duration) -> Option<(String, Instant)> {
    let mut found = None;
    wait_until(timeout, || {
        found = s
            .operator
            .peer
            .texts(mark, ROVCTL)
            .into_iter()
            .find(|t| t.contains("SERVO_OUTPUT_RAW disagrees"))
            .map(|t| (t, Instant::now()));
        found.is_some()
    });
    found
}

/// After the fault rovctl sends neutral: outputs 2..8 read 1500 µs within 1 s while the intruder
/// still holds channel 1, and all eight within 1 s of the intruder stopping.
fn assert_neutral_after_fault(s: &Scenario, intruder: &mut Intruder) {
    let faulted = Instant::now();
    let mark = s.plant.peer.mark();
    let rest = s.plant.peer.wait_for(mark, secs(1.0), |r| match &r.msg {
        MavMessage::SERVO_OUTPUT_RAW(d) if r.at > faulted && all_neutral_but_1(&servo8(d)) => {
            Some(())
        }
        _ => None,
    });
    assert!(
        rest.is_some(),
        "outputs 2..8 not at 1500 within 1 s of the fault: {:?}",
        s.plant.last_servo()
    );
    intruder.stop();
    let stopped = Instant::now();
    let mark = s.plant.peer.mark();
    let all = s.plant.peer.wait_for(mark, secs(1.0), |r| match &r.msg {
        MavMessage::SERVO_OUTPUT_RAW(d) if r.at > stopped && all_neutral(&servo8(d)) => Some(()),
        _ => None,
    });
    assert!(
        all.is_some(),
        "not all eight at 1500 within 1 s of the intruder stopping: {:?}",
        s.plant.last_servo()
    );
}

fn all_neutral_but_1(pwm: &[u16; 8]) -> bool {
    pwm[1..].iter().all(|&p| p == 1500)
}

/// Sends `msg` until rovctl accepts it (at most 10 s: 40 reports at 10 Hz are 4 s); every refusal
/// before must name SERVO_OUTPUT_RAW. Returns the last verdict.
fn goto_once_agreed(s: &Scenario, msg: &MavMessage) -> String {
    let until = Instant::now() + secs(10.0);
    loop {
        let verdict = s.operator.goto(msg);
        if verdict.contains("accepted") || Instant::now() >= until {
            return verdict;
        }
        assert!(verdict.contains("SERVO_OUTPUT_RAW"), "{verdict}");
        std::thread::sleep(secs(0.5));
    }
}

/// Another sender on the plant's link, as a second ground-station client would be, from its own
/// socket and thread: RC_CHANNELS_OVERRIDE with channel 1 at 1800 µs (the others left alone) every
/// 0.5 ms while `on(time since start)`, until stopped or dropped. A SERVO_OUTPUT_RAW shows it unless
/// rovctl's override came after its last write, i.e. within 0.5 ms (more on a loaded machine) before
/// the report.
struct Intruder {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    started: Instant,
}

impl Intruder {
    fn start(plant_port: u16, on: impl Fn(Duration) -> bool + Send + 'static) -> Self {
        let peer = Peer::new(
            GCS,
            Some(std::net::SocketAddr::from(([127, 0, 0, 1], plant_port))),
            0,
        );
        peer.heartbeat.store(false, Ordering::Relaxed);
        let msg = MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
            chan1_raw: 1800,
            chan2_raw: u16::MAX,
            chan3_raw: u16::MAX,
            chan4_raw: u16::MAX,
            chan5_raw: u16::MAX,
            chan6_raw: u16::MAX,
            chan7_raw: u16::MAX,
            chan8_raw: u16::MAX,
            target_system: 1,
            target_component: 1,
            ..RC_CHANNELS_OVERRIDE_DATA::DEFAULT
        });
        let stop = Arc::new(AtomicBool::new(false));
        let started = Instant::now();
        let thread = std::thread::spawn({
            let stop = stop.clone();
            move || {
                while !stop.load(Ordering::Relaxed) {
                    if on(started.elapsed()) {
                        peer.send(&msg);
                    }
                    std::thread::sleep(Duration::from_micros(500));
                }
            }
        });
        Intruder {
            stop,
            thread: Some(thread),
            started,
        }
    }

    fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Intruder {
    fn drop(&mut self) {
        self.stop();
    }
}

/// With a signing key: unsigned, badly signed and replayed setpoints are refused (the active setpoint
/// does not change); signed ones are accepted; the controller can be switched live.
#[test]
fn signing_refuses_unsigned_bad_and_replayed() {
    let dir = scratch("signing-key");
    let key = [0x5a_u8; 32];
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let key_file = dir.join("operator.key");
    std::fs::write(&key_file, format!("{hex}\n")).unwrap();
    let config = format!(
        "[link]\nsigning_key_file = \"{}\"\n[control]\ncontroller = \"pid\"\n",
        key_file.display()
    );
    let s = Scenario::start("signing", &config, &[]);
    let _key_dir = KeyDir(dir);
    let signer = std::sync::Arc::new(rovctl::link::signing::Signer::new(
        rovctl::link::SigningKey::from_bytes(key),
        0,
    ));
    *s.operator.peer.signer.lock().unwrap() = Some(signer.clone());
    s.plant.arm();

    let ask = |msg: &MavMessage, how: &str| -> String {
        let mark = s.operator.peer.mark();
        match how {
            "unsigned" => s.operator.peer.send(msg),
            "signed" => {
                s.operator.peer.send_signed(msg, &signer);
            }
            _ => {
                let wrong = rovctl::link::signing::Signer::new(
                    rovctl::link::SigningKey::from_bytes([1; 32]),
                    0,
                );
                s.operator.peer.send_signed(msg, &wrong);
            }
        }
        s.operator.verdict(mark)
    };
    let v = ask(&setpoint(0.0, 0.0, 1.0, 0.0), "unsigned");
    assert!(v.contains("refused") && v.contains("unsigned"), "{v}");
    let v = ask(&setpoint(0.0, 0.0, 1.0, 0.0), "wrong key");
    assert!(v.contains("refused") && v.contains("bad signature"), "{v}");
    let v = ask(&setpoint(0.0, 0.0, 1.0, 0.0), "signed");
    assert!(v.contains("accepted") && v.contains("D1.0"), "{v}");
    let mark = s.operator.peer.mark();
    let replayable = s
        .operator
        .peer
        .send_signed(&setpoint(0.0, 0.0, 1.5, 0.0), &signer);
    let v = s.operator.verdict(mark);
    assert!(v.contains("accepted") && v.contains("D1.5"), "{v}");
    let v = ask(&setpoint(0.0, 0.0, 1.0, 0.0), "signed");
    assert!(v.contains("accepted") && v.contains("D1.0"), "{v}");
    let mark = s.operator.peer.mark();
    s.operator.peer.send_bytes(&replayable);
    let v = s.operator.verdict(mark);
    assert!(v.contains("refused") && v.contains("replayed"), "{v}");
    std::thread::sleep(secs(1.0));
    let target = s.operator.target(mark).expect("POSITION_TARGET_LOCAL_NED");
    assert!(
        (target[2] - 1.0).abs() < 1e-3,
        "active setpoint after the replay: {target:?}"
    );

    // Commands need signing too; a signed one switches the controller live.
    let mark = s.operator.peer.mark();
    s.operator.peer.send(&command_long(
        ROVCTL,
        MavCmd::MAV_CMD_USER_1,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    let ack = s.operator.peer.wait_for(mark, secs(3.0), |r| match &r.msg {
        MavMessage::COMMAND_ACK(d) if r.from == ROVCTL => Some(d.result),
        _ => None,
    });
    assert_eq!(ack, Some(MavResult::MAV_RESULT_DENIED));
    let mark = s.operator.peer.mark();
    s.operator.peer.send_signed(
        &command_long(
            ROVCTL,
            MavCmd::MAV_CMD_USER_1,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ),
        &signer,
    );
    assert!(s
        .operator
        .peer
        .wait_text(mark, ROVCTL, "controller mpc", secs(3.0))
        .is_some());
}

/// Removes the key's directory at the end of the test.
struct KeyDir(std::path::PathBuf);

impl Drop for KeyDir {
    fn drop(&mut self) {
        cleanup(&self.0);
    }
}

fn servo8(d: &SERVO_OUTPUT_RAW_DATA) -> [u16; 8] {
    [
        d.servo1_raw,
        d.servo2_raw,
        d.servo3_raw,
        d.servo4_raw,
        d.servo5_raw,
        d.servo6_raw,
        d.servo7_raw,
        d.servo8_raw,
    ]
}
