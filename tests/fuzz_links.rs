//! Issue 11 item 2: hostile and garbled traffic on both of the daemon's links while it flies.
//!
//! `rovctl run` flies the built-in plant through a UDP proxy on its autopilot link; the proxy forwards
//! both ways, records every RC_CHANNELS_OVERRIDE the daemon sends, and injects fuzz frames towards the
//! daemon as if from the autopilot's address. The operator endpoint gets its own fuzz from the test's
//! ground station socket. Each link gets [`FRAMES_PER_LINK`] frames: MAVLink 2 frames with valid
//! checksums and random payloads (random length up to the full one) for every message of the
//! ardupilotmega dialect, with NaN/±inf/huge floats planted, from random senders including the
//! autopilot's own id; MAVLink 1 frames; truncated frames; bad checksums; noise. Never from the pilot's
//! ground station id (255): its MANUAL_CONTROL is the pilot taking over, by design.
//!
//! Asserted while fuzzing: the daemon keeps running, its overrides keep their 20 Hz (≥ 18 Hz, no gap
//! over 250 ms), every override channel is 1100..1900 µs or 65535 (ignore). Afterwards a valid goto is
//! accepted and the plant (an independent measurement: its raw SCALED_PRESSURE2) gets there. Loopback
//! only, seeded, bounded in count and time (about 10 s of fuzzing).

mod daemon_support;

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use daemon_support::*;
use mavlink::{MavlinkVersion, Message};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rovctl::link::dialect::*;

/// Frames per link (issue 11: at least 10⁵ each).
const FRAMES_PER_LINK: u64 = 100_000;
/// Frames per burst, and the pause after each: about 25 000 frames/s per link.
const BURST: u64 = 100;
const BURST_PAUSE: Duration = Duration::from_millis(4);

/// MAVLink's CRC-16/MCRF4XX (X.25), one byte.
fn crc_accumulate(byte: u8, crc: u16) -> u16 {
    let mut tmp = byte ^ (crc as u8);
    tmp ^= tmp << 4;
    let tmp = u16::from(tmp);
    (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
}

fn crc(bytes: &[u8], extra: u8) -> u16 {
    let c = bytes.iter().fold(0xFFFF, |c, &b| crc_accumulate(b, c));
    crc_accumulate(extra, c)
}

/// A MAVLink 2 frame of message `id` with `payload` and a valid checksum.
fn frame_v2(seq: u8, from: (u8, u8), id: u32, payload: &[u8]) -> Vec<u8> {
    let mut f = vec![
        0xFD,
        payload.len() as u8,
        0,
        0,
        seq,
        from.0,
        from.1,
        id as u8,
        (id >> 8) as u8,
        (id >> 16) as u8,
    ];
    f.extend_from_slice(payload);
    let c = crc(&f[1..], MavMessage::extra_crc(id));
    f.extend_from_slice(&c.to_le_bytes());
    f
}

/// A MAVLink 1 frame (message ids below 256 only).
fn frame_v1(seq: u8, from: (u8, u8), id: u8, payload: &[u8]) -> Vec<u8> {
    let mut f = vec![0xFE, payload.len() as u8, seq, from.0, from.1, id];
    f.extend_from_slice(payload);
    let c = crc(&f[1..], MavMessage::extra_crc(u32::from(id)));
    f.extend_from_slice(&c.to_le_bytes());
    f
}

/// Every message of the dialect with its full (MAVLink 1, untruncated) payload length.
fn dialect() -> Vec<(u32, usize)> {
    MavMessage::all_ids()
        .iter()
        .filter_map(|&id| {
            let m = MavMessage::default_message_from_id(id)?;
            let mut buf = [0u8; 280];
            let n = m.ser(MavlinkVersion::V1, &mut buf);
            Some((id, n.max(1)))
        })
        .collect()
}

const FLOATS: [f32; 7] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    -f32::MAX,
    1e30,
    -0.0,
];

/// Random bytes with a few float-sized slots set to NaN, ±inf or huge values.
fn payload(rng: &mut SmallRng, len: usize) -> Vec<u8> {
    let mut p: Vec<u8> = (0..len).map(|_| rng.random()).collect();
    for _ in 0..rng.random_range(0..4) {
        if len >= 4 {
            let at = rng.random_range(0..=(len - 4)) & !3;
            let f = FLOATS[rng.random_range(0..FLOATS.len())];
            p[at..at + 4].copy_from_slice(&f.to_le_bytes());
        }
    }
    p
}

/// A sender: the autopilot's own id (spoofed), the DVL's, or anyone but the pilot's ground station.
fn sender(rng: &mut SmallRng) -> (u8, u8) {
    match rng.random_range(0..10) {
        0..=3 => (1, 1),
        4 => (1, rng.random()),
        _ => (rng.random_range(1..=254), rng.random()),
    }
}

/// What one fuzz frame was, for the counts.
#[derive(Default, Debug)]
struct Counts {
    valid_v2: u64,
    v1: u64,
    truncated: u64,
    bad_crc: u64,
    noise: u64,
}

