//! `link::ArduSubSession` against a small fake ArduSub on loopback UDP, written with the `mavlink`
//! crate directly (not with rovctl's `Connection`), so both ends of each exchange are independent.
//!
//! Topology as with BlueOS: the fake autopilot is a UDP server (`udpin`), rovctl a client
//! (`udpout`) that must speak first. Timeouts are generous; nothing asserts on timing.

use std::collections::HashMap;
use std::net::UdpSocket;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::{AsyncConnectable, AsyncMavConnection, MavHeader, UdpConfig, UdpMode};
use rovctl::link::dialect::*;
use rovctl::link::{
    ardusub::StreamRequest, status::DaemonState, ArduSubSession, ChannelMap, ConnectOptions, Ident,
    Link, LinkAddress, LinkError, SessionSettings,
};

/// How the fake answers parameter reads for names it does not have.
#[derive(Clone, Copy, PartialEq)]
enum Missing {
    /// Say nothing (ArduSub 4.1..4.5).
    Silent,
    /// PARAM_ERROR DOES_NOT_EXIST (newer firmware).
    ParamError,
}

#[derive(Clone)]
struct FakeConfig {
    mavtype: MavType,
    params: Vec<(&'static str, f32, MavParamType)>,
    /// Ignore the first n reads of each name.
    drop_reads: u32,
    /// Names whose PARAM_SET is ignored (echoes the old value).
    stuck: Vec<&'static str>,
    missing: Missing,
    /// Message ids SET_MESSAGE_INTERVAL refuses.
    unsupported_streams: Vec<u32>,
}

impl Default for FakeConfig {
    fn default() -> Self {
        Self {
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            params: vec![
                ("MAV_GCS_SYSID", 255.0, MavParamType::MAV_PARAM_TYPE_INT16),
                ("SERVO1_FUNCTION", 33.0, MavParamType::MAV_PARAM_TYPE_INT16),
                ("SERVO2_FUNCTION", 34.0, MavParamType::MAV_PARAM_TYPE_INT16),
                ("RC_OVERRIDE_TIME", 3.0, MavParamType::MAV_PARAM_TYPE_REAL32),
            ],
            drop_reads: 0,
            stuck: vec![],
            missing: Missing::Silent,
            unsupported_streams: vec![11011],
        }
    }
}

type Log = Arc<Mutex<Vec<(MavHeader, MavMessage)>>>;

struct Fake {
    port: u16,
    received: Log,
    params: Arc<Mutex<HashMap<String, f32>>>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for Fake {
    fn drop(&mut self) {
        self.task.abort();
    }
}

const AUTOPILOT: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};

fn name(id: &mavlink::types::CharArray<16>) -> String {
    id.to_str().unwrap().to_string()
}

async fn fake_autopilot(cfg: FakeConfig) -> Fake {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = socket.local_addr().unwrap().port();
    let conn = UdpConfig::from_socket(socket, UdpMode::Udpin)
        .unwrap()
        .connect_async::<MavMessage>()
        .await
        .unwrap();
    let conn = Arc::new(conn);
    let received: Log = Arc::default();
    let params: Arc<Mutex<HashMap<String, f32>>> = Arc::new(Mutex::new(
        cfg.params
            .iter()
            .map(|(n, v, _)| (n.to_string(), *v))
            .collect(),
    ));
    let types: HashMap<String, MavParamType> = cfg
        .params
        .iter()
        .map(|(n, _, t)| (n.to_string(), *t))
        .collect();
    let (log, table) = (received.clone(), params.clone());
    let task = tokio::spawn(async move {
        let mut beat = tokio::time::interval(Duration::from_millis(100));
        let mut reads: HashMap<String, u32> = HashMap::new();
        loop {
            tokio::select! {
                _ = beat.tick() => {
                    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                        custom_mode: 19,
                        mavtype: cfg.mavtype,
                        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        system_status: MavState::MAV_STATE_STANDBY,
                        mavlink_version: 3,
                    });
                    let _ = conn.send(&AUTOPILOT, &hb).await;
                }
                got = conn.recv() => {
                    let Ok((header, msg)) = got else { continue };
                    log.lock().unwrap().push((header, msg.clone()));
                    let value_of = |n: &str, table: &HashMap<String, f32>| {
                        table.get(n).map(|v| MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                            param_value: *v,
                            param_count: 4,
                            param_index: 0,
                            param_id: n.into(),
                            param_type: types[n],
                        }))
                    };
                    let reply = match &msg {
                        MavMessage::PARAM_REQUEST_READ(d) => {
                            let n = name(&d.param_id);
                            let count = reads.entry(n.clone()).or_insert(0);
                            *count += 1;
                            if *count <= cfg.drop_reads {
                                None
                            } else {
                                let known = value_of(&n, &table.lock().unwrap());
                                known.or_else(|| (cfg.missing == Missing::ParamError).then_some(
                                    MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
                                        param_index: -1,
                                        target_system: header.system_id as u8,
                                        target_component: header.component_id,
                                        param_id: d.param_id,
                                        error: MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                                    }),
                                ))
                            }
                        }
                        MavMessage::PARAM_SET(d) => {
                            let n = name(&d.param_id);
                            let mut t = table.lock().unwrap();
                            if t.contains_key(&n) && !cfg.stuck.contains(&n.as_str()) {
                                t.insert(n.clone(), d.param_value);
                            }
                            value_of(&n, &t)
                        }
                        MavMessage::COMMAND_LONG(d) => {
                            let result = if d.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                                && !cfg.unsupported_streams.contains(&(d.param1 as u32))
                            {
                                MavResult::MAV_RESULT_ACCEPTED
                            } else {
                                MavResult::MAV_RESULT_UNSUPPORTED
                            };
                            Some(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                                command: d.command,
                                result,
                                progress: 0,
                                result_param2: 0,
                                target_system: header.system_id as u8,
                                target_component: header.component_id,
                            }))
                        }
                        _ => None,
                    };
                    if let Some(reply) = reply {
                        let _ = conn.send(&AUTOPILOT, &reply).await;
                    }
                }
            }
        }
    });
    Fake {
        port,
        received,
        params,
        task,
    }
}

