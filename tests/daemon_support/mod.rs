//! Test harness for the daemon's integration tests: `rovctl sim` and `rovctl run` as processes on
//! loopback, and two plain-UDP MAVLink peers that watch and poke them.
//!
//! The peers are deliberately not rovctl's own `link` layer: frames are built with the `mavlink`
//! crate's serializer and parsed by hand from the datagrams (MAVLink 2 header, payload parsed by the
//! dialect), so a bug in rovctl's framing cannot hide itself. One peer talks to the plant (as a ground
//! station on ArduSub's link would: it sees SERVO_OUTPUT_RAW, PARAM_VALUE, the pressure sensor), the
//! other is the operator's ground station on rovctl's operator endpoint (rovctl is told to send there
//! with `--operator udpout:…`, so the test's socket is the only peer and sees every reply).
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use rovctl::link::dialect::*;
use rovctl::link::signing::Signer;

pub const SIM_AIR_PRESSURE_PA: f64 = 101_325.0;
pub const SIM_WATER_DENSITY: f64 = 1000.0;
pub const SIM_G: f64 = 9.80665;

/// The plant's ArduSub.
pub const AUTOPILOT: (u8, u8) = (1, 1);
/// rovctl.
pub const ROVCTL: (u8, u8) = (1, 191);
/// Our ground station: the GCS system id ArduSub accepts (MAV_GCS_SYSID 255), QGroundControl's
/// component.
pub const GCS: (u8, u8) = (255, 190);

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_rovctl")
}

/// A unique scratch directory for one scenario.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "rovctl-test-{name}-{}-{}",
        std::process::id(),
        Instant::now().elapsed().as_nanos()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A UDP port nobody listens on right now.
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process whose stderr is kept (printed when a test fails) and which is killed on drop.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: Arc<Mutex<Vec<String>>>,
    /// When each line of `log` arrived.
    pub log_at: Arc<Mutex<Vec<Instant>>>,
    pub spawned: Instant,
}

impl Proc {
    /// Spawns `cmd` and keeps its stderr.
    pub fn spawn_cmd(name: &str, cmd: &mut Command) -> Self {
        Self::spawn(name, cmd).0
    }

