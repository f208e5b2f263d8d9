//! The ArduSub persona in simulated time, without sockets: exact timing of overrides, holds, failsafes
//! and reboots, against the behaviour documented in ArduPilot's source and measured on ArduSub SITL
//! (see the reference notes quoted in each test).

mod sim_support;

use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;
use rovctl::sim::Sim;
use sim_support::*;

const NEUTRAL: [u16; 8] = [1500; 8];

/// MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 = 1: reboot the autopilot); its ack.
fn reboot(s: &mut Sim) -> Option<MavResult> {
    command(
        s,
        MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .0
}

#[test]
fn boots_disarmed_in_manual_with_motors_neutral() {
    let mut s = sim();
    s.run_for(1.5);
    let hb = drain(&mut s)
        .into_iter()
        .find_map(|(h, m)| match m {
            MavMessage::HEARTBEAT(hb) => Some((h, hb)),
            _ => None,
        })
        .expect("heartbeat within 1.5 s");
    assert_eq!((hb.0.system_id, hb.0.component_id), (1, 1));
    let hb = hb.1;
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert!(!hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert!(hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
    assert_eq!(hb.custom_mode, 19, "MANUAL");
    assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
    assert_eq!(hb.mavlink_version, 3);
    // Motor1..8 on outputs 1..8 (ArduSub default): 1500 while disarmed; outputs 9..16 no pulse.
    let out = servo(&s);
    assert_eq!(&out[..8], &NEUTRAL);
    assert_eq!(&out[8..], &[0; 8]);
}

#[test]
fn param_list_read_and_unknown() {
    let mut s = sim();
    drain(&mut s);
    s.handle(
        &GCS,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    let all = param_values(&drain(&mut s));
    assert!(all.len() > 80, "{} parameters", all.len());
    assert!(all.iter().all(|p| p.param_count as usize == all.len()));
    let names: Vec<_> = all
        .iter()
        .map(|p| p.param_id.to_str().unwrap().to_owned())
        .collect();
    for n in [
        "SERVO16_FUNCTION",
        "SERVO1_TRIM",
        "SCR_ENABLE",
        "RC_OVERRIDE_TIME",
        "MAV_GCS_SYSID",
        "SYSID_MYGCS",
        "FS_PILOT_INPUT",
        "FS_PILOT_TIMEOUT",
        "FS_GCS_ENABLE",
        "ARMING_CHECK",
        "SIM_NOISE",
        "SIM_CUR_SPD",
        "SIM_BATT_VOLT",
        "SIM_DVL_ENABLE",
    ] {
        assert!(names.iter().any(|x| x == n), "{n} missing");
    }
    // By index and by name.
    let read = |s: &mut rovctl::sim::Sim, index: i16, name: &str| {
        s.handle(
            &GCS,
            &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: index,
                target_system: 1,
                target_component: 1,
                param_id: name.into(),
            }),
        );
        param_values(&drain(s))
    };
    let by_name = read(&mut s, -1, "RC_OVERRIDE_TIME");
    assert_eq!(by_name.len(), 1);
    assert_eq!(by_name[0].param_value, 3.0);
    let by_index = read(&mut s, by_name[0].param_index as i16, "");
    assert_eq!(by_index[0].param_id.to_str().unwrap(), "RC_OVERRIDE_TIME");
    // ArduPilot sends nothing for a name it does not have.
    assert!(read(&mut s, -1, "NO_SUCH_PARAM").is_empty());
    assert!(set_param(&mut s, "NO_SUCH_PARAM", 1.0).is_empty());
}

#[test]
fn out_of_range_set_is_refused_with_the_unchanged_value() {
    let mut s = sim();
    let pv = set_param(&mut s, "SERVO3_FUNCTION", 500.0);
    assert_eq!(pv.len(), 1);
    assert_eq!(pv[0].param_value, 35.0);
    let pv = set_param(&mut s, "MOT_1_DIRECTION", 0.0);
    assert_eq!(pv[0].param_value, 1.0);
    let pv = set_param(&mut s, "MAV_GCS_SYSID", 0.0);
    assert_eq!(pv[0].param_value, 255.0);
    // In range: stored, and the old name reads the same value.
    assert_eq!(
        set_param(&mut s, "MAV_GCS_SYSID", 250.0)[0].param_value,
        250.0
    );
    assert_eq!(
        set_param(&mut s, "SYSID_MYGCS", 250.0)[0].param_value,
        250.0
    );
}

#[test]
fn messages_for_another_system_are_ignored() {
    let mut s = sim();
    drain(&mut s);
    s.handle(
        &GCS,
        &MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 51.0,
            target_system: 2,
            target_component: 1,
            param_id: "SERVO1_FUNCTION".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    assert!(param_values(&drain(&mut s)).is_empty());
    assert_eq!(s.persona().params.get("SERVO1_FUNCTION"), Some(33.0));
}

/// ardusub-interface.md: "with passthrough and no RC receiver, an expired override changes nothing ...
/// the output keeps the last PWM indefinitely"; "no arming gate". Measured on SITL, where the
/// pilot-input failsafe is compiled out: FS_PILOT_INPUT = 0 here.
#[test]
fn passthrough_copies_overrides_armed_or_not_and_holds_after_timeout() {
    let mut s = sim_with(|c| {
        c.persona.params.insert("FS_PILOT_INPUT".into(), 0.0);
    });
    set_functions(&mut s, 51);
    s.run_for(0.1);
    // After boot ArduSub's init_rc_in put 1500 on channels 1..8.
    assert_eq!(first8(&s), NEUTRAL);
    let pwm = [1600, 1610, 1620, 1630, 1640, 1650, 1660, 1670];
    s.handle(&GCS, &override_msg(pwm));
    s.run_for(0.01);
    assert_eq!(first8(&s), pwm, "disarmed, still live");
    // Well past RC_OVERRIDE_TIME (3 s): no receiver writes the input, the output stays.
    s.run_for(60.0);
    assert!(!s.persona().armed());
    assert_eq!(first8(&s), pwm);
    // Releasing a channel (0) does not bring it back either.
    s.handle(
        &GCS,
        &override_msg([0, 65535, 65535, 65535, 65535, 65535, 65535, 65535]),
    );
    s.run_for(0.01);
    assert_eq!(first8(&s)[0], 1600);
}

/// On a real vehicle FS_PILOT_INPUT (default 2) recentres the six pilot channels after
/// FS_PILOT_TIMEOUT ("neutralises only the six mapped pilot channels"): passthrough outputs on RCIN1..6
/// go to 1500, RCIN7 and 8 keep their last PWM.
#[test]
fn pilot_input_failsafe_recentres_only_channels_1_to_6() {
    let mut s = sim();
    set_functions(&mut s, 51);
    let pwm = [1600, 1610, 1620, 1630, 1640, 1650, 1660, 1670];
    s.handle(&GCS, &override_msg(pwm));
    s.run_for(2.9);
    assert_eq!(first8(&s), pwm);
    s.run_for(0.2);
    assert_eq!(first8(&s), [1500, 1500, 1500, 1500, 1500, 1500, 1660, 1670]);
    s.run_for(60.0);
    assert_eq!(first8(&s), [1500, 1500, 1500, 1500, 1500, 1500, 1660, 1670]);
}

#[test]
fn passthrough_with_a_receiver_returns_to_the_sticks() {
    let mut s = sim();
    set_functions(&mut s, 51);
    assert_eq!(set_param(&mut s, "SIM_RC_FAIL", 0.0)[0].param_value, 0.0);
    s.handle(&GCS, &override_msg([1700; 8]));
    s.run_for(0.5);
    assert_eq!(first8(&s), [1700; 8]);
    s.run_for(3.0);
    assert_eq!(first8(&s), NEUTRAL);
}

#[test]
fn override_from_another_system_is_ignored() {
    let mut s = sim();
    set_functions(&mut s, 51);
    let stranger = MavHeader {
        system_id: 200,
        component_id: 191,
        sequence: 0,
    };
    s.handle(&stranger, &override_msg([1800; 8]));
    s.run_for(0.1);
    assert_eq!(first8(&s), NEUTRAL);
    // Once MAV_GCS_SYSID names it, it is the GCS.
    set_param(&mut s, "MAV_GCS_SYSID", 200.0);
    s.handle(&stranger, &override_msg([1800; 8]));
    s.run_for(0.1);
    assert_eq!(first8(&s), [1800; 8]);
}

#[test]
fn override_time_zero_disables_overrides() {
    let mut s = sim();
    set_functions(&mut s, 51);
    s.run_for(3.5); // let the boot overrides expire
    set_param(&mut s, "RC_OVERRIDE_TIME", 0.0);
    s.handle(&GCS, &override_msg([1800; 8]));
    s.run_for(0.1);
    assert_eq!(first8(&s), NEUTRAL);
}

/// ardusub-interface.md, "An autopilot-side deadman": each override from the GCS system id and the daemon's
/// component holds the Script outputs 250 ms, then SERVOn_TRIM; neutral while disarmed; 1100..1900 clamp.
#[test]
fn script_outputs_hold_250_ms_then_return_to_trim() {
    let mut s = sim();
    set_functions(&mut s, 94);
    s.run_for(0.1);
    assert_eq!(first8(&s), NEUTRAL, "scripting on: trim at boot");
    assert_eq!(arm(&mut s, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    for _ in 0..20 {
        s.handle(
            &DAEMON,
            &override_msg([1700, 1300, 2000, 1000, 0, 65535, 1550, 1450]),
        );
        s.run_for(0.05);
    }
    assert_eq!(first8(&s), [1700, 1300, 1900, 1100, 1500, 1500, 1550, 1450]);
    let last_us = s.now_us();
    s.handle(&DAEMON, &override_msg([1700; 8]));
    // The script applies it on its next run (within script_period_s = 20 ms), then holds 250 ms.
    s.run_for(0.24);
    assert_eq!(first8(&s), [1700; 8]);
    let mut back_us = None;
    while s.now_us() < last_us + 400_000 {
        s.step();
        if first8(&s) == NEUTRAL {
            back_us = Some(s.now_us() - last_us);
            break;
        }
    }
    let dt_us = back_us.expect("neutral within 400 ms");
    assert!(
        (250_000..=275_000).contains(&dt_us),
        "back to trim after {dt_us} µs"
    );
}

#[test]
fn script_ignores_other_components_and_is_neutral_disarmed() {
    let mut s = sim();
    set_functions(&mut s, 94);
    arm(&mut s, true);
    s.handle(&GCS, &override_msg([1700; 8])); // component 190, not the daemon
    s.run_for(0.05);
    assert_eq!(first8(&s), NEUTRAL);
    s.handle(&DAEMON, &override_msg([1700; 8]));
    s.run_for(0.05);
    assert_eq!(first8(&s), [1700; 8]);
    arm(&mut s, false);
    s.run_for(0.05);
    assert_eq!(first8(&s), NEUTRAL, "disarm → neutral while the hold lasts");
    s.handle(&DAEMON, &override_msg([1700; 8]));
    s.run_for(0.05);
    assert_eq!(first8(&s), NEUTRAL, "overrides while disarmed → neutral");
}

/// "with SCR_ENABLE = 0 (or the script missing) these outputs emit no pulse (SERVO_OUTPUT_RAW reads 0)".
/// SCR_ENABLE takes effect after a reboot.
#[test]
fn script_outputs_emit_no_pulse_without_scripting() {
    let mut s = sim_with(|c| {
        c.persona.params.insert("SCR_ENABLE".into(), 0.0);
        for n in 1..=8 {
            c.persona
                .params
                .insert(format!("SERVO{n}_FUNCTION"), (93 + n) as f64);
        }
    });
    arm(&mut s, true);
    s.handle(&DAEMON, &override_msg([1700; 8]));
    s.run_for(0.1);
    assert_eq!(first8(&s), [0; 8]);
    // Turning scripting on changes nothing until the autopilot reboots.
    assert_eq!(set_param(&mut s, "SCR_ENABLE", 1.0)[0].param_value, 1.0);
    s.run_for(0.1);
    assert_eq!(first8(&s), [0; 8]);
    arm(&mut s, false);
    let ack = reboot(&mut s);
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    // reboot_s = 3 s, then the script's text 1 s after boot.
    s.run_for(4.5);
    assert_eq!(first8(&s), NEUTRAL);
    let texts: Vec<String> = drain(&mut s)
        .into_iter()
        .filter_map(|(_, m)| match m {
            MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_owned()),
            _ => None,
        })
        .collect();
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("rovctl deadman: running")),
        "{texts:?}"
    );
}

#[test]
fn motors_follow_the_vectored_mixer_and_go_neutral_on_disarm() {
    let mut s = sim();
    arm(&mut s, true);
    // Forward (channel 5) at +0.5: motors 1..4 have forward factors -1, -1, +1, +1.
    s.handle(
        &GCS,
        &override_msg([1500, 1500, 1500, 1500, 1700, 1500, 1500, 1500]),
    );
    s.run_for(0.05);
    assert_eq!(first8(&s), [1300, 1300, 1700, 1700, 1500, 1500, 1500, 1500]);
    // Throttle (channel 3) up +0.5: verticals have throttle factor -1.
    s.handle(
        &GCS,
        &override_msg([1500, 1500, 1700, 1500, 1500, 1500, 1500, 1500]),
    );
    s.run_for(0.05);
    assert_eq!(first8(&s), [1500, 1500, 1500, 1500, 1300, 1300, 1300, 1300]);
    arm(&mut s, false);
    s.run_for(0.01);
    assert_eq!(first8(&s), NEUTRAL);
}

/// FS_PILOT_INPUT = 2: "disarm after FS_PILOT_TIMEOUT 3 s"; it recentres channels 1..6 only.
#[test]
fn pilot_input_failsafe_disarms_and_motors_go_neutral() {
    let mut s = sim();
    arm(&mut s, true);
    s.handle(
        &GCS,
        &override_msg([1500, 1500, 1500, 1500, 1700, 1500, 1500, 1500]),
    );
    s.run_for(2.9);
    assert!(s.persona().armed());
    assert_eq!(
        first8(&s)[2],
        1700,
        "the last input persists after the override expires"
    );
    s.run_for(0.2);
    assert!(!s.persona().armed());
    assert_eq!(first8(&s), NEUTRAL);
    assert_eq!(s.persona().rc.radio_in(5), 1500);
    let texts = drain(&mut s)
        .into_iter()
        .filter(|(_, m)| matches!(m, MavMessage::STATUSTEXT(t) if t.text.to_str() == Ok("Lost manual control")))
        .count();
    assert_eq!(texts, 1);
}

#[test]
fn manual_control_becomes_overrides_of_channels_1_to_11() {
    let mut s = sim();
    set_functions(&mut s, 51);
    s.handle(
        &GCS,
        &MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x: 500,
            y: -500,
            z: 750,
            r: 250,
            buttons: 0,
            target: 1,
            ..Default::default()
        }),
    );
    s.run_for(0.01);
    // JS_GAIN 0.5: x, y, r scale by 400·0.5/1000 = 0.2 µs per unit; z by 0.4 around 500.
    assert_eq!(first8(&s), [1500, 1500, 1600, 1550, 1600, 1400, 1500, 1500]);
}

