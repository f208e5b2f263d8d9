//! Shared helpers for the `sim` tests: building a plant, talking to it without sockets, and a small
//! MAVLink client written directly with the mavlink crate for the socket tests.
#![allow(dead_code)]

use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;
use rovctl::config::sim::{Listen, SimConfig};
use rovctl::sim::server::{Server, ServerOptions};
use rovctl::sim::{load_model, Sim};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// The GCS (QGroundControl-like) sender: system 255, component 190.
pub const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};
/// The daemon: system 255 (the GCS id it overrides as), component 191.
pub const DAEMON: MavHeader = MavHeader {
    system_id: 255,
    component_id: 191,
    sequence: 0,
};

/// The shipped sim.toml, noise off.
pub fn config() -> SimConfig {
    let mut c = SimConfig::builtin().expect("embedded sim.toml");
    c.noise = rovctl::config::sim::NoiseConfig {
        attitude_rad: 0.0,
        rate_rad_s: 0.0,
        pressure_pa: 0.0,
        dvl_velocity_m_s: 0.0,
        altitude_m: 0.0,
        position_m: 0.0,
        velocity_m_s: 0.0,
        voltage_v: 0.0,
        current_a: 0.0,
    };
    c
}

pub fn sim_with(edit: impl FnOnce(&mut SimConfig)) -> Sim {
    let mut c = config();
    edit(&mut c);
    let model = load_model(&c, None).expect("plant model");
    Sim::new(&c, model, 7).expect("sim")
}

pub fn sim() -> Sim {
    sim_with(|_| {})
}

/// Every message in the outbox, then empties it.
pub fn drain(sim: &mut Sim) -> Vec<(MavHeader, MavMessage)> {
    sim.outbox().drain().map(|f| (f.header, f.msg)).collect()
}

pub fn param_values(msgs: &[(MavHeader, MavMessage)]) -> Vec<PARAM_VALUE_DATA> {
    msgs.iter()
        .filter_map(|(_, m)| match m {
            MavMessage::PARAM_VALUE(p) => Some(p.clone()),
            _ => None,
        })
        .collect()
}

pub fn param_set_msg(name: &str, value: f32) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// PARAM_SET from the GCS; the PARAM_VALUE answers.
pub fn set_param(sim: &mut Sim, name: &str, value: f32) -> Vec<PARAM_VALUE_DATA> {
    drain(sim);
    sim.handle(&GCS, &param_set_msg(name, value));
    param_values(&drain(sim))
}

pub fn command_msg(command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

/// COMMAND_LONG from the GCS; its COMMAND_ACK result and everything else that came out.
pub fn command(
    sim: &mut Sim,
    command: MavCmd,
    p: [f32; 7],
) -> (Option<MavResult>, Vec<MavMessage>) {
    drain(sim);
    sim.handle(&GCS, &command_msg(command, p));
    let out = drain(sim);
    let ack = out.iter().find_map(|(_, m)| match m {
        MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
        _ => None,
    });
    (ack, out.into_iter().map(|(_, m)| m).collect())
}

pub fn arm(sim: &mut Sim, on: bool) -> Option<MavResult> {
    let p1 = if on { 1.0 } else { 0.0 };
    command(
        sim,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .0
}

/// An RC_CHANNELS_OVERRIDE with channels 1..8 set and 9..18 "ignore" (0).
pub fn override_msg(first8: [u16; 8]) -> MavMessage {
    let c = first8;
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        chan1_raw: c[0],
        chan2_raw: c[1],
        chan3_raw: c[2],
        chan4_raw: c[3],
        chan5_raw: c[4],
        chan6_raw: c[5],
        chan7_raw: c[6],
        chan8_raw: c[7],
        target_system: 1,
        target_component: 1,
        chan9_raw: 0,
        chan10_raw: 0,
        chan11_raw: 0,
        chan12_raw: 0,
        chan13_raw: 0,
        chan14_raw: 0,
        chan15_raw: 0,
        chan16_raw: 0,
        chan17_raw: 0,
        chan18_raw: 0,
    })
}

/// Sets SERVO1..8_FUNCTION to `base + 0..7` (51 = RCIN passthrough, 94 = Script, 33 = Motor).
pub fn set_functions(sim: &mut Sim, base: i32) {
    for n in 1..=8 {
        let pv = set_param(sim, &format!("SERVO{n}_FUNCTION"), (base + n - 1) as f32);
        assert_eq!(pv.len(), 1);
        assert_eq!(pv[0].param_value, (base + n - 1) as f32);
    }
}

pub fn servo(sim: &Sim) -> [u16; 16] {
    *sim.persona().servo_pwm_us()
}

pub fn first8(sim: &Sim) -> [u16; 8] {
    let s = servo(sim);
    [s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7]]
}

// ---------------------------------------------------------------------------------------------------
// Socket side.

/// A plant served on an ephemeral loopback port in a background thread.
pub struct Running {
    pub addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    join: Option<std::thread::JoinHandle<Sim>>,
}