    fn spawn(name: &str, cmd: &mut Command) -> (Self, Option<std::process::ChildStdout>) {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        let spawned = Instant::now();
        let log = Arc::new(Mutex::new(Vec::new()));
        let log_at = Arc::new(Mutex::new(Vec::new()));
        let stderr = child.stderr.take().unwrap();
        let (sink, sink_at) = (log.clone(), log_at.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                // Time first, so a reader that sees the line also sees its time.
                sink_at.lock().unwrap().push(Instant::now());
                sink.lock().unwrap().push(line);
            }
        });
        let stdout = child.stdout.take();
        (
            Proc {
                name: name.into(),
                child,
                log,
                log_at,
                spawned,
            },
            stdout,
        )
    }

    /// Waits for a stderr line containing `text`.
    pub fn wait_log(&self, text: &str, timeout: Duration) -> bool {
        wait_until(timeout, || {
            self.log.lock().unwrap().iter().any(|l| l.contains(text))
        })
    }

    /// The first stderr line containing `text` and how long after the spawn it came.
    pub fn log_line(&self, text: &str) -> Option<(Duration, String)> {
        let log = self.log.lock().unwrap();
        let at = self.log_at.lock().unwrap();
        let i = log.iter().position(|l| l.contains(text))?;
        Some((at[i].duration_since(self.spawned), log[i].clone()))
    }

    pub fn log_contains(&self, text: &str) -> bool {
        self.log.lock().unwrap().iter().any(|l| l.contains(text))
    }

    pub fn dump(&self) -> String {
        let log = self.log.lock().unwrap();
        let start = log.len().saturating_sub(60);
        format!(
            "--- {} (last {} lines)\n{}",
            self.name,
            log.len() - start,
            log[start..].join("\n")
        )
    }

    pub fn signal(&self, sig: &str) {
        let status = Command::new("kill")
            .args([&format!("-{sig}"), &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success(), "kill -{sig}");
    }

    /// Waits for the process to exit; its exit code.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait().unwrap() {
                return Some(status.code().unwrap_or(-1));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Polls `cond` every 10 ms until it holds or `timeout` passes.
pub fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if cond() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `rovctl sim` on an ephemeral loopback port.
pub fn start_sim(extra: &[&str]) -> (Proc, u16) {
    let mut cmd = Command::new(bin());
    cmd.args(["sim", "--listen", "udpin:127.0.0.1:0"])
        .args(extra);
    let (p, stdout) = Proc::spawn("rovctl sim", &mut cmd);
    let mut line = String::new();
    BufReader::new(stdout.unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .trim()
        .rsplit(':')
        .next()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("sim printed {line:?}\n{}", p.dump()));
    (p, port)
}

/// The test config every scenario starts from: the sim's world (surface pressure, fresh water), stream
/// re-assertion slow enough that a test's own rate changes stick.
pub const BASE_CONFIG: &str = r#"
[link]
heartbeat_wait_s = 10.0
stream_reassert_s = 600.0

[estimate]
surface_pressure_pa = 101325.0
water_density_kg_m3 = 1000.0
gravity_m_s2 = 9.80665
"#;

/// One daemon's files.
pub struct DaemonFiles {
    pub dir: PathBuf,
    pub config: PathBuf,
    pub state: PathBuf,
    pub telemetry: PathBuf,
}

impl DaemonFiles {
    pub fn new(dir: &Path, config_text: &str) -> Self {
        let config = dir.join("rovctl.toml");
        std::fs::write(&config, config_text).unwrap();
        DaemonFiles {
            dir: dir.to_owned(),
            config,
            state: dir.join("state.json"),
            telemetry: dir.join("telemetry"),
        }
    }
}

/// `rovctl run` against the plant on `sim_port`, sending operator traffic to `operator_port`.
pub fn start_daemon(files: &DaemonFiles, sim_port: u16, operator_port: u16) -> Proc {
    let mut cmd = Command::new(bin());
    cmd.args(["run", "--config"])
        .arg(&files.config)
        .args([
            "--autopilot",
            &format!("udpout:127.0.0.1:{sim_port}"),
            "--operator",
            &format!("udpout:127.0.0.1:{operator_port}"),
            "--state-file",
        ])
        .arg(&files.state)
        .arg("--telemetry-dir")
        .arg(&files.telemetry)
        .env("RUST_LOG", "info");
    Proc::spawn("rovctl run", &mut cmd).0
}

/// `rovctl neutral` for a daemon that died.
pub fn run_neutral(files: &DaemonFiles, sim_port: u16) -> (i32, String) {
    let out = Command::new(bin())
        .args(["neutral", "--config"])
        .arg(&files.config)
        .args([
            "--autopilot",
            &format!("udpout:127.0.0.1:{sim_port}"),
            "--state-file",
        ])
        .arg(&files.state)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// One frame a peer received.
#[derive(Clone, Debug)]
pub struct Rx {
    pub at: Instant,
    pub from: (u8, u8),
    pub signed: bool,
    pub msg: MavMessage,
}

/// Parses every MAVLink 2 frame in a datagram (header by hand, payload by the dialect).
pub fn parse_datagram(mut buf: &[u8], at: Instant, out: &mut Vec<Rx>) {
    while buf.len() >= 12 && buf[0] == 0xFD {
        let len = usize::from(buf[1]);
        let signed = buf[2] & 0x01 != 0;
        let total = 10 + len + 2 + if signed { 13 } else { 0 };
        if buf.len() < total {
            return;
        }
        let from = (buf[5], buf[6]);
        let id = u32::from(buf[7]) | u32::from(buf[8]) << 8 | u32::from(buf[9]) << 16;
        if let Ok(msg) = MavMessage::parse(MavlinkVersion::V2, id, &buf[10..10 + len]) {
            out.push(Rx {
                at,
                from,
                signed,
                msg,
            });
        }
        buf = &buf[total..];
    }
}

/// A plain-UDP MAVLink peer: a reader thread keeps every frame, a heartbeat thread says hello once a
/// second (as a ground station) while `heartbeat` is set.
pub struct Peer {
    socket: Arc<UdpSocket>,
    remote: Arc<Mutex<Option<SocketAddr>>>,
    pub rx: Arc<Mutex<Vec<Rx>>>,
    pub heartbeat: Arc<AtomicBool>,
    /// When set, heartbeats go out signed with it.
    pub signer: Arc<Mutex<Option<Arc<Signer>>>>,
    stop: Arc<AtomicBool>,
    seq: Mutex<u8>,
    pub me: (u8, u8),
}

impl Peer {
    /// A peer talking to `remote` (the plant) or, with `None`, bound to `port` and answering whoever
    /// sends to it (rovctl's `--operator udpout:` endpoint).
    pub fn new(me: (u8, u8), remote: Option<SocketAddr>, port: u16) -> Self {
        let socket = Arc::new(UdpSocket::bind(("127.0.0.1", port)).unwrap());
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let peer = Peer {
            socket,
            remote: Arc::new(Mutex::new(remote)),
            rx: Arc::new(Mutex::new(Vec::new())),
            heartbeat: Arc::new(AtomicBool::new(true)),
            signer: Arc::new(Mutex::new(None)),
            stop: Arc::new(AtomicBool::new(false)),
            seq: Mutex::new(0),
            me,
        };
        let (socket, remote, rx, stop) = (
            peer.socket.clone(),
            peer.remote.clone(),
            peer.rx.clone(),
            peer.stop.clone(),
        );
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            let mut frames = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                if let Ok((n, from)) = socket.recv_from(&mut buf) {
                    remote.lock().unwrap().get_or_insert(from);
                    frames.clear();
                    parse_datagram(&buf[..n], Instant::now(), &mut frames);
                    rx.lock().unwrap().extend(frames.drain(..));
                }
            }
        });
        let hb = heartbeat_msg();
        let (socket, remote, beat, stop, signer) = (
            peer.socket.clone(),
            peer.remote.clone(),
            peer.heartbeat.clone(),
            peer.stop.clone(),
            peer.signer.clone(),
        );
        let me = peer.me;
        std::thread::spawn(move || {
            let mut seq = 0u8;
            while !stop.load(Ordering::Relaxed) {
                if beat.load(Ordering::Relaxed) {
                    if let Some(to) = *remote.lock().unwrap() {
                        let bytes = match signer.lock().unwrap().as_ref() {
                            Some(signer) => signed_frame(me, seq, &hb, signer),
                            None => frame(me, seq, &hb),
                        };
                        let _ = socket.send_to(&bytes, to);
                        seq = seq.wrapping_add(1);
                    }
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        peer
    }

    /// Waits until the peer has an address to send to.
    pub fn wait_remote(&self, timeout: Duration) -> bool {
        wait_until(timeout, || self.remote.lock().unwrap().is_some())
    }

    fn next_seq(&self) -> u8 {
        let mut s = self.seq.lock().unwrap();
        *s = s.wrapping_add(1);
        *s
    }

    pub fn send_bytes(&self, bytes: &[u8]) {
        let to = self.remote.lock().unwrap().expect("peer has no remote yet");
        self.socket.send_to(bytes, to).unwrap();
    }

    /// Sends `msg` unsigned as `me`.
    pub fn send(&self, msg: &MavMessage) {
        let bytes = frame(self.me, self.next_seq(), msg);
        self.send_bytes(&bytes);
    }

    /// Sends `msg` signed with `signer`; returns the bytes (to replay them).
    pub fn send_signed(&self, msg: &MavMessage, signer: &Signer) -> Vec<u8> {
        let bytes = signed_frame(self.me, self.next_seq(), msg, signer);
        self.send_bytes(&bytes);
        bytes
    }

    /// Index of the next frame to arrive.
    pub fn mark(&self) -> usize {
        self.rx.lock().unwrap().len()
    }

    /// The first frame at or after `from` that `pick` accepts, waiting up to `timeout`.
    pub fn wait_for<T>(
        &self,
        from: usize,
        timeout: Duration,
        mut pick: impl FnMut(&Rx) -> Option<T>,
    ) -> Option<T> {
        let deadline = Instant::now() + timeout;
        let mut seen = from;
        loop {
            {
                let rx = self.rx.lock().unwrap();
                for r in &rx[seen.min(rx.len())..] {
                    if let Some(t) = pick(r) {
                        return Some(t);
                    }
                }
                seen = rx.len();
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Every frame from `from` on that `pick` accepts.
    pub fn collect<T>(&self, from: usize, mut pick: impl FnMut(&Rx) -> Option<T>) -> Vec<T> {
        let rx = self.rx.lock().unwrap();
        rx[from.min(rx.len())..]
            .iter()
            .filter_map(&mut pick)
            .collect()
    }

    /// STATUSTEXTs from `who` since `from`, chunks (same non-zero id) joined into whole texts.
    pub fn texts(&self, from: usize, who: (u8, u8)) -> Vec<String> {
        let chunks = self.collect(from, |r| match &r.msg {
            MavMessage::STATUSTEXT(d) if r.from == who => Some((d.id, text(&d.text))),
            _ => None,
        });
        let mut out = Vec::new();
        let mut open: Option<(u16, String)> = None;
        for (id, t) in chunks {
            let last_chunk = t.len() < 50;
            match (&mut open, id) {
                (_, 0) => out.push(t),
                (Some((oid, acc)), id) if *oid == id => {
                    acc.push_str(&t);
                    if last_chunk {
                        out.push(open.take().unwrap().1);
                    }
                }
                (_, id) => {
                    if let Some((_, acc)) = open.take() {
                        out.push(acc);
                    }
                    if last_chunk {
                        out.push(t);
                    } else {
                        open = Some((id, t));
                    }
                }
            }
        }
        out
    }

    /// Waits for a whole STATUSTEXT from `who` containing `needle`.
    pub fn wait_text(
        &self,
        from: usize,
        who: (u8, u8),
        needle: &str,
        timeout: Duration,
    ) -> Option<String> {
        let mut found = None;
        wait_until(timeout, || {
            found = self
                .texts(from, who)
                .into_iter()
                .find(|t| t.contains(needle));
            found.is_some()
        });
        found
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

pub fn text(t: &[u8; 50]) -> String {
    let n = t.iter().position(|&b| b == 0).unwrap_or(50);
    String::from_utf8_lossy(&t[..n]).into_owned()
}

fn header(me: (u8, u8), seq: u8) -> MavHeader {
    MavHeader {
        system_id: me.0.into(),
        component_id: me.1,
        sequence: seq,
    }
}

pub fn signed_frame(me: (u8, u8), seq: u8, msg: &MavMessage, signer: &Signer) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(header(me, seq), msg);
    signer.sign(&mut raw);
    raw.raw_bytes().to_vec()
}

pub fn frame(me: (u8, u8), seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header(me, seq), msg);
    raw.raw_bytes().to_vec()
}

pub fn heartbeat_msg() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

pub fn command_long(target: (u8, u8), command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target.0,
        target_component: target.1,
        confirmation: 0,
    })
}

/// Position + yaw type_mask (velocity, acceleration, yaw rate ignored).
pub fn position_yaw_mask() -> PositionTargetTypemask {
    use PositionTargetTypemask as M;
    M::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED to rovctl.
pub fn setpoint(n: f32, e: f32, d: f32, yaw_rad: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: 0,
        x: n,
        y: e,
        z: d,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: yaw_rad,
        yaw_rate: 0.0,
        type_mask: position_yaw_mask(),
        target_system: ROVCTL.0,
        target_component: ROVCTL.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

pub fn param_set(target: (u8, u8), name: &str, value: f32) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: target.0,
        target_component: target.1,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

pub fn param_read(target: (u8, u8), name: &str) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: target.0,
        target_component: target.1,
        param_id: name.into(),
    })
}

pub fn manual_control(x: i16, y: i16, z: i16, r: i16) -> MavMessage {
    MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
        x,
        y,
        z,
        r,
        buttons: 0,
        target: 1,
        ..MANUAL_CONTROL_DATA::DEFAULT
    })
}

fn param_name(id: &mavlink::types::CharArray<16>) -> String {
    let n = id.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&id[..n]).into_owned()
}