fn settings() -> SessionSettings {
    SessionSettings {
        heartbeat_timeout: Duration::from_secs(10),
        reply_timeout: Duration::from_millis(400),
        attempts: 3,
        ..SessionSettings::default()
    }
}

async fn link_to(port: u16) -> Arc<Link> {
    let addr = LinkAddress::parse(&format!("udpout:127.0.0.1:{port}")).unwrap();
    Arc::new(Link::open(&addr, &ConnectOptions::default()).await.unwrap())
}

async fn session(fake: &Fake, s: SessionSettings) -> ArduSubSession {
    ArduSubSession::connect(link_to(fake.port).await, s)
        .await
        .unwrap()
}

fn frames_of(fake: &Fake, pick: impl Fn(&MavMessage) -> bool) -> Vec<(MavHeader, MavMessage)> {
    fake.received
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, m)| pick(m))
        .cloned()
        .collect()
}

#[tokio::test]
async fn heartbeat_wait_finds_ardusub_and_our_heartbeat_is_not_armed() {
    let fake = fake_autopilot(FakeConfig::default()).await;
    let s = session(&fake, settings()).await;
    assert_eq!(s.autopilot(), Ident::new(1, 1));
    assert!(!s.first_heartbeat().armed);
    assert_eq!(s.first_heartbeat().mode_name(), "MANUAL");
    s.send_heartbeat(DaemonState::Idle).await.unwrap();

    // Wait (generously) until the fake has our Idle heartbeat.
    let mut ours = vec![];
    for _ in 0..100 {
        ours = frames_of(&fake, |m| matches!(m, MavMessage::HEARTBEAT(_)));
        if ours
            .iter()
            .any(|(_, m)| matches!(m, MavMessage::HEARTBEAT(h) if h.custom_mode == 1))
        {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(!ours.is_empty(), "the fake heard no heartbeat from rovctl");
    for (header, msg) in &ours {
        let MavMessage::HEARTBEAT(h) = msg else {
            unreachable!()
        };
        assert_eq!((header.system_id, header.component_id), (1, 191));
        assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
        assert!(!h
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    }
}

#[tokio::test]
async fn heartbeat_timeout_names_what_was_heard() {
    let fake = fake_autopilot(FakeConfig {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        ..FakeConfig::default()
    })
    .await;
    let s = SessionSettings {
        heartbeat_timeout: Duration::from_millis(1500),
        ..settings()
    };
    let err = ArduSubSession::connect(link_to(fake.port).await, s)
        .await
        .err()
        .expect("a copter is not ArduSub");
    let text = err.to_string();
    assert!(matches!(err, LinkError::NoHeartbeat { .. }), "{text}");
    assert!(text.contains("MAV_TYPE_SUBMARINE"), "{text}");
    assert!(text.contains("MAV_TYPE_QUADROTOR"), "{text}");
}

#[tokio::test]
async fn heartbeat_timeout_on_silence() {
    // A bound socket nobody reads from: no heartbeat at all.
    let silent = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = silent.local_addr().unwrap().port();
    let s = SessionSettings {
        heartbeat_timeout: Duration::from_millis(800),
        ..settings()
    };
    let err = ArduSubSession::connect(link_to(port).await, s)
        .await
        .err()
        .unwrap();
    assert!(err.to_string().contains("no heartbeat at all"), "{err}");
    assert!(
        err.to_string().contains(&format!("127.0.0.1:{port}")),
        "{err}"
    );
}

#[tokio::test]
async fn param_read_retries_until_answered() {
    let fake = fake_autopilot(FakeConfig {
        drop_reads: 2,
        ..FakeConfig::default()
    })
    .await;
    let s = session(&fake, settings()).await;
    assert_eq!(s.read_param("SERVO1_FUNCTION").await.unwrap(), 33.0);
    let requests = frames_of(
        &fake,
        |m| matches!(m, MavMessage::PARAM_REQUEST_READ(d) if name(&d.param_id) == "SERVO1_FUNCTION"),
    );
    assert_eq!(requests.len(), 3, "two dropped, the third answered");
    let (header, MavMessage::PARAM_REQUEST_READ(d)) = &requests[0] else {
        unreachable!()
    };
    assert_eq!((header.system_id, header.component_id), (1, 191));
    assert_eq!(
        (d.target_system, d.target_component, d.param_index),
        (1, 1, -1)
    );
    assert_eq!(
        &d.param_id[..],
        b"SERVO1_FUNCTION\0",
        "16 bytes, NUL padded"
    );
}

#[tokio::test]
async fn param_read_gives_up_with_the_name() {
    let fake = fake_autopilot(FakeConfig {
        drop_reads: 5,
        ..FakeConfig::default()
    })
    .await;
    let s = session(
        &fake,
        SessionSettings {
            attempts: 2,
            ..settings()
        },
    )
    .await;
    let err = s
        .read_param("SERVO2_FUNCTION")
        .await
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("SERVO2_FUNCTION") && err.contains("no PARAM_VALUE"),
        "{err}"
    );
    assert!(s.read_param("A_NAME_LONGER_THAN_16").await.is_err());
}

#[tokio::test]
async fn param_set_is_confirmed_by_the_echo() {
    let fake = fake_autopilot(FakeConfig::default()).await;
    let s = session(&fake, settings()).await;
    let saved = s
        .read_params(&["SERVO1_FUNCTION", "SERVO2_FUNCTION"])
        .await
        .unwrap();
    assert_eq!(
        saved,
        vec![
            ("SERVO1_FUNCTION".to_string(), 33.0),
            ("SERVO2_FUNCTION".to_string(), 34.0)
        ]
    );
    s.set_params_confirmed(&[("SERVO1_FUNCTION", 94.0), ("SERVO2_FUNCTION", 95.0)])
        .await
        .unwrap();
    assert_eq!(fake.params.lock().unwrap()["SERVO1_FUNCTION"], 94.0);
    assert_eq!(fake.params.lock().unwrap()["SERVO2_FUNCTION"], 95.0);
    // The PARAM_SET carried the type the autopilot reported.
    let sets = frames_of(&fake, |m| matches!(m, MavMessage::PARAM_SET(_)));
    let MavMessage::PARAM_SET(d) = &sets[0].1 else {
        unreachable!()
    };
    assert_eq!(d.param_type, MavParamType::MAV_PARAM_TYPE_INT16);
    // Restore from what was saved.
    s.set_params_confirmed(&saved).await.unwrap();
    assert_eq!(fake.params.lock().unwrap()["SERVO1_FUNCTION"], 33.0);
}

#[tokio::test]
async fn param_set_that_does_not_take_is_an_error() {
    let fake = fake_autopilot(FakeConfig {
        stuck: vec!["SERVO1_FUNCTION"],
        ..FakeConfig::default()
    })
    .await;
    let s = session(&fake, settings()).await;
    let err = s
        .set_param_confirmed("SERVO1_FUNCTION", 94.0)
        .await
        .unwrap_err()
        .to_string();
    assert!(err.contains("SERVO1_FUNCTION"), "{err}");
    assert!(err.contains("still reports 33"), "{err}");
    let sets = frames_of(&fake, |m| matches!(m, MavMessage::PARAM_SET(_)));
    assert_eq!(sets.len(), 3, "retried up to the attempt count");
    assert!(s
        .set_param_confirmed("SERVO1_FUNCTION", f32::NAN)
        .await
        .is_err());
}

#[tokio::test]
async fn gcs_sysid_from_mav_gcs_sysid() {
    let fake = fake_autopilot(FakeConfig::default()).await;
    let mut s = session(&fake, settings()).await;
    assert_eq!(s.read_gcs_sysid().await.unwrap(), 255);
    assert_eq!(s.override_sender(), Some(Ident::new(255, 191)));
}

#[tokio::test]
async fn gcs_sysid_falls_back_to_sysid_mygcs() {
    for missing in [Missing::Silent, Missing::ParamError] {
        let fake = fake_autopilot(FakeConfig {
            params: vec![("SYSID_MYGCS", 254.0, MavParamType::MAV_PARAM_TYPE_INT16)],
            missing,
            ..FakeConfig::default()
        })
        .await;
        let mut s = session(&fake, settings()).await;
        assert_eq!(s.read_gcs_sysid().await.unwrap(), 254);
        let asked: Vec<String> =
            frames_of(&fake, |m| matches!(m, MavMessage::PARAM_REQUEST_READ(_)))
                .iter()
                .map(|(_, m)| match m {
                    MavMessage::PARAM_REQUEST_READ(d) => name(&d.param_id),
                    _ => unreachable!(),
                })
                .collect();
        assert_eq!(asked.first().map(String::as_str), Some("MAV_GCS_SYSID"));
        assert_eq!(asked.last().map(String::as_str), Some("SYSID_MYGCS"));
        if missing == Missing::ParamError {
            assert_eq!(asked.len(), 2, "PARAM_ERROR ends the wait at once");
        }
    }
}

#[tokio::test]
async fn gcs_sysid_neither_answers_is_an_error() {
    let fake = fake_autopilot(FakeConfig {
        params: vec![],
        missing: Missing::ParamError,
        ..FakeConfig::default()
    })
    .await;
    let mut s = session(&fake, settings()).await;
    let err = s.read_gcs_sysid().await.unwrap_err().to_string();
    assert!(
        err.contains("MAV_GCS_SYSID") && err.contains("SYSID_MYGCS"),
        "{err}"
    );
    assert!(s.override_sender().is_none());
    let map = ChannelMap::identity();
    assert!(
        s.send_override(&map, &[1500; 8]).await.is_err(),
        "no override without the GCS id"
    );
}

#[tokio::test]
async fn override_frame_contents_and_identity() {
    let fake = fake_autopilot(FakeConfig::default()).await;
    let mut s = session(&fake, settings()).await;
    s.read_gcs_sysid().await.unwrap();
    // Outputs 1..8 on RC channels 9..16 (as a config might put them); a second frame on 1..8.
    let shifted = ChannelMap::new([9, 10, 11, 12, 13, 14, 15, 16]).unwrap();
    let pwm = [1510, 1520, 1530, 1540, 1460, 1470, 1480, 1490];
    s.send_heartbeat(DaemonState::Idle).await.unwrap();
    s.send_override(&ChannelMap::identity(), &pwm)
        .await
        .unwrap();
    s.send_heartbeat(DaemonState::Idle).await.unwrap();
    s.send_override(&shifted, &pwm).await.unwrap();

    let mut overrides = vec![];
    for _ in 0..100 {
        overrides = frames_of(&fake, |m| matches!(m, MavMessage::RC_CHANNELS_OVERRIDE(_)));
        if overrides.len() >= 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(overrides.len(), 2);
    for (header, _) in &overrides {
        assert_eq!((header.system_id, header.component_id), (255, 191));
    }
    let (h1, MavMessage::RC_CHANNELS_OVERRIDE(a)) = &overrides[0] else {
        unreachable!()
    };
    let (h2, MavMessage::RC_CHANNELS_OVERRIDE(b)) = &overrides[1] else {
        unreachable!()
    };
    assert_eq!((a.target_system, a.target_component), (1, 1));
    let a_ch = [
        a.chan1_raw,
        a.chan2_raw,
        a.chan3_raw,
        a.chan4_raw,
        a.chan5_raw,
        a.chan6_raw,
        a.chan7_raw,
        a.chan8_raw,
        a.chan9_raw,
        a.chan10_raw,
        a.chan11_raw,
        a.chan12_raw,
        a.chan13_raw,
        a.chan14_raw,
        a.chan15_raw,
        a.chan16_raw,
        a.chan17_raw,
        a.chan18_raw,
    ];
    let b_ch = [
        b.chan1_raw,
        b.chan2_raw,
        b.chan3_raw,
        b.chan4_raw,
        b.chan5_raw,
        b.chan6_raw,
        b.chan7_raw,
        b.chan8_raw,
        b.chan9_raw,
        b.chan10_raw,
        b.chan11_raw,
        b.chan12_raw,
        b.chan13_raw,
        b.chan14_raw,
        b.chan15_raw,
        b.chan16_raw,
        b.chan17_raw,
        b.chan18_raw,
    ];
    assert_eq!(&a_ch[..8], &pwm);
    assert!(a_ch[8..].iter().all(|&c| c == 65535));
    assert!(b_ch[..8].iter().all(|&c| c == 65535));
    assert_eq!(&b_ch[8..16], &pwm);
    assert!(b_ch[16..].iter().all(|&c| c == 65535));

    // Sequence numbers count per identity: the two overrides are consecutive although frames from
    // (1, 191) went out between them, and everything from (1, 191) is consecutive too.
    assert_eq!(h2.sequence, h1.sequence.wrapping_add(1));
    let ours: Vec<u8> = fake
        .received
        .lock()
        .unwrap()
        .iter()
        .filter(|(h, _)| (h.system_id, h.component_id) == (1, 191))
        .map(|(h, _)| h.sequence)
        .collect();
    assert!(ours.len() >= 4, "{ours:?}");
    for pair in ours.windows(2) {
        assert_eq!(
            pair[1],
            pair[0].wrapping_add(1),
            "sequence of (1, 191): {ours:?}"
        );
    }
}

#[tokio::test]
async fn stream_intervals_are_acknowledged() {
    let fake = fake_autopilot(FakeConfig::default()).await;
    let s = session(&fake, settings()).await;
    let attitude = StreamRequest::at_hz("ATTITUDE", 50.0, true).unwrap();
    let dvl = StreamRequest::at_hz("VISION_POSITION_DELTA", 10.0, false).unwrap();
    let outcomes = s.request_streams(&[attitude, dvl]).await.unwrap();
    assert!(outcomes[0].result.is_ok());
    let e = outcomes[1].result.as_ref().unwrap_err().to_string();
    assert!(e.contains("UNSUPPORTED"), "{e}");
    let cmds = frames_of(&fake, |m| matches!(m, MavMessage::COMMAND_LONG(_)));
    let MavMessage::COMMAND_LONG(c) = &cmds[0].1 else {
        unreachable!()
    };
    assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    assert_eq!((c.param1, c.param2), (30.0, 20_000.0));
    assert_eq!((c.target_system, c.target_component), (1, 1));

    let required_dvl = StreamRequest {
        required: true,
        ..dvl
    };
    let err = s
        .request_streams(&[required_dvl])
        .await
        .unwrap_err()
        .to_string();
    assert!(err.contains("required stream"), "{err}");
}