impl Running {
    /// Stops the server and returns the plant.
    pub fn stop(mut self) -> Sim {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        self.join
            .take()
            .expect("join")
            .join()
            .expect("server thread")
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

/// Serves `sim` on `udpin:127.0.0.1:0` (or TCP) at real-time speed.
pub fn serve(sim: Sim, tcp: bool) -> Running {
    let listen = if tcp {
        Listen::Tcp("127.0.0.1:0".parse().unwrap())
    } else {
        Listen::Udp("127.0.0.1:0".parse().unwrap())
    };
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let join = std::thread::spawn(move || {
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
            addr_tx
                .send(server.local_addr().expect("addr"))
                .expect("send addr");
            server
                .run(async {
                    let _ = stop_rx.await;
                })
                .await
                .expect("run")
        })
    });
    let addr = addr_rx.recv().expect("server address");
    Running {
        addr,
        stop: Some(stop_tx),
        join: Some(join),
    }
}

/// A MAVLink 2 client on a UDP socket, written with the mavlink crate's frame functions.
pub struct Client {
    socket: UdpSocket,
    server: SocketAddr,
    header: MavHeader,
    seq: u8,
    pending: Vec<(MavHeader, MavMessage)>,
}

impl Client {
    pub fn udp(server: SocketAddr, header: MavHeader) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind client");
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .expect("timeout");
        let mut c = Client {
            socket,
            server,
            header,
            seq: 0,
            pending: Vec::new(),
        };
        // A UDP server learns a peer from its first frame, as ArduPilot's does.
        c.send_as(header, &heartbeat_gcs());
        c
    }

    pub fn send(&mut self, msg: &MavMessage) {
        let h = self.header;
        self.send_as(h, msg);
    }

    pub fn send_as(&mut self, mut header: MavHeader, msg: &MavMessage) {
        header.sequence = self.seq;
        self.seq = self.seq.wrapping_add(1);
        let mut buf = Vec::new();
        mavlink::write_v2_msg(&mut buf, header, msg).expect("encode");
        self.socket.send_to(&buf, self.server).expect("send");
    }

    /// Next message (any), waiting at most `timeout`.
    pub fn recv(&mut self, timeout: Duration) -> Option<(MavHeader, MavMessage)> {
        let deadline = Instant::now() + timeout;
        loop {
            if !self.pending.is_empty() {
                return Some(self.pending.remove(0));
            }
            if Instant::now() >= deadline {
                return None;
            }
            let mut buf = [0u8; 2048];
            if let Ok((n, _)) = self.socket.recv_from(&mut buf) {
                let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
                while let Ok(frame) = reader.read_any_message::<MavMessage>() {
                    self.pending.push(frame);
                }
            }
        }
    }

    /// First message for which `pick` returns Some, within `timeout`.
    pub fn wait_for<T>(
        &mut self,
        timeout: Duration,
        mut pick: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> Option<T> {
        let deadline = Instant::now() + timeout;
        while let Some((h, m)) = self.recv(deadline.saturating_duration_since(Instant::now())) {
            if let Some(t) = pick(&h, &m) {
                return Some(t);
            }
        }
        None
    }

    /// Everything received during `duration`, with arrival times.
    pub fn collect(&mut self, duration: Duration) -> Vec<(Instant, MavHeader, MavMessage)> {
        let deadline = Instant::now() + duration;
        let mut out = Vec::new();
        while let Some((h, m)) = self.recv(deadline.saturating_duration_since(Instant::now())) {
            out.push((Instant::now(), h, m));
        }
        out
    }

    pub fn set_param(&mut self, name: &str, value: f32) -> Option<f32> {
        self.send(&param_set_msg(name, value));
        let name = name.to_owned();
        self.wait_for(Duration::from_secs(2), |_, m| match m {
            MavMessage::PARAM_VALUE(p) if p.param_id.to_str().ok() == Some(name.as_str()) => {
                Some(p.param_value)
            }
            _ => None,
        })
    }

    pub fn command(&mut self, command: MavCmd, p: [f32; 7]) -> Option<MavResult> {
        self.send(&command_msg(command, p));
        self.wait_for(Duration::from_secs(2), |_, m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        })
    }

    pub fn set_interval(&mut self, msg_id: u32, interval_us: f32) -> Option<MavResult> {
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [msg_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// The next SERVO_OUTPUT_RAW's first eight outputs.
    pub fn servo_outputs(&mut self, timeout: Duration) -> Option<[u16; 8]> {
        self.wait_for(timeout, |_, m| match m {
            MavMessage::SERVO_OUTPUT_RAW(s) => Some(servo8(s)),
            _ => None,
        })
    }
}

pub fn servo8(s: &SERVO_OUTPUT_RAW_DATA) -> [u16; 8] {
    [
        s.servo1_raw,
        s.servo2_raw,
        s.servo3_raw,
        s.servo4_raw,
        s.servo5_raw,
        s.servo6_raw,
        s.servo7_raw,
        s.servo8_raw,
    ]
}

/// A GCS heartbeat with every field set.
pub fn heartbeat_gcs() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}
