//! `rovctl sim` over real loopback sockets (ephemeral ports), in real time, with a client written
//! directly on the mavlink crate's frame functions. Each test is a few seconds; cargo runs them in
//! parallel threads. Time windows are generous where the host's scheduling enters (the machine is
//! shared), tight where ArduSub's behaviour is the point.

mod sim_support;

use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;
use sim_support::*;
use std::io::Read;
use std::time::{Duration, Instant};

const S: Duration = Duration::from_secs(1);
// Waits for a stream message allow 3 S: on a loaded machine (the CI host runs several builds) a 10 Hz
// stream can miss a one-second window; a correct plant still passes at once, a wrong one still fails.
const SERVO_OUTPUT_RAW_ID: u32 = 36;

fn heartbeat(c: &mut Client, timeout: Duration) -> Option<(MavHeader, HEARTBEAT_DATA)> {
    c.wait_for(timeout, |h, m| match m {
        MavMessage::HEARTBEAT(hb) if h.system_id == 1 && h.component_id == 1 => {
            Some((*h, hb.clone()))
        }
        _ => None,
    })
}

#[test]
fn heartbeat_fields_and_every_peer_hears_them() {
    let plant = serve(sim(), false);
    let mut a = Client::udp(plant.addr, GCS);
    let mut b = Client::udp(plant.addr, DAEMON);
    let (h, hb) = heartbeat(&mut a, 2 * S).expect("heartbeat at 1 Hz");
    assert_eq!((h.system_id, h.component_id), (1, 1));
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert!(!hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert_eq!(hb.custom_mode, 19);
    assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
    assert_eq!(hb.mavlink_version, 3);
    assert!(
        heartbeat(&mut b, 2 * S).is_some(),
        "a second peer is served too"
    );
    // Default streams arrive without asking.
    let att = a.wait_for(S, |_, m| matches!(m, MavMessage::ATTITUDE(_)).then_some(()));
    assert!(att.is_some());
}

#[test]
fn parameter_set_read_unknown_and_refused() {
    let plant = serve(sim(), false);
    let mut c = Client::udp(plant.addr, GCS);
    assert_eq!(c.set_param("SERVO1_FUNCTION", 51.0), Some(51.0));
    c.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "SERVO1_FUNCTION".into(),
    }));
    let read = c.wait_for(2 * S, |_, m| match m {
        MavMessage::PARAM_VALUE(p) if p.param_id.to_str() == Ok("SERVO1_FUNCTION") => {
            Some((p.param_value, p.param_type))
        }
        _ => None,
    });
    assert_eq!(read, Some((51.0, MavParamType::MAV_PARAM_TYPE_INT16)));
    // Out of range: answered with the unchanged value.
    assert_eq!(c.set_param("SCR_ENABLE", 5.0), Some(1.0));
    // Unknown: no answer at all.
    c.send(&param_set_msg("NO_SUCH_PARAM", 1.0));
    let any = c.wait_for(S, |_, m| {
        matches!(m, MavMessage::PARAM_VALUE(_)).then_some(())
    });
    assert!(any.is_none());
    // REQUEST_MESSAGE: the ACK, then the message.
    assert_eq!(
        c.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let v = c.wait_for(S, |_, m| match m {
        MavMessage::AUTOPILOT_VERSION(v) => Some(v.flight_sw_version),
        _ => None,
    });
    assert!(v.is_some());
}