/// The plant as a ground station sees it.
pub struct Plant {
    pub proc: Proc,
    pub port: u16,
    pub peer: Peer,
}

impl Plant {
    pub fn start(extra: &[&str]) -> Self {
        let (proc, port) = start_sim(extra);
        let peer = Peer::new(GCS, Some(SocketAddr::from(([127, 0, 0, 1], port))), 0);
        let plant = Plant { proc, port, peer };
        // The sim answers a peer once it has heard from it: the heartbeat thread says hello.
        assert!(
            plant
                .peer
                .wait_for(0, Duration::from_secs(10), |r| matches!(
                    r.msg,
                    MavMessage::HEARTBEAT(_)
                )
                .then_some(()))
                .is_some(),
            "no heartbeat from the sim\n{}",
            plant.proc.dump()
        );
        plant
    }

    /// Reads a parameter of the autopilot.
    pub fn param(&self, name: &str) -> Option<f32> {
        for _ in 0..5 {
            let mark = self.peer.mark();
            self.peer.send(&param_read(AUTOPILOT, name));
            let got = self
                .peer
                .wait_for(mark, Duration::from_millis(500), |r| match &r.msg {
                    MavMessage::PARAM_VALUE(d)
                        if r.from == AUTOPILOT && param_name(&d.param_id) == name =>
                    {
                        Some(d.param_value)
                    }
                    _ => None,
                });
            if got.is_some() {
                return got;
            }
        }
        None
    }

