//! The operator protocol: decoding each setpoint frame and type_mask, the commands, refusals, the
//! envelope check, resolving offsets, and a client ↔ mini-daemon round trip over loopback UDP.
//!
//! Messages are built by hand with type_mask numbers from the MAVLink spec (bit 0 = x ignore …
//! bit 11 = yaw-rate ignore), not with rovctl's own encoder, except in the round trip.

use std::f64::consts::{FRAC_PI_2, PI};
use std::net::UdpSocket;
use std::sync::Arc;
use std::time::Duration;

use mavlink::{UdpConfig, UdpMode};
use rovctl::link::client::{ClientError, ClientSettings, OperatorClient};
use rovctl::link::dialect::*;
use rovctl::link::operator::{
    self, check_envelope, resolve, ControllerKind, Envelope, Goto, GotoFrame, OperatorRequest,
    RefusalReason, TargetNed, Via,
};
use rovctl::link::params::{ParamAction, ParamSpec, ParamTable};
use rovctl::link::signing::OperatorGate;
use rovctl::link::telemetry::GeoOrigin;
use rovctl::link::{status, ConnectOptions, Connection, Ident, Link, LinkAddress};

const US: Ident = Ident::new(1, 191);
const GCS: Ident = Ident::new(255, 190);

/// A streamed setpoint: position, yaw, velocity and yaw rate used; accelerations ignored (bits 6..8).
const STREAM: u16 = 0b0001_1100_0000;
/// Position + yaw, velocity/acceleration/yaw-rate ignored: bits 3..8 and 11.
const POS_YAW: u16 = 0b1001_1111_1000;
/// Position only (yaw ignored too): add bit 10.
const POS: u16 = 0b1101_1111_1000;
/// Depth only: also ignore x (bit 0) and y (bit 1).
const DEPTH: u16 = 0b1101_1111_1011;

fn local(frame: MavFrame, mask: u16, xyz: [f32; 3], yaw: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: 0,
        x: xyz[0],
        y: xyz[1],
        z: xyz[2],
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(mask),
        target_system: 1,
        target_component: 191,
        coordinate_frame: frame,
    })
}

#[allow(deprecated)]
fn global(frame: MavFrame, mask: u16, lat_e7: i32, lon_e7: i32, alt: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
        time_boot_ms: 0,
        lat_int: lat_e7,
        lon_int: lon_e7,
        alt,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.5,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(mask),
        target_system: 1,
        target_component: 191,
        coordinate_frame: frame,
    })
}

fn command(cmd: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command: cmd,
        target_system: 1,
        target_component: 191,
        confirmation: 0,
    })
}

fn decode(msg: &MavMessage) -> Result<OperatorRequest, operator::Refusal> {
    operator::decode(msg, GCS, US, None)
        .expect("addressed to rovctl")
        .request
}

fn goto(msg: &MavMessage) -> Goto {
    match decode(msg) {
        Ok(OperatorRequest::Goto(g)) => g,
        other => panic!("expected a goto, got {other:?}"),
    }
}

fn refusal(msg: &MavMessage) -> operator::Refusal {
    decode(msg).expect_err("expected a refusal")
}

#[test]
fn local_ned_position_and_yaw() {
    let g = goto(&local(
        MavFrame::MAV_FRAME_LOCAL_NED,
        POS_YAW,
        [1.0, -2.0, 3.5],
        0.25,
    ));
    assert_eq!(g.frame, GotoFrame::LocalNed);
    assert_eq!((g.x_m, g.y_m, g.z_m), (Some(1.0), Some(-2.0), Some(3.5)));
    assert_eq!(g.yaw_rad, Some(0.25));
}