#[test]
fn set_mode_echoes_and_refuses_position_modes_without_dvl() {
    let mut s = sim();
    let (ack, _) = command(
        &mut s,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(s.persona().heartbeat().custom_mode, 2);
    set_param(&mut s, "SIM_DVL_ENABLE", 0.0);
    let (ack, _) = command(
        &mut s,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(ack, Some(MavResult::MAV_RESULT_FAILED));
    let (ack, _) = command(
        &mut s,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 42.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(ack, Some(MavResult::MAV_RESULT_UNSUPPORTED));
}

#[test]
fn reboot_silences_then_boots_with_parameters_kept() {
    let mut s = sim_with(|c| c.persona.reboot_s = 2.0);
    set_param(&mut s, "SERVO1_FUNCTION", 51.0);
    arm(&mut s, true);
    let ack = reboot(&mut s);
    assert_eq!(
        ack,
        Some(MavResult::MAV_RESULT_FAILED),
        "ArduPilot refuses to reboot while armed"
    );
    arm(&mut s, false);
    let ack = reboot(&mut s);
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    s.run_for(1.9);
    let silent = drain(&mut s);
    // Only the DVL (on the companion, not in the autopilot) keeps talking.
    assert!(
        silent.iter().all(|(_, m)| matches!(
            m,
            MavMessage::VISION_POSITION_DELTA(_) | MavMessage::DISTANCE_SENSOR(_)
        )),
        "the autopilot says nothing while it reboots"
    );
    assert_eq!(first8(&s), [0; 8], "no pulses while rebooting");
    s.run_for(1.2);
    let after = drain(&mut s);
    let hb_count = after
        .iter()
        .filter(|(_, m)| matches!(m, MavMessage::HEARTBEAT(_)))
        .count();
    assert!(hb_count >= 1);
    assert_eq!(
        s.persona().params.get("SERVO1_FUNCTION"),
        Some(51.0),
        "parameters persist"
    );
    assert!(s.persona().time_boot_ms(s.now_us()) < 1500);
}

#[test]
fn storage_erase_or_sim_reboot_2_reset_parameters() {
    let mut s = sim_with(|c| c.persona.reboot_s = 0.5);
    set_param(&mut s, "SERVO1_FUNCTION", 94.0);
    let (ack, _) = command(
        &mut s,
        MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
        [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(
        s.persona().params.get("SERVO1_FUNCTION"),
        Some(94.0),
        "until the reboot"
    );
    reboot(&mut s);
    s.run_for(1.0);
    assert_eq!(s.persona().params.get("SERVO1_FUNCTION"), Some(33.0));
    // The test hook: SIM_REBOOT = 2 reboots even while armed and resets everything.
    set_param(&mut s, "SERVO2_FUNCTION", 52.0);
    arm(&mut s, true);
    let pv = set_param(&mut s, "SIM_REBOOT", 2.0);
    assert_eq!(pv[0].param_value, 2.0);
    assert!(s.persona().rebooting());
    assert!(!s.persona().armed());
    s.run_for(1.0);
    assert_eq!(s.persona().params.get("SERVO2_FUNCTION"), Some(34.0));
    assert_eq!(s.persona().params.get("SIM_REBOOT"), Some(0.0));
}

#[test]
fn streams_follow_set_message_interval_and_request_data_stream() {
    let mut s = sim();
    let count = |s: &mut rovctl::sim::Sim, secs: f64, f: fn(&MavMessage) -> bool| {
        drain(s);
        s.run_for(secs);
        drain(s).iter().filter(|(_, m)| f(m)).count()
    };
    let att = |m: &MavMessage| matches!(m, MavMessage::ATTITUDE(_));
    // Whole intervals in a window that starts at an arbitrary phase: exact to ±1.
    let near = |n: usize, expected: usize| n.abs_diff(expected) <= 1;
    let n = count(&mut s, 10.0, att);
    assert!(near(n, 100), "ATTITUDE default 10 Hz: {n} in 10 s");
    let (ack, _) = command(
        &mut s,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [30.0, 20_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    let n = count(&mut s, 10.0, att);
    assert!(near(n, 500), "{n}");
    command(
        &mut s,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [30.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(count(&mut s, 2.0, att), 0);
    command(
        &mut s,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [30.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let n = count(&mut s, 10.0, att);
    assert!(near(n, 100), "{n}");
    let (ack, _) = command(
        &mut s,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [9999.0, 1e5, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(ack, Some(MavResult::MAV_RESULT_FAILED));
    #[allow(deprecated)]
    s.handle(
        &GCS,
        &MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
            req_message_rate: 20,
            target_system: 1,
            target_component: 1,
            req_stream_id: MavDataStream::MAV_DATA_STREAM_RC_CHANNELS,
            start_stop: 1,
        }),
    );
    let sor = |m: &MavMessage| matches!(m, MavMessage::SERVO_OUTPUT_RAW(_));
    let n = count(&mut s, 5.0, sor);
    assert!(near(n, 100), "SERVO_OUTPUT_RAW at 20 Hz: {n} in 5 s");
}

#[test]
fn request_message_sends_once_after_the_ack() {
    let mut s = sim();
    let (ack, out) = command(
        &mut s,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    let v = out
        .iter()
        .find_map(|m| match m {
            MavMessage::AUTOPILOT_VERSION(v) => Some(v.flight_sw_version),
            _ => None,
        })
        .expect("AUTOPILOT_VERSION");
    // 4.5.0 official: major << 24 | minor << 16 | patch << 8 | 255.
    assert_eq!(v, (4 << 24) | (5 << 16) | 255);
    let (_, out) = command(
        &mut s,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [137.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert!(out
        .iter()
        .any(|m| matches!(m, MavMessage::SCALED_PRESSURE2(_))));
}

#[test]
fn local_position_only_with_a_position_source() {
    let mut s = sim();
    drain(&mut s);
    s.run_for(2.0);
    assert!(drain(&mut s)
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::LOCAL_POSITION_NED(_))));
    set_param(&mut s, "SIM_DVL_ENABLE", 0.0);
    s.run_for(2.0);
    let out = drain(&mut s);
    assert!(!out
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::LOCAL_POSITION_NED(_))));
    assert!(!out
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::VISION_POSITION_DELTA(_))));
    let gpi = out.iter().find_map(|(_, m)| match m {
        MavMessage::GLOBAL_POSITION_INT(g) => Some(g.lat),
        _ => None,
    });
    assert_eq!(gpi, Some(0), "no position: no latitude");
}

#[test]
fn gcs_failsafe_disarms_after_the_gcs_falls_silent() {
    let mut s = sim_with(|c| {
        c.persona.params.insert("FS_PILOT_INPUT".into(), 0.0);
    });
    arm(&mut s, true);
    s.handle(&GCS, &heartbeat_gcs());
    s.run_for(4.9);
    assert!(s.persona().armed());
    s.run_for(0.2);
    assert!(!s.persona().armed(), "FS_GCS_ENABLE 2, FS_GCS_TIMEOUT 5 s");
}

/// ArduPilot calibrates each barometer's ground pressure at boot and keeps it in BARO1/2_GND_PRESS,
/// flagged internal: readable by name, absent from a full list (measured on SITL: BARO1_GND_PRESS
/// 102104.7, BARO2_GND_PRESS 102968.1, BARO_PRIMARY 0; ../shared/reference/ardusub-sitl.md). Its depth
/// (GLOBAL_POSITION_INT, VFR_HUD, LOCAL_POSITION_NED z) is relative to that boot, scaled by BARO_SPEC_GRAV.
#[test]
fn baro_ground_pressure_is_calibrated_at_boot_and_read_by_name_only() {
    let rho_g = 1000.0 * 9.80665; // sim.toml: fresh water, ArduSub's BARO_SPEC_GRAV default 1.0
    let read = |s: &mut Sim, name: &str| {
        s.handle(
            &GCS,
            &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: name.into(),
            }),
        );
        param_values(&drain(s)).first().map(|p| p.param_value)
    };
    let mut s = sim_with(|c| c.start.depth_m = 10.0);
    drain(&mut s);
    // Booted at 10 m: the depth sensor's ground pressure is the water's there, the enclosure's is air.
    let p10 = 101_325.0 + rho_g * 10.0;
    assert!((f64::from(read(&mut s, "BARO2_GND_PRESS").unwrap()) - p10).abs() < 1.0);
    assert!((f64::from(read(&mut s, "BARO1_GND_PRESS").unwrap()) - 101_325.0).abs() < 1.0);
    assert_eq!(read(&mut s, "BARO_SPEC_GRAV"), Some(1.0));
    assert_eq!(read(&mut s, "BARO_PRIMARY"), Some(0.0));
    s.handle(
        &GCS,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    let all = param_values(&drain(&mut s));
    assert!(all
        .iter()
        .all(|p| !p.param_id.to_str().unwrap().ends_with("_GND_PRESS")));
    assert!(all
        .iter()
        .any(|p| p.param_id.to_str().unwrap() == "BARO_SPEC_GRAV"));
    assert!(all.iter().all(|p| p.param_count as usize == all.len()));
    // Its own depth is relative to where it booted: about 0 m at 10 m.
    s.run_for(1.0);
    let depth = drain(&mut s).into_iter().find_map(|(_, m)| match m {
        MavMessage::GLOBAL_POSITION_INT(d) => Some(-f64::from(d.relative_alt) / 1000.0),
        _ => None,
    });
    assert!(depth.unwrap().abs() < 0.2, "{depth:?}");

    // A start value stands for an autopilot that booted at the surface before: kept at the first boot,
    // and its depth is then the true one.
    let mut s = sim_with(|c| {
        c.start.depth_m = 10.0;
        c.persona.params.insert("BARO2_GND_PRESS".into(), 101_325.0);
    });
    drain(&mut s);
    assert_eq!(read(&mut s, "BARO2_GND_PRESS"), Some(101_325.0));
    s.run_for(1.0);
    let depth = drain(&mut s).into_iter().find_map(|(_, m)| match m {
        MavMessage::VFR_HUD(d) => Some(-f64::from(d.alt)),
        _ => None,
    });
    assert!((depth.unwrap() - 10.0).abs() < 0.3, "{depth:?}");
    // A reboot calibrates again where the vehicle is now (the start value is not re-applied).
    let depth_now = s.plant().depth_m();
    assert_eq!(reboot(&mut s), Some(MavResult::MAV_RESULT_ACCEPTED));
    s.run_for(8.0);
    drain(&mut s);
    let gnd = f64::from(read(&mut s, "BARO2_GND_PRESS").unwrap());
    let expected = 101_325.0 + rho_g * s.plant().depth_m();
    assert!(
        (gnd - expected).abs() < rho_g * 0.5,
        "{gnd} vs {expected} (was at {depth_now} m)"
    );
}