    pub fn servo_functions(&self) -> Vec<f32> {
        (1..=8)
            .map(|k| {
                self.param(&format!("SERVO{k}_FUNCTION"))
                    .unwrap_or(f32::NAN)
            })
            .collect()
    }

    pub fn set_param(&self, name: &str, value: f32) {
        self.peer.send(&param_set(AUTOPILOT, name, value));
    }

    /// A command to the autopilot, acknowledged.
    pub fn command(&self, command: MavCmd, p: [f32; 7]) -> Option<MavResult> {
        for _ in 0..5 {
            let mark = self.peer.mark();
            self.peer.send(&command_long(AUTOPILOT, command, p));
            let got = self
                .peer
                .wait_for(mark, Duration::from_millis(500), |r| match &r.msg {
                    MavMessage::COMMAND_ACK(d) if r.from == AUTOPILOT && d.command == command => {
                        Some(d.result)
                    }
                    _ => None,
                });
            if got.is_some() {
                return got;
            }
        }
        None
    }

    /// Arms and waits for the heartbeat that says so (rovctl reads the same heartbeat).
    pub fn arm(&self) {
        let mark = self.peer.mark();
        assert_eq!(
            self.command(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        let armed = self
            .peer
            .wait_for(mark, Duration::from_secs(3), |r| match &r.msg {
                MavMessage::HEARTBEAT(d)
                    if r.from == AUTOPILOT
                        && d.base_mode
                            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED) =>
                {
                    Some(())
                }
                _ => None,
            });
        assert!(armed.is_some(), "no armed heartbeat");
        std::thread::sleep(Duration::from_millis(200));
    }

    /// A stream's rate (Hz; 0 = off), shared with rovctl.
    pub fn set_rate(&self, message_id: u32, hz: f64) -> Option<MavResult> {
        let interval_us = if hz > 0.0 { 1e6 / hz } else { -1.0 };
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [
                message_id as f32,
                interval_us as f32,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        )
    }

    /// SERVO_OUTPUT_RAW outputs 1..8 since `from`, with arrival times.
    pub fn servos(&self, from: usize) -> Vec<(Instant, [u16; 8])> {
        self.peer.collect(from, |r| match &r.msg {
            MavMessage::SERVO_OUTPUT_RAW(d) if r.from == AUTOPILOT && d.port == 0 => Some((
                r.at,
                [
                    d.servo1_raw,
                    d.servo2_raw,
                    d.servo3_raw,
                    d.servo4_raw,
                    d.servo5_raw,
                    d.servo6_raw,
                    d.servo7_raw,
                    d.servo8_raw,
                ],
            )),
            _ => None,
        })
    }

    pub fn last_servo(&self) -> Option<[u16; 8]> {
        self.servos(self.peer.mark().saturating_sub(400))
            .last()
            .map(|s| s.1)
    }

    /// Depth of the pressure sensor from SCALED_PRESSURE2 and the sim's world (m), since `from`.
    pub fn depths(&self, from: usize) -> Vec<(Instant, f64)> {
        self.peer.collect(from, |r| match &r.msg {
            MavMessage::SCALED_PRESSURE2(d) if r.from == AUTOPILOT => Some((
                r.at,
                (f64::from(d.press_abs) * 100.0 - SIM_AIR_PRESSURE_PA)
                    / (SIM_WATER_DENSITY * SIM_G),
            )),
            _ => None,
        })
    }

    /// LOCAL_POSITION_NED (N, E, D) since `from`.
    pub fn positions(&self, from: usize) -> Vec<(Instant, [f64; 3])> {
        self.peer.collect(from, |r| match &r.msg {
            MavMessage::LOCAL_POSITION_NED(d) if r.from == AUTOPILOT => {
                Some((r.at, [d.x.into(), d.y.into(), d.z.into()]))
            }
            _ => None,
        })
    }
}

/// Whether every output reads 1500 µs.
pub fn all_neutral(pwm: &[u16; 8]) -> bool {
    pwm.iter().all(|&p| p == 1500)
}

/// The operator's ground station on rovctl's operator endpoint.
pub struct Operator {
    pub peer: Peer,
    pub port: u16,
}

impl Operator {
    /// Bound to a port the OS picks (port 0), so no other process can take it between choosing and
    /// binding (a free_udp_port() chosen, dropped and bound again raced with the plant's own binding).
    pub fn new() -> Self {
        let peer = Peer::new(GCS, None, 0);
        let port = peer
            .socket
            .local_addr()
            .expect("operator socket address")
            .port();
        Operator { peer, port }
    }