#[test]
fn type_mask_selects_axes() {
    let g = goto(&local(
        MavFrame::MAV_FRAME_LOCAL_NED,
        POS,
        [1.0, 2.0, 3.0],
        9.0,
    ));
    assert_eq!(g.yaw_rad, None, "yaw ignored (its value would be refused)");
    let g = goto(&local(
        MavFrame::MAV_FRAME_LOCAL_NED,
        DEPTH,
        [f32::NAN, f32::NAN, 2.0],
        0.0,
    ));
    assert_eq!(
        (g.x_m, g.y_m, g.z_m, g.yaw_rad),
        (None, None, Some(2.0), None)
    );
    // Yaw only: x, y, z ignored (bits 0..2), yaw used.
    let g = goto(&local(
        MavFrame::MAV_FRAME_LOCAL_NED,
        0b1001_1111_1111,
        [0.0; 3],
        -1.0,
    ));
    assert_eq!((g.x_m, g.z_m, g.yaw_rad), (None, None, Some(-1.0)));
    // The force bit (9) is irrelevant when accelerations are ignored.
    assert!(decode(&local(
        MavFrame::MAV_FRAME_LOCAL_NED,
        POS_YAW | 0x200,
        [0.0; 3],
        0.0
    ))
    .is_ok());
}

#[test]
fn unsupported_type_masks_are_refused_with_a_reason() {
    for (mask, why) in [
        (0u16, "acceleration"),
        (0b1001_1100_0000, "velocity or yaw-rate targets alone"), // velocities without the yaw rate
        (0b1000_0011_1000, "acceleration"),                       // accelerations used
        (0b0001_1111_1000, "yaw-rate"),                           // yaw rate without velocities
        (0b0001_1100_0001, "needs x, y, z and yaw"),              // streamed, but x ignored
        (0b0101_1100_0000, "needs x, y, z and yaw"),              // streamed, but yaw ignored
        (0b1101_1111_1111, "nothing to do"),
    ] {
        let r = refusal(&local(MavFrame::MAV_FRAME_LOCAL_NED, mask, [1.0; 3], 0.0));
        assert_eq!(r.field, "type_mask", "{mask:#x}");
        assert!(r.to_string().contains(why), "{mask:#x}: {r}");
        assert_eq!(r.mav_result(), MavResult::MAV_RESULT_UNSUPPORTED);
        assert_eq!(r.code(), 5);
    }
}

#[test]
#[allow(deprecated)]
fn frames() {
    let g = goto(&local(
        MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
        POS,
        [1.0, 0.0, 0.0],
        0.0,
    ));
    assert_eq!(g.frame, GotoFrame::LocalOffsetNed);
    let g = goto(&local(
        MavFrame::MAV_FRAME_BODY_OFFSET_NED,
        POS,
        [1.0, 0.0, 0.0],
        0.0,
    ));
    assert_eq!(g.frame, GotoFrame::BodyOffsetNed);
    for unsupported in [
        MavFrame::MAV_FRAME_BODY_NED,
        MavFrame::MAV_FRAME_LOCAL_ENU,
        MavFrame::MAV_FRAME_BODY_FRD,
        MavFrame::MAV_FRAME_GLOBAL,
    ] {
        let r = refusal(&local(unsupported, POS, [1.0; 3], 0.0));
        assert_eq!(r.field, "coordinate_frame");
        assert!(r.to_string().contains("LOCAL_NED"), "{r}");
    }
}

#[test]
fn non_finite_used_fields_are_refused() {
    for (i, field) in ["x", "y", "z"].iter().enumerate() {
        let mut xyz = [1.0f32; 3];
        xyz[i] = f32::NAN;
        let r = refusal(&local(MavFrame::MAV_FRAME_LOCAL_NED, POS, xyz, 0.0));
        assert_eq!(
            (r.field.as_ref(), &r.reason),
            (*field, &RefusalReason::NonFinite)
        );
        assert_eq!(r.code(), 1);
    }
    let r = refusal(&local(
        MavFrame::MAV_FRAME_LOCAL_NED,
        POS_YAW,
        [1.0; 3],
        f32::INFINITY,
    ));
    assert_eq!(r.reason, RefusalReason::NonFinite);
    // Degrees by mistake.
    let r = refusal(&local(
        MavFrame::MAV_FRAME_LOCAL_NED,
        POS_YAW,
        [1.0; 3],
        90.0,
    ));
    assert_eq!(r.field, "yaw");
    assert!(matches!(r.reason, RefusalReason::AboveMax { .. }));
}