/// Over the wire: outputs 1..8 set to functions `first_function`.. + 7, SERVO_OUTPUT_RAW at 50 Hz,
/// armed; each step must be accepted.
fn set_up_outputs_and_arm(c: &mut Client, first_function: u16) {
    for n in 1..=8u16 {
        let function = f32::from(first_function + n - 1);
        assert_eq!(
            c.set_param(&format!("SERVO{n}_FUNCTION"), function),
            Some(function)
        );
    }
    assert_eq!(
        c.set_interval(SERVO_OUTPUT_RAW_ID, 20_000.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(
        c.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
}

#[test]
fn arm_override_reaches_servo_output_raw_and_strangers_are_ignored() {
    let plant = serve(sim(), false);
    let mut c = Client::udp(plant.addr, GCS);
    set_up_outputs_and_arm(&mut c, 51);
    let (_, hb) = heartbeat(&mut c, 2 * S).unwrap();
    assert!(hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert_eq!(hb.system_status, MavState::MAV_STATE_ACTIVE);
    let pwm = [1600, 1610, 1620, 1630, 1640, 1650, 1660, 1670];
    c.send_as(DAEMON, &override_msg(pwm));
    let seen = c.wait_for(S, |_, m| match m {
        MavMessage::SERVO_OUTPUT_RAW(s) if servo8(s) == pwm => Some(()),
        _ => None,
    });
    assert!(seen.is_some(), "override → SERVO_OUTPUT_RAW");
    // Another system id is not the GCS: ignored.
    let mut stranger = Client::udp(
        plant.addr,
        MavHeader {
            system_id: 200,
            component_id: 191,
            sequence: 0,
        },
    );
    stranger.send(&override_msg([1900; 8]));
    std::thread::sleep(Duration::from_millis(200));
    c.collect(Duration::from_millis(10));
    assert_eq!(c.servo_outputs(3 * S), Some(pwm));
}

#[test]
fn passthrough_holds_after_rc_override_time() {
    let plant = serve(sim(), false);
    let mut c = Client::udp(plant.addr, GCS);
    assert_eq!(c.set_param("SERVO1_FUNCTION", 51.0), Some(51.0));
    assert_eq!(c.set_param("RC_OVERRIDE_TIME", 1.0), Some(1.0));
    // As on ArduSub SITL (the pilot-input failsafe would recentre channel 1 after 3 s).
    assert_eq!(c.set_param("FS_PILOT_INPUT", 0.0), Some(0.0));
    assert_eq!(
        c.set_interval(SERVO_OUTPUT_RAW_ID, 100_000.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    c.send(&override_msg([
        1650, 65535, 65535, 65535, 65535, 65535, 65535, 65535,
    ]));
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_millis(2200));
    c.collect(Duration::from_millis(10));
    let out = c.servo_outputs(3 * S).unwrap();
    assert!(t0.elapsed() > Duration::from_secs(2));
    assert_eq!(
        out[0], 1650,
        "the hazard: the output keeps the last PWM after the override expired"
    );
}

#[test]
fn script_outputs_return_to_trim_about_250_ms_after_the_last_override() {
    let plant = serve(sim(), false);
    let mut c = Client::udp(plant.addr, DAEMON);
    set_up_outputs_and_arm(&mut c, 94);
    let mut last_sent = Instant::now();
    for _ in 0..20 {
        c.send(&override_msg([1700; 8]));
        last_sent = Instant::now();
        c.collect(Duration::from_millis(50));
    }
    let during = c.servo_outputs(Duration::from_millis(100));
    assert_eq!(during, Some([1700; 8]));
    let back = c.wait_for(S, |_, m| match m {
        MavMessage::SERVO_OUTPUT_RAW(s) if servo8(s) == [1500; 8] => Some(Instant::now()),
        _ => None,
    });
    let dt = back.expect("back to 1500").duration_since(last_sent);
    // Plant: 250 ms hold + ≤ 20 ms script period + ≤ 20 ms sampling. ArduSub SITL: 256-279 ms.
    assert!(
        dt >= Duration::from_millis(240) && dt <= Duration::from_millis(340),
        "neutral after {dt:?}"
    );
}

#[test]
fn motor_outputs_go_neutral_on_disarm_and_on_pilot_input_failsafe() {
    let plant = serve(sim(), false);
    let mut c = Client::udp(plant.addr, GCS);
    assert_eq!(c.set_param("FS_PILOT_TIMEOUT", 1.0), Some(1.0));
    assert_eq!(
        c.set_interval(SERVO_OUTPUT_RAW_ID, 20_000.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let disarm = [0.0; 7];
    let forward = [1500, 1500, 1500, 1500, 1700, 1500, 1500, 1500];
    let mixed = [1300, 1300, 1700, 1700, 1500, 1500, 1500, 1500];
    assert_eq!(
        c.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    c.send(&override_msg(forward));
    let want = |target: [u16; 8]| {
        move |_: &MavHeader, m: &MavMessage| match m {
            MavMessage::SERVO_OUTPUT_RAW(s) if servo8(s) == target => Some(Instant::now()),
            _ => None,
        }
    };
    assert!(
        c.wait_for(S, want(mixed)).is_some(),
        "Vectored_6DOF: forward"
    );
    let t = Instant::now();
    c.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm);
    let neutral = c.wait_for(S, want([1500; 8])).expect("neutral on disarm");
    assert!(neutral.duration_since(t) < Duration::from_millis(300));
    // Armed again, one override, then silence: the input persists past the override, the pilot-input
    // failsafe recentres and disarms after FS_PILOT_TIMEOUT.
    c.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm);
    c.send(&override_msg(forward));
    let last = Instant::now();
    assert!(c.wait_for(S, want(mixed)).is_some());
    let neutral = c
        .wait_for(3 * S, want([1500; 8]))
        .expect("neutral after the failsafe");
    let dt = neutral.duration_since(last);
    assert!(
        dt > Duration::from_millis(900) && dt < Duration::from_millis(1500),
        "{dt:?}"
    );
    let (_, hb) = heartbeat(&mut c, 2 * S).unwrap();
    assert!(!hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
}

#[test]
fn message_intervals_are_honoured_within_ten_percent() {
    let plant = serve(sim(), false);
    let mut c = Client::udp(plant.addr, GCS);
    let rates = [(30u32, 50.0), (137, 20.0), (33, 5.0)];
    for (id, hz) in rates {
        assert_eq!(
            c.set_interval(id, (1e6 / hz) as f32),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
    }
    assert_eq!(
        c.set_interval(1, -1.0),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    c.collect(Duration::from_millis(300));
    let window = Duration::from_secs(3);
    let got = c.collect(window);
    let count = |id: u32| {
        got.iter()
            .filter(|(_, _, m)| mavlink::Message::message_id(m) == id)
            .count()
    };
    for (id, hz) in rates {
        let n = count(id) as f64;
        let expected = hz * window.as_secs_f64();
        assert!(
            (n - expected).abs() <= 0.1 * expected,
            "message {id}: {n} in 3 s, expected {expected}"
        );
    }
    assert_eq!(count(1), 0, "SYS_STATUS off");
}

#[test]
fn tcp_server_speaks_the_same_protocol() {
    let plant = serve(sim(), true);
    let mut stream = std::net::TcpStream::connect(plant.addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut buf = Vec::new();
    mavlink::write_v2_msg(&mut buf, GCS, &param_set_msg("SERVO9_FUNCTION", 59.0)).unwrap();
    std::io::Write::write_all(&mut stream, &buf).unwrap();
    let deadline = Instant::now() + 3 * S;
    let mut bytes = Vec::new();
    let (mut heartbeat_seen, mut param_seen) = (false, false);
    while Instant::now() < deadline && !(heartbeat_seen && param_seen) {
        let mut chunk = [0u8; 4096];
        if let Ok(n) = stream.read(&mut chunk) {
            bytes.extend_from_slice(&chunk[..n]);
        }
        let mut reader = mavlink::MavlinkReader::new(bytes.as_slice());
        while let Ok((_, m)) = reader.read_any_message::<MavMessage>() {
            match m {
                MavMessage::HEARTBEAT(hb) => {
                    heartbeat_seen |= hb.mavtype == MavType::MAV_TYPE_SUBMARINE
                }
                MavMessage::PARAM_VALUE(p) => {
                    param_seen |=
                        p.param_id.to_str() == Ok("SERVO9_FUNCTION") && p.param_value == 59.0
                }
                _ => {}
            }
        }
    }
    assert!(heartbeat_seen && param_seen);
}

#[test]
fn reboot_pauses_heartbeats_then_boots() {
    let plant = serve(sim_with(|c| c.persona.reboot_s = 1.5), false);
    let mut c = Client::udp(plant.addr, GCS);
    assert!(heartbeat(&mut c, 2 * S).is_some());
    assert_eq!(
        c.command(
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    let t = Instant::now();
    let quiet = c.collect(Duration::from_millis(1300));
    assert!(
        !quiet
            .iter()
            .any(|(_, _, m)| matches!(m, MavMessage::HEARTBEAT(_))),
        "no heartbeat while rebooting"
    );
    let boot_text = c.wait_for(2 * S, |_, m| match m {
        MavMessage::STATUSTEXT(st) if st.text.to_str().unwrap_or("").starts_with("ArduSub V") => {
            Some(Instant::now())
        }
        _ => None,
    });
    let dt = boot_text.expect("boot text").duration_since(t);
    assert!(
        dt > Duration::from_millis(1400) && dt < Duration::from_millis(2500),
        "{dt:?}"
    );
    assert!(heartbeat(&mut c, 2 * S).is_some());
    drop(plant.stop());
}