    /// Waits for rovctl's first heartbeat (which also tells the peer where rovctl is).
    pub fn wait_daemon(&self, timeout: Duration) -> bool {
        self.peer
            .wait_for(0, timeout, |r| match &r.msg {
                MavMessage::HEARTBEAT(d)
                    if r.from == ROVCTL && d.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER =>
                {
                    Some(())
                }
                _ => None,
            })
            .is_some()
    }

    /// rovctl's heartbeat state code (custom_mode) since `from`.
    pub fn states(&self, from: usize) -> Vec<u32> {
        self.peer.collect(from, |r| match &r.msg {
            MavMessage::HEARTBEAT(d) if r.from == ROVCTL => Some(d.custom_mode),
            _ => None,
        })
    }

    /// Sends a setpoint and waits for rovctl's verdict (its `accepted` / `refused` STATUSTEXT).
    pub fn goto(&self, msg: &MavMessage) -> String {
        let mark = self.peer.mark();
        self.peer.send(msg);
        self.verdict(mark)
    }

    pub fn verdict(&self, mark: usize) -> String {
        let mut found = None;
        wait_until(Duration::from_secs(3), || {
            found =
                self.peer.texts(mark, ROVCTL).into_iter().find(|t| {
                    t.starts_with("rovctl: accepted") || t.starts_with("rovctl: refused")
                });
            found.is_some()
        });
        found.unwrap_or_else(|| "no answer".into())
    }

