//! `link` against the built-in plant (`rovctl::sim`, written independently as an ArduSub persona) over
//! real loopback sockets: the start-up conversation the daemon will have (heartbeat, GCS system id,
//! save / set / restore the thruster functions, stream rates), then overrides through the deadman
//! outputs, checked on SERVO_OUTPUT_RAW, and the return to neutral once they stop. Waits are generous
//! and nothing asserts on timing.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use rovctl::config::sim::{GcsSysidParam, Listen, SimConfig};
use rovctl::link::ardusub::StreamRequest;
use rovctl::link::dialect::{MavCmd, MavMessage};
use rovctl::link::telemetry::{self, Measurement, Plausibility};
use rovctl::link::{
    ArduSubSession, ChannelMap, ConnectOptions, Ident, Link, LinkAddress, OutputCheck,
    OutputMonitor, SessionSettings,
};
use rovctl::sim::server::{Server, ServerOptions};
use rovctl::sim::{load_model, Sim};

/// The plant on an ephemeral loopback port, in its own thread and runtime.
struct Plant {
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
}

impl Drop for Plant {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

fn plant(tcp: bool, edit: impl FnOnce(&mut SimConfig)) -> Plant {
    let mut cfg = SimConfig::builtin().expect("embedded sim.toml");
    edit(&mut cfg);
    let model = load_model(&cfg, None).expect("plant model");
    let sim = Sim::new(&cfg, model, 11).expect("sim");
    let listen = if tcp {
        Listen::Tcp("127.0.0.1:0".parse().unwrap())
    } else {
        Listen::Udp("127.0.0.1:0".parse().unwrap())
    };
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async move {
            let options = ServerOptions {
                speed: 1.0,
                peer_timeout: Duration::from_secs(10),
            };
            let server = Server::bind(listen, sim, options).await.expect("bind");
            addr_tx.send(server.local_addr().expect("addr")).unwrap();
            let _ = server
                .run(async {
                    let _ = stop_rx.await;
                })
                .await;
        })
    });
    Plant {
        addr: addr_rx.recv().expect("plant address"),
        stop: Some(stop_tx),
    }
}

fn settings() -> SessionSettings {
    SessionSettings {
        heartbeat_timeout: Duration::from_secs(10),
        reply_timeout: Duration::from_millis(500),
        attempts: 4,
        ..SessionSettings::default()
    }
}

async fn connect(address: &str) -> ArduSubSession {
    let addr = LinkAddress::parse(address).unwrap();
    let link = Arc::new(Link::open(&addr, &ConnectOptions::default()).await.unwrap());
    ArduSubSession::connect(link, settings()).await.unwrap()
}

const FUNCTIONS: [&str; 8] = [
    "SERVO1_FUNCTION",
    "SERVO2_FUNCTION",
    "SERVO3_FUNCTION",
    "SERVO4_FUNCTION",
    "SERVO5_FUNCTION",
    "SERVO6_FUNCTION",
    "SERVO7_FUNCTION",
    "SERVO8_FUNCTION",
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn start_up_overrides_deadman_and_restore_against_the_plant() {
    let p = plant(false, |c| c.persona.gcs_sysid_param = GcsSysidParam::New);
    let mut s = connect(&format!("udpout:{}", p.addr)).await;
    assert_eq!(s.autopilot(), Ident::new(1, 1));
    assert!(s.first_heartbeat().is_ardusub());
    assert!(!s.first_heartbeat().armed);
    assert_eq!(s.read_gcs_sysid().await.unwrap(), 255);

    // Save the motor functions, switch to Script1..8, confirm.
    let saved = s.read_params(&FUNCTIONS).await.unwrap();
    let motors: Vec<f32> = saved.iter().map(|(_, v)| *v).collect();
    assert_eq!(motors, vec![33.0, 34.0, 35.0, 36.0, 37.0, 38.0, 39.0, 40.0]);
    let script: Vec<(&str, f32)> = FUNCTIONS
        .iter()
        .enumerate()
        .map(|(k, n)| (*n, 94.0 + k as f32))
        .collect();
    s.set_params_confirmed(&script).await.unwrap();

    let streams = [
        StreamRequest::at_hz("SERVO_OUTPUT_RAW", 20.0, true).unwrap(),
        StreamRequest::at_hz("ATTITUDE", 20.0, true).unwrap(),
        StreamRequest::at_hz("SCALED_PRESSURE2", 10.0, true).unwrap(),
    ];
    let outcomes = s.request_streams(&streams).await.unwrap();
    assert!(outcomes.iter().all(|o| o.result.is_ok()), "{outcomes:?}");
    s.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .await
    .unwrap();

    // Drive the outputs for a while (20 Hz) and watch SERVO_OUTPUT_RAW follow.
    let cmd: [u16; 8] = [1600, 1400, 1550, 1450, 1500, 1520, 1480, 1510];
    let map = ChannelMap::identity();
    let mut monitor = OutputMonitor::new(10, 40);
    let mut sub = s.link().subscribe();
    let limits = Plausibility::default();
    let (mut matched, mut attitude_ok, mut pressure_ok) = (false, false, false);
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    for _ in 0..100 {
        tick.tick().await;
        s.send_override(&map, &cmd).await.unwrap();
        monitor.record_sent(&cmd);
        while let Some(f) = sub.try_next().unwrap() {
            if !s.is_from_autopilot(&f) {
                continue;
            }
            match telemetry::decode(&f.msg, &limits) {
                Some(Ok(Measurement::ServoOutputs(o))) if o.port == 0 => {
                    matched |= monitor.check(&o.pwm_us) == OutputCheck::Match && o.pwm_us == cmd;
                }
                Some(Ok(Measurement::Attitude(_))) => attitude_ok = true,
                Some(Ok(Measurement::Pressure(p))) if p.sensor == 2 => pressure_ok = true,
                Some(Err(rejected)) => panic!("plant telemetry rejected: {rejected}"),
                _ => {}
            }
        }
        if matched && attitude_ok && pressure_ok {
            break;
        }
    }
    assert!(matched, "SERVO_OUTPUT_RAW never showed the commanded PWMs");
    assert!(attitude_ok && pressure_ok);

    // Stop sending: the deadman hold runs out and all eight return to neutral.
    let neutral = sub
        .wait_for(
            tokio::time::Instant::now() + Duration::from_secs(5),
            |f| match &f.msg {
                MavMessage::SERVO_OUTPUT_RAW(d) => {
                    let o = telemetry::servo_outputs(d);
                    (o.pwm_us == [1500; 8]).then_some(())
                }
                _ => None,
            },
        )
        .await
        .unwrap();
    assert!(
        neutral.is_some(),
        "outputs did not return to 1500 after the overrides stopped"
    );

    // Restore what was saved and read it back.
    s.set_params_confirmed(&saved).await.unwrap();
    let back = s.read_params(&FUNCTIONS).await.unwrap();
    assert_eq!(back, saved);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn older_firmware_over_tcp_answers_sysid_mygcs() {
    let p = plant(true, |c| c.persona.gcs_sysid_param = GcsSysidParam::Old);
    let mut s = connect(&format!("tcpout:{}", p.addr)).await;
    assert_eq!(s.read_gcs_sysid().await.unwrap(), 255);
    assert_eq!(s.override_sender(), Some(Ident::new(255, 191)));
}