fn fuzz_frame(rng: &mut SmallRng, ids: &[(u32, usize)], seq: u8, counts: &mut Counts) -> Vec<u8> {
    let (id, full) = ids[rng.random_range(0..ids.len())];
    let from = sender(rng);
    let len = rng.random_range(1..=full);
    match rng.random_range(0..100) {
        0..=59 => {
            counts.valid_v2 += 1;
            frame_v2(seq, from, id, &payload(rng, len))
        }
        60..=69 => {
            counts.v1 += 1;
            let small: Vec<_> = ids.iter().filter(|(i, _)| *i < 256).collect();
            let (id, full) = *small[rng.random_range(0..small.len())];
            frame_v1(seq, from, id as u8, &payload(rng, full))
        }
        70..=79 => {
            counts.truncated += 1;
            let f = frame_v2(seq, from, id, &payload(rng, len));
            let cut = rng.random_range(1..f.len());
            f[..cut].to_vec()
        }
        80..=89 => {
            counts.bad_crc += 1;
            let mut f = frame_v2(seq, from, id, &payload(rng, len));
            let k = f.len() - 1 - rng.random_range(0..2);
            f[k] ^= rng.random_range(1..=255u8);
            f
        }
        _ => {
            counts.noise += 1;
            let n = rng.random_range(1..300);
            let mut b: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            if rng.random_bool(0.5) {
                b[0] = if rng.random_bool(0.5) { 0xFD } else { 0xFE };
            }
            b
        }
    }
}

/// An override the daemon sent: when, and channels 1..18.
type Sent = (Instant, [u16; 18]);

fn channels(d: &RC_CHANNELS_OVERRIDE_DATA) -> [u16; 18] {
    [
        d.chan1_raw,
        d.chan2_raw,
        d.chan3_raw,
        d.chan4_raw,
        d.chan5_raw,
        d.chan6_raw,
        d.chan7_raw,
        d.chan8_raw,
        d.chan9_raw,
        d.chan10_raw,
        d.chan11_raw,
        d.chan12_raw,
        d.chan13_raw,
        d.chan14_raw,
        d.chan15_raw,
        d.chan16_raw,
        d.chan17_raw,
        d.chan18_raw,
    ]
}

/// The proxy between the daemon and the plant, which also injects fuzz towards the daemon.
struct Proxy {
    socket: Arc<UdpSocket>,
    port: u16,
    daemon: Arc<Mutex<Option<SocketAddr>>>,
    overrides: Arc<Mutex<Vec<Sent>>>,
    stop: Arc<AtomicBool>,
    forwarded: Arc<AtomicU64>,
}