    /// A command to rovctl: its COMMAND_ACK result and result_param2.
    pub fn command(&self, command: MavCmd, p: [f32; 7]) -> Option<(MavResult, i32)> {
        let mark = self.peer.mark();
        self.peer.send(&command_long(ROVCTL, command, p));
        self.peer
            .wait_for(mark, Duration::from_secs(3), |r| match &r.msg {
                MavMessage::COMMAND_ACK(d) if r.from == ROVCTL && d.command == command => {
                    Some((d.result, d.result_param2))
                }
                _ => None,
            })
    }

    pub fn hold(&self) -> Option<(MavResult, i32)> {
        self.command(
            MavCmd::MAV_CMD_OVERRIDE_GOTO,
            [0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    pub fn release(&self) -> Option<(MavResult, i32)> {
        self.command(MavCmd::MAV_CMD_NAV_GUIDED_ENABLE, [0.0; 7])
    }

    /// The last POSITION_TARGET_LOCAL_NED rovctl sent since `from`: (N, E, D, yaw).
    pub fn target(&self, from: usize) -> Option<[f32; 4]> {
        self.peer
            .collect(from, |r| match &r.msg {
                MavMessage::POSITION_TARGET_LOCAL_NED(d) if r.from == ROVCTL => {
                    Some([d.x, d.y, d.z, d.yaw])
                }
                _ => None,
            })
            .last()
            .copied()
    }
}

impl Default for Operator {
    fn default() -> Self {
        Self::new()
    }
}

/// A running scenario: plant, operator, daemon. Prints the processes' logs if the test panics.
pub struct Scenario {
    pub name: String,
    pub plant: Plant,
    pub operator: Operator,
    pub files: DaemonFiles,
    pub daemon: Option<Proc>,
}

impl Scenario {
    /// Plant and daemon with `config` (appended to [`BASE_CONFIG`]), started and ready.
    pub fn start(name: &str, config: &str, sim_args: &[&str]) -> Self {
        Self::start_full(name, &merge_config(BASE_CONFIG, config), sim_args, |_| {})
    }

    /// Plant and daemon with the whole daemon config `config_text`; `prepare` sees the daemon's files
    /// before it starts (e.g. to leave a saved surface pressure).
    pub fn start_full(
        name: &str,
        config_text: &str,
        sim_args: &[&str],
        prepare: impl FnOnce(&DaemonFiles),
    ) -> Self {
        let dir = scratch(name);
        let plant = Plant::start(sim_args);
        let operator = Operator::new();
        let files = DaemonFiles::new(&dir, config_text);
        prepare(&files);
        let daemon = start_daemon(&files, plant.port, operator.port);
        let s = Scenario {
            name: name.into(),
            plant,
            operator,
            files,
            daemon: Some(daemon),
        };
        assert!(
            s.daemon().wait_log("running:", Duration::from_secs(60)),
            "daemon did not start\n{}",
            s.dump()
        );
        assert!(
            s.operator.wait_daemon(Duration::from_secs(10)),
            "no rovctl heartbeat\n{}",
            s.dump()
        );
        // Ready to engage: the deadman script showed life (or passthrough, which has none).
        assert!(
            wait_until(Duration::from_secs(15), || s
                .daemon()
                .log_contains("deadman script alive")
                || s.daemon().log_contains("PASSTHROUGH")
                || s.daemon().log_contains("deadman script not running")),
            "daemon never reported on the deadman script\n{}",
            s.dump()
        );
        s
    }

    pub fn daemon(&self) -> &Proc {
        self.daemon.as_ref().expect("daemon running")
    }

    pub fn dump(&self) -> String {
        let mut s = self.plant.proc.dump();
        if let Some(d) = &self.daemon {
            s.push('\n');
            s.push_str(&d.dump());
        }
        s
    }

    /// Arms the plant and engages at `depth_m`, waiting until rovctl says it is engaged.
    pub fn arm_and_go(&self, depth_m: f32) {
        self.plant.arm();
        let mark = self.operator.peer.mark();
        let verdict = self.operator.goto(&setpoint(0.0, 0.0, depth_m, 0.0));
        assert!(verdict.contains("accepted"), "{verdict}\n{}", self.dump());
        assert!(
            self.operator
                .peer
                .wait_text(mark, ROVCTL, "engaged", Duration::from_secs(3))
                .is_some(),
            "not engaged\n{}",
            self.dump()
        );
    }
}

impl Drop for Scenario {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "=== scenario {} (files kept in {}) ===\n{}",
                self.name,
                self.files.dir.display(),
                self.dump()
            );
        } else {
            cleanup(&self.files.dir);
        }
    }
}

/// Removes a scratch directory (kept when the test failed, for its logs and recordings).
pub fn cleanup(dir: &Path) {
    if !std::thread::panicking() {
        let _ = std::fs::remove_dir_all(dir);
    }
}

/// `extra` TOML merged over `base` (tables of `extra` replace keys of the same table in `base`).
pub fn merge_config(base: &str, extra: &str) -> String {
    let mut b: toml::Table = toml::from_str(base).unwrap();
    let e: toml::Table = toml::from_str(extra).unwrap();
    for (k, v) in e {
        match (b.get_mut(&k), v) {
            (Some(toml::Value::Table(bt)), toml::Value::Table(et)) => {
                for (kk, vv) in et {
                    bt.insert(kk, vv);
                }
            }
            (_, v) => {
                b.insert(k, v);
            }
        }
    }
    toml::to_string(&b).unwrap()
}

/// Mean of the values.
pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

#[allow(unused)]
pub fn read_all(mut r: impl Read) -> String {
    let mut s = String::new();
    let _ = r.read_to_string(&mut s);
    s
}