#[test]
fn only_messages_addressed_to_component_191_are_ours() {
    let mut to_autopilot = local(MavFrame::MAV_FRAME_LOCAL_NED, POS, [1.0; 3], 0.0);
    if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut to_autopilot {
        d.target_component = 1;
    }
    assert!(operator::decode(&to_autopilot, GCS, US, None).is_none());
    let mut other_vehicle = command(MavCmd::MAV_CMD_NAV_GUIDED_ENABLE, [0.0; 7]);
    if let MavMessage::COMMAND_LONG(d) = &mut other_vehicle {
        d.target_system = 2;
    }
    assert!(operator::decode(&other_vehicle, GCS, US, None).is_none());
    assert!(!operator::is_operator_message(
        &status::heartbeat(status::DaemonState::Idle),
        US
    ));
}

/// Great-circle distance (haversine) as an independent check of the flat-earth conversion.
fn haversine_m(lat1: f64, lon1: f64, lat2: f64, lon2: f64) -> f64 {
    let r = 6_378_100.0;
    let (p1, p2) = (lat1.to_radians(), lat2.to_radians());
    let dp = p2 - p1;
    let dl = (lon2 - lon1).to_radians();
    let a = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
    2.0 * r * a.sqrt().asin()
}

#[test]
#[allow(deprecated)]
fn global_int_relative_alt_and_origin() {
    let origin = GeoOrigin {
        lat_e7: 473_977_420, // 47.397742 N
        lon_e7: 85_455_940,  //  8.545594 E
        alt_m: 488.0,
    };
    let (lat, lon) = (origin.lat_e7 + 1_800, origin.lon_e7 - 2_500); // ≈ 20 m N, 19 m W
    let msg = global(
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        POS_YAW,
        lat,
        lon,
        -3.0,
    );
    let input = operator::decode(&msg, GCS, US, Some(&origin)).unwrap();
    assert_eq!(input.via, Via::SetpointGlobal);
    let Ok(OperatorRequest::Goto(g)) = input.request else {
        panic!("{input:?}")
    };
    assert_eq!(g.frame, GotoFrame::LocalNed);
    assert_eq!(
        g.z_m,
        Some(3.0),
        "depth = -alt relative to home at the surface"
    );
    assert_eq!(g.yaw_rad, Some(0.5));
    let (n, e) = (g.x_m.unwrap(), g.y_m.unwrap());
    let expect_n = 1_800e-7f64.to_radians() * 6_378_100.0;
    assert!((n - expect_n).abs() < 1e-9, "{n}");
    assert!(e < 0.0);
    let d = haversine_m(
        f64::from(origin.lat_e7) * 1e-7,
        f64::from(origin.lon_e7) * 1e-7,
        f64::from(lat) * 1e-7,
        f64::from(lon) * 1e-7,
    );
    assert!(
        (n.hypot(e) - d).abs() < 1e-3,
        "flat earth {} vs great circle {d}",
        n.hypot(e)
    );

    // AMSL altitude: depth = origin altitude − alt.
    let amsl = global(MavFrame::MAV_FRAME_GLOBAL_INT, DEPTH, 0, 0, 486.0);
    let Some(Ok(OperatorRequest::Goto(g))) =
        operator::decode(&amsl, GCS, US, Some(&origin)).map(|i| i.request)
    else {
        panic!()
    };
    assert_eq!((g.x_m, g.z_m), (None, Some(2.0)));
}