impl Proxy {
    fn start(plant_port: u16) -> Self {
        let socket = Arc::new(UdpSocket::bind("127.0.0.1:0").unwrap());
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let port = socket.local_addr().unwrap().port();
        let plant = SocketAddr::from(([127, 0, 0, 1], plant_port));
        let p = Proxy {
            socket,
            port,
            daemon: Arc::new(Mutex::new(None)),
            overrides: Arc::new(Mutex::new(Vec::new())),
            stop: Arc::new(AtomicBool::new(false)),
            forwarded: Arc::new(AtomicU64::new(0)),
        };
        let (socket, daemon, overrides, stop, forwarded) = (
            p.socket.clone(),
            p.daemon.clone(),
            p.overrides.clone(),
            p.stop.clone(),
            p.forwarded.clone(),
        );
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            let mut frames = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let Ok((n, from)) = socket.recv_from(&mut buf) else {
                    continue;
                };
                if from == plant {
                    if let Some(d) = *daemon.lock().unwrap() {
                        let _ = socket.send_to(&buf[..n], d);
                    }
                    continue;
                }
                daemon.lock().unwrap().get_or_insert(from);
                let _ = socket.send_to(&buf[..n], plant);
                forwarded.fetch_add(1, Ordering::Relaxed);
                frames.clear();
                parse_datagram(&buf[..n], Instant::now(), &mut frames);
                let mut o = overrides.lock().unwrap();
                for r in &frames {
                    if let MavMessage::RC_CHANNELS_OVERRIDE(d) = &r.msg {
                        o.push((r.at, channels(d)));
                    }
                }
            }
        });
        p
    }

    fn inject(&self, bytes: &[u8]) {
        if let Some(d) = *self.daemon.lock().unwrap() {
            let _ = self.socket.send_to(bytes, d);
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Sends `FRAMES_PER_LINK` fuzz frames through `send`, paced in bursts.
fn fuzz(seed: u64, send: impl Fn(&[u8])) -> Counts {
    let ids = dialect();
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut counts = Counts::default();
    for k in 0..FRAMES_PER_LINK {
        let f = fuzz_frame(&mut rng, &ids, k as u8, &mut counts);
        send(&f);
        if k % BURST == BURST - 1 {
            std::thread::sleep(BURST_PAUSE);
        }
    }
    counts
}

fn plant_depth_m(s: &Scenario) -> f64 {
    let mark = s.plant.peer.mark();
    std::thread::sleep(Duration::from_millis(600));
    mean(&s.plant.depths(mark).iter().map(|d| d.1).collect::<Vec<_>>())
}

#[test]
fn frames_of_the_fuzzer_are_what_the_mavlink_crate_reads() {
    // The generator's checksums are the real ones: the crate decodes a known message built by it.
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 19,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    // Byte for byte what the mavlink crate writes, in both versions.
    let header = mavlink::MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 3,
    };
    let mut buf = [0u8; 280];
    let n = hb.ser(MavlinkVersion::V2, &mut buf);
    let mut want = Vec::new();
    mavlink::write_v2_msg(&mut want, header, &hb).unwrap();
    assert_eq!(frame_v2(3, (1, 1), 0, &buf[..n]), want);
    let n = hb.ser(MavlinkVersion::V1, &mut buf);
    let mut want = Vec::new();
    mavlink::write_v1_msg(&mut want, header, &hb).unwrap();
    assert_eq!(frame_v1(3, (1, 1), 0, &buf[..n]), want);
    assert!(dialect().len() > 200, "{} messages", dialect().len());
}

#[test]
fn fuzz_on_both_links_while_flying_then_a_goto_still_works() {
    let dir = scratch("fuzz-links");
    let plant = Plant::start(&[]);
    let proxy = Proxy::start(plant.port);
    let operator = Operator::new();
    let files = DaemonFiles::new(&dir, BASE_CONFIG);
    let daemon = start_daemon(&files, proxy.port, operator.port);
    let mut s = Scenario {
        name: "fuzz-links".into(),
        plant,
        operator,
        files,
        daemon: Some(daemon),
    };
    assert!(
        s.daemon().wait_log("running:", Duration::from_secs(60)),
        "{}",
        s.dump()
    );
    assert!(
        s.operator.wait_daemon(Duration::from_secs(10)),
        "{}",
        s.dump()
    );
    assert!(
        wait_until(Duration::from_secs(15), || s
            .daemon()
            .log_contains("deadman script alive")),
        "{}",
        s.dump()
    );
    s.arm_and_go(1.0);
    std::thread::sleep(Duration::from_secs(2));

    let started = Instant::now();
    let mark = proxy.overrides.lock().unwrap().len();
    let (ap_counts, op_counts) = std::thread::scope(|scope| {
        let ap = scope.spawn(|| fuzz(11, |f| proxy.inject(f)));
        let op = scope.spawn(|| fuzz(12, |f| s.operator.peer.send_bytes(f)));
        (ap.join().unwrap(), op.join().unwrap())
    });
    let fuzz_s = started.elapsed().as_secs_f64();
    let sent: Vec<Sent> = proxy.overrides.lock().unwrap()[mark..].to_vec();
    eprintln!(
        "fuzzed {FRAMES_PER_LINK} frames per link in {fuzz_s:.1} s: autopilot link {ap_counts:?}, \
         operator endpoint {op_counts:?}; {} overrides meanwhile",
        sent.len()
    );
    assert!(s
        .daemon
        .as_ref()
        .is_some_and(|d| d.log_contains("running:")));
    let rate_hz = sent.len() as f64 / fuzz_s;
    let gaps: Vec<f64> = sent
        .windows(2)
        .map(|w| w[1].0.duration_since(w[0].0).as_secs_f64())
        .collect();
    let max_gap_s = gaps.iter().copied().fold(0.0, f64::max);
    assert!(
        rate_hz >= 18.0 && max_gap_s <= 0.25,
        "overrides at {rate_hz:.1} Hz, longest gap {max_gap_s:.3} s during the fuzz\n{}",
        s.dump()
    );
    for (_, ch) in &sent {
        assert!(
            ch.iter()
                .all(|&p| (1100..=1900).contains(&p) || p == u16::MAX),
            "override {ch:?}"
        );
    }
    // The daemon lived through it (no panic: it is still the same process, still running).
    let exited = s
        .daemon
        .as_mut()
        .map(|d| d.wait_exit(Duration::from_millis(10)));
    assert_eq!(exited, Some(None), "the daemon exited\n{}", s.dump());
    assert!(!s.daemon().log_contains("panic"), "{}", s.dump());

    // A valid goto afterwards is accepted (re-engaging if the fuzz tripped a failsafe) and flown.
    std::thread::sleep(Duration::from_secs(2));
    let verdict = s.operator.goto(&setpoint(0.0, 0.0, 2.0, 0.0));
    assert!(verdict.contains("accepted"), "{verdict}\n{}", s.dump());
    let reached = wait_until(Duration::from_secs(30), || {
        (plant_depth_m(&s) - 2.0).abs() < 0.2
    });
    assert!(
        reached,
        "goto after the fuzz not flown: {:.2} m\n{}",
        plant_depth_m(&s),
        s.dump()
    );
    let log = s.daemon().dump();
    let last = log
        .lines()
        .rev()
        .find(|l| l.contains("loop: step"))
        .unwrap_or("");
    eprintln!("daemon after the fuzz: {last}");
    cleanup(&dir);
}