#[test]
#[allow(deprecated)]
fn global_needs_the_origin_for_lat_lon_but_not_for_depth() {
    let msg = global(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS, 1, 1, -1.0);
    let r = refusal(&msg);
    assert_eq!(
        (r.field.as_ref(), &r.reason),
        ("lat_int", &RefusalReason::NoOrigin)
    );
    assert_eq!(r.mav_result(), MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    let depth_only = global(
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        DEPTH,
        0,
        0,
        -1.5,
    );
    assert_eq!(goto(&depth_only).z_m, Some(1.5));
    let terrain = global(
        MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
        DEPTH,
        0,
        0,
        -1.5,
    );
    assert_eq!(refusal(&terrain).field, "coordinate_frame");
    // lat without lon is meaningless.
    let half = global(
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        POS | 0b10,
        1,
        1,
        -1.0,
    );
    assert_eq!(refusal(&half).field, "type_mask");
}

#[test]
fn commands() {
    let hold = command(
        MavCmd::MAV_CMD_OVERRIDE_GOTO,
        [0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(decode(&hold), Ok(OperatorRequest::Hold));
    let at = command(
        MavCmd::MAV_CMD_OVERRIDE_GOTO,
        [0.0, 3.0, 1.0, 90.0, 4.0, f32::NAN, 2.0],
    );
    let g = goto(&at);
    assert_eq!((g.x_m, g.y_m, g.z_m), (Some(4.0), None, Some(2.0)));
    assert!((g.yaw_rad.unwrap() - FRAC_PI_2).abs() < 1e-6);
    let cont = command(
        MavCmd::MAV_CMD_OVERRIDE_GOTO,
        [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(
        refusal(&cont).mav_result(),
        MavResult::MAV_RESULT_UNSUPPORTED
    );

    let release = command(MavCmd::MAV_CMD_NAV_GUIDED_ENABLE, [0.0; 7]);
    assert_eq!(decode(&release), Ok(OperatorRequest::Release));
    let engage = command(
        MavCmd::MAV_CMD_NAV_GUIDED_ENABLE,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(decode(&engage), Ok(OperatorRequest::Hold));
    let nan = command(MavCmd::MAV_CMD_NAV_GUIDED_ENABLE, [f32::NAN; 7]);
    assert_eq!(refusal(&nan).mav_result(), MavResult::MAV_RESULT_FAILED);

    let mpc = command(MavCmd::MAV_CMD_USER_1, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(
        decode(&mpc),
        Ok(OperatorRequest::SelectController(ControllerKind::Mpc))
    );
    let pid = command(MavCmd::MAV_CMD_USER_1, [0.0; 7]);
    assert_eq!(
        decode(&pid),
        Ok(OperatorRequest::SelectController(ControllerKind::Pid))
    );
    let two = command(MavCmd::MAV_CMD_USER_1, [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(decode(&two), Ok(OperatorRequest::Identification));
    for p in [3.0, 0.5, -1.0] {
        let other = command(MavCmd::MAV_CMD_USER_1, [p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let r = refusal(&other);
        assert_eq!(r.field, "param1");
        assert_eq!(r.mav_result(), MavResult::MAV_RESULT_UNSUPPORTED);
        assert!(r.to_string().contains("2 = PID for identification"), "{r}");
    }

    let other = command(MavCmd::MAV_CMD_DO_SET_MODE, [0.0; 7]);
    let input = operator::decode(&other, GCS, US, None).unwrap();
    let r = input.request.clone().unwrap_err();
    let reply = operator::reply(&input, Err(&r));
    let Some(MavMessage::COMMAND_ACK(ack)) = reply.ack else {
        panic!()
    };
    assert_eq!(ack.command, MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!(ack.result, MavResult::MAV_RESULT_UNSUPPORTED);
    assert_eq!((ack.target_system, ack.target_component), (255, 190));
    assert_eq!(ack.result_param2, 5);
    assert!(reply.text.starts_with("rovctl: refused"), "{}", reply.text);
}

#[test]
fn command_int_is_answered_command_long_only() {
    let msg = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        target_system: 1,
        target_component: 191,
        command: MavCmd::MAV_CMD_DO_REPOSITION,
        ..COMMAND_INT_DATA::DEFAULT
    });
    let input = operator::decode(&msg, GCS, US, None).unwrap();
    let r = input.request.clone().unwrap_err();
    let Some(MavMessage::COMMAND_ACK(ack)) = operator::reply(&input, Err(&r)).ack else {
        panic!()
    };
    assert_eq!(ack.result, MavResult::MAV_RESULT_COMMAND_LONG_ONLY);
}

const NOW: TargetNed = TargetNed {
    north_m: 10.0,
    east_m: 5.0,
    down_m: 2.0,
    yaw_rad: FRAC_PI_2, // facing east
};

fn near(a: &TargetNed, b: &TargetNed) -> bool {
    (a.north_m - b.north_m).abs() < 1e-9
        && (a.east_m - b.east_m).abs() < 1e-9
        && (a.down_m - b.down_m).abs() < 1e-9
        && (a.yaw_rad - b.yaw_rad).abs() < 1e-9
}

#[test]
fn resolving_frames_and_ignored_axes() {
    let active = TargetNed {
        north_m: 9.0,
        east_m: 4.0,
        down_m: 2.5,
        yaw_rad: 1.5,
    };
    let g = |frame, x, y, z, yaw| Goto {
        frame,
        x_m: x,
        y_m: y,
        z_m: z,
        yaw_rad: yaw,
        rates: None,
    };
    // Absolute, depth only: horizontal and yaw keep the active target.
    let t = resolve(
        &g(GotoFrame::LocalNed, None, None, Some(3.0), None),
        &NOW,
        Some(&active),
    );
    assert!(
        near(
            &t,
            &TargetNed {
                down_m: 3.0,
                ..active
            }
        ),
        "{t:?}"
    );
    // Nothing active: keep the current pose.
    let t = resolve(
        &g(GotoFrame::LocalNed, Some(1.0), None, None, None),
        &NOW,
        None,
    );
    assert!(
        near(
            &t,
            &TargetNed {
                north_m: 1.0,
                ..NOW
            }
        ),
        "{t:?}"
    );
    // NED offset from the current position.
    let t = resolve(
        &g(
            GotoFrame::LocalOffsetNed,
            Some(1.0),
            Some(-1.0),
            Some(0.5),
            None,
        ),
        &NOW,
        Some(&active),
    );
    assert!(
        near(
            &t,
            &TargetNed {
                north_m: 11.0,
                east_m: 4.0,
                down_m: 2.5,
                yaw_rad: 1.5
            }
        ),
        "{t:?}"
    );
    // Body offset: 1 m forward facing east is 1 m east; 2 m right facing east is 2 m south;
    // yaw is relative to the current heading.
    let t = resolve(
        &g(
            GotoFrame::BodyOffsetNed,
            Some(1.0),
            Some(2.0),
            None,
            Some(FRAC_PI_2),
        ),
        &NOW,
        None,
    );
    assert!(
        near(
            &t,
            &TargetNed {
                north_m: 8.0,
                east_m: 6.0,
                down_m: 2.0,
                yaw_rad: PI
            }
        ),
        "{t:?}"
    );
    // Wrapping: +π/2 + π is −π/2.
    let t = resolve(
        &g(GotoFrame::BodyOffsetNed, None, None, None, Some(PI)),
        &NOW,
        None,
    );
    assert!((t.yaw_rad + FRAC_PI_2).abs() < 1e-12, "{t:?}");
}

fn envelope() -> Envelope {
    Envelope {
        min_depth_m: 0.3,
        max_depth_m: 50.0,
        max_radius_m: 30.0,
        center_north_m: 10.0,
        center_east_m: 5.0,
    }
}

#[test]
fn envelope_check_names_the_limit() {
    let env = envelope();
    env.validate().unwrap();
    let ok = TargetNed {
        down_m: 50.0,
        ..NOW
    };
    assert!(check_envelope(&env, &ok).is_ok(), "on the limit is inside");
    let deep = check_envelope(
        &env,
        &TargetNed {
            down_m: 50.5,
            ..NOW
        },
    )
    .unwrap_err();
    assert!(deep.to_string().contains("max_depth_m 50.00"), "{deep}");
    assert_eq!(
        (deep.code(), deep.mav_result()),
        (2, MavResult::MAV_RESULT_DENIED)
    );
    let shallow = check_envelope(&env, &TargetNed { down_m: 0.1, ..NOW }).unwrap_err();
    assert!(shallow.to_string().contains("min_depth_m"), "{shallow}");
    // 3-4-5: 24 m N and 18 m E of the centre is 30 m away (inside); 24.1 m N is outside.
    let rim = TargetNed {
        north_m: 34.0,
        east_m: 23.0,
        ..NOW
    };
    assert!(check_envelope(&env, &rim).is_ok());
    let out = check_envelope(
        &env,
        &TargetNed {
            north_m: 34.1,
            ..rim
        },
    )
    .unwrap_err();
    assert!(out.to_string().contains("max_radius_m 30.0"), "{out}");
    let nan = check_envelope(
        &env,
        &TargetNed {
            yaw_rad: f64::NAN,
            ..NOW
        },
    )
    .unwrap_err();
    assert_eq!(
        (nan.field.as_ref(), nan.reason),
        ("yaw_rad", RefusalReason::NonFinite)
    );

    assert!(Envelope {
        min_depth_m: 60.0,
        ..env
    }
    .validate()
    .is_err());
    assert!(Envelope {
        max_radius_m: 0.0,
        ..env
    }
    .validate()
    .is_err());
    assert!(Envelope {
        max_depth_m: f64::NAN,
        ..env
    }
    .validate()
    .is_err());
}

/// A minimal stand-in for the daemon's operator handling: decode → resolve → envelope → reply.
async fn mini_daemon(link: Arc<Link>) {
    let mut sub = link.subscribe();
    let mut gate = OperatorGate::new(false);
    let mut params = ParamTable::new(vec![ParamSpec::integer("RC_CTRL", 0.0, 1.0, 0.0)]).unwrap();
    let mut active: Option<TargetNed> = None;
    let env = envelope();
    while let Ok(Some(frame)) = sub.next(Duration::from_secs(30)).await {
        if let Some(action) = params.handle(&frame.msg, US) {
            if let ParamAction::Send(i) = action {
                let _ = link.send(US, &params.param_value(i).unwrap()).await;
            }
            continue;
        }
        if !operator::is_operator_message(&frame.msg, US) || gate.admit(frame.auth).is_err() {
            continue;
        }
        let Some(input) = operator::decode(&frame.msg, frame.source(), US, None) else {
            continue;
        };
        let outcome = match &input.request {
            Err(r) => Err(r.clone()),
            Ok(OperatorRequest::Goto(g)) => {
                let t = resolve(g, &NOW, active.as_ref());
                check_envelope(&env, &t).map(|()| Some(t))
            }
            Ok(OperatorRequest::Hold) => Ok(Some(NOW)),
            Ok(_) => Ok(None),
        };
        if let Ok(Some(t)) = outcome {
            active = Some(t);
        }
        let reply = operator::reply(&input, outcome.as_ref().map(Option::as_ref));
        for text in status::statustext(reply.severity, &reply.text, 1) {
            let _ = link.send(US, &text).await;
        }
        if let Some(ack) = reply.ack {
            let _ = link.send(US, &ack).await;
        }
    }
}

#[tokio::test]
async fn client_round_trip() {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = socket.local_addr().unwrap().port();
    let server = Connection::open_config(
        UdpConfig::from_socket(socket, UdpMode::Udpin)
            .unwrap()
            .into(),
        format!("udpin:127.0.0.1:{port}"),
        &ConnectOptions::default(),
    )
    .await
    .unwrap();
    let server = Arc::new(Link::spawn(server));
    let daemon = tokio::spawn(mini_daemon(server.clone()));

    let addr = LinkAddress::parse(&format!("udpout:127.0.0.1:{port}")).unwrap();
    let link = Link::open(&addr, &ConnectOptions::default()).await.unwrap();
    let client = OperatorClient::new(&link, ClientSettings::default());

    let ack = client
        .send_goto(
            GotoFrame::LocalNed,
            Some(12.0),
            Some(6.0),
            Some(3.0),
            Some(0.5),
        )
        .await
        .unwrap();
    assert!(ack
        .text
        .unwrap()
        .starts_with("rovctl: accepted goto N12.0 E6.0 D3.0 Y29"));

    let err = client
        .send_goto(GotoFrame::LocalNed, None, None, Some(80.0), None)
        .await
        .unwrap_err();
    assert!(matches!(err, ClientError::Refused { .. }), "{err}");
    // The refusal spans two STATUSTEXT chunks; the client reassembles it.
    assert!(
        err.to_string().contains("depth 80.00 > max_depth_m 50.00"),
        "{err}"
    );

    // Body offset: 1 m forward while facing east (NOW) lands 1 m east of the current position.
    let ack = client
        .send_goto(GotoFrame::BodyOffsetNed, Some(1.0), None, None, None)
        .await
        .unwrap();
    assert!(
        ack.text.unwrap().contains("N10.0 E6.0 D3.0"),
        "depth kept from the active target"
    );

    assert!(client.hold().await.unwrap().text.unwrap().contains("hold"));
    assert!(client.release().await.is_ok());
    assert!(client.select_controller(ControllerKind::Mpc).await.is_ok());
    assert_eq!(client.read_param("RC_CTRL").await.unwrap(), 0.0);

    let refused = client
        .command("mode", MavCmd::MAV_CMD_DO_SET_MODE, [0.0; 7])
        .await
        .unwrap_err();
    let ClientError::Refused { result, code, .. } = &refused else {
        panic!("{refused}")
    };
    assert_eq!(
        (*result, *code),
        (Some(MavResult::MAV_RESULT_UNSUPPORTED), 5)
    );
    daemon.abort();
}

fn streamed(frame: MavFrame, v: [f32; 3], yaw_rate: f32) -> MavMessage {
    match local(frame, STREAM, [1.0, -2.0, 3.0], 0.5) {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(mut d) => {
            (d.vx, d.vy, d.vz, d.yaw_rate) = (v[0], v[1], v[2], yaw_rate);
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(d)
        }
        _ => unreachable!(),
    }
}

/// A streamed setpoint (pose with its velocity and yaw rate) decodes to a goto with rates, only in
/// LOCAL_NED; its non-finite velocity fields are named; rovctl's own encoder sends what the spec's bits say.
#[test]
#[allow(deprecated)] // BODY_OFFSET_NED: ArduSub still takes it
fn a_streamed_setpoint_carries_its_velocity() {
    let g = goto(&streamed(
        MavFrame::MAV_FRAME_LOCAL_NED,
        [0.25, -0.1, 0.05],
        0.3,
    ));
    assert_eq!(
        (g.x_m, g.y_m, g.z_m, g.yaw_rad),
        (Some(1.0), Some(-2.0), Some(3.0), Some(0.5))
    );
    let r = g.rates.expect("rates");
    assert_eq!(
        [r.north_m_s, r.east_m_s, r.down_m_s, r.yaw_rate_rad_s],
        [0.25f32, -0.1, 0.05, 0.3].map(f64::from)
    );
    // Position-only setpoints have none.
    assert_eq!(
        goto(&local(
            MavFrame::MAV_FRAME_LOCAL_NED,
            POS_YAW,
            [1.0; 3],
            0.0
        ))
        .rates,
        None
    );
    for frame in [
        MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
        MavFrame::MAV_FRAME_BODY_OFFSET_NED,
    ] {
        let r = refusal(&streamed(frame, [0.1, 0.0, 0.0], 0.0));
        assert_eq!(r.field, "coordinate_frame", "{frame:?}");
    }
    let r = refusal(&streamed(
        MavFrame::MAV_FRAME_LOCAL_NED,
        [f32::NAN, 0.0, 0.0],
        0.0,
    ));
    assert_eq!((r.field.as_ref(), r.code()), ("vx", 1));
    let r = refusal(&streamed(
        MavFrame::MAV_FRAME_LOCAL_NED,
        [0.0; 3],
        f32::INFINITY,
    ));
    assert_eq!((r.field.as_ref(), r.code()), ("yaw_rate", 1));
    // The encoder: the spec's stream mask and the fields, decoded back unchanged.
    let sent = Goto {
        rates: Some(r_of(0.2, 0.1, -0.05, -0.4)),
        ..g
    };
    let msg = operator::set_position_target(US, 0, &sent).unwrap();
    match &msg {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => assert_eq!(d.type_mask.bits(), STREAM),
        other => panic!("{other:?}"),
    }
    let back = goto(&msg);
    let (a, b) = (back.rates.unwrap(), sent.rates.unwrap());
    for (x, y) in [
        (a.north_m_s, b.north_m_s),
        (a.east_m_s, b.east_m_s),
        (a.down_m_s, b.down_m_s),
        (a.yaw_rate_rad_s, b.yaw_rate_rad_s),
    ] {
        assert!((x - y).abs() < 1e-7, "{x} vs {y}");
    }
}

fn r_of(n: f64, e: f64, d: f64, r: f64) -> operator::Rates {
    operator::Rates {
        north_m_s: n,
        east_m_s: e,
        down_m_s: d,
        yaw_rate_rad_s: r,
    }
}
