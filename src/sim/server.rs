//! The real-time server: one task owns the [`Sim`], steps it so simulated time follows the wall clock
//! × `speed`, and moves frames between it and the socket.
//!
//! - UDP (`udpin:`): one socket we manage. A peer is any address a valid frame came from; every frame
//!   goes to every peer heard from within `peer_timeout` (like ArduPilot's and MAVProxy's UDP servers),
//!   so several clients can share the plant. Nothing is sent before the first peer speaks.
//! - TCP (`tcpin:`): every accepted client gets every frame (the frames of one wake-up in one write); a
//!   reader task per client forwards what it sends. A client that falls behind loses frames rather than
//!   slowing the plant.
//!
//! The tick is short (2 ms) so a 50 Hz stream and the 250 ms deadman hold are resolved to a few
//! milliseconds; each tick runs as many physics steps as simulated time is behind. If the host stalls
//! for more than `MAX_LAG`, the plant skips ahead instead of racing to catch up (and says so).

use super::{wire, Sim};
use crate::config::sim::Listen;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::AsyncMavlinkReader;
use mavlink::MavHeader;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{broadcast, mpsc};

/// Wall-clock period of the stepping loop.
const TICK: Duration = Duration::from_millis(2);
/// Largest simulated lag made up in one go (µs of simulated time).
const MAX_LAG_US: u64 = 500_000;
/// Largest UDP datagram read.
const DATAGRAM_MAX: usize = 65_536;
/// Writes (each the frames of one wake-up of the loop) buffered per TCP client before it starts
/// losing them.
const TCP_BACKLOG: usize = 4096;

/// How the server runs the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServerOptions {
    /// Simulated seconds per wall-clock second.
    pub speed: f64,
    /// A UDP peer silent this long stops receiving.
    pub peer_timeout: Duration,
}

enum Transport {
    Udp(UdpSocket),
    Tcp(TcpListener),
}

/// A bound server, ready to run.
pub struct Server {
    transport: Transport,
    sim: Sim,
    options: ServerOptions,
}

impl Server {
    /// Binds `listen` (port 0 = an ephemeral port; see [`Server::local_addr`]).
    pub async fn bind(listen: Listen, sim: Sim, options: ServerOptions) -> io::Result<Self> {
        let transport = match listen {
            Listen::Udp(a) => Transport::Udp(UdpSocket::bind(a).await?),
            Listen::Tcp(a) => Transport::Tcp(TcpListener::bind(a).await?),
        };
        Ok(Server {
            transport,
            sim,
            options,
        })
    }

    /// The address actually bound.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        match &self.transport {
            Transport::Udp(s) => s.local_addr(),
            Transport::Tcp(l) => l.local_addr(),
        }
    }

    /// The address in `udpin:`/`tcpin:` form.
    pub fn listen(&self) -> io::Result<Listen> {
        let a = self.local_addr()?;
        Ok(match self.transport {
            Transport::Udp(_) => Listen::Udp(a),
            Transport::Tcp(_) => Listen::Tcp(a),
        })
    }

    /// Runs until `shutdown` completes; returns the plant as it was then.
    pub async fn run(self, shutdown: impl Future<Output = ()>) -> io::Result<Sim> {
        let Server {
            transport,
            sim,
            options,
        } = self;
        match transport {
            Transport::Udp(socket) => run_udp(socket, sim, options, shutdown).await,
            Transport::Tcp(listener) => run_tcp(listener, sim, options, shutdown).await,
        }
    }
}

/// Keeps simulated time in step with the wall clock.
struct Pacer {
    start: Instant,
    sim_start_us: u64,
    speed: f64,
}

impl Pacer {
    fn new(sim: &Sim, speed: f64) -> Self {
        Pacer {
            start: Instant::now(),
            sim_start_us: sim.now_us(),
            speed,
        }
    }

    /// Steps `sim` up to the present.
    fn catch_up(&mut self, sim: &mut Sim) {
        let elapsed_us = self.start.elapsed().as_secs_f64() * 1e6 * self.speed;
        let target_us = self.sim_start_us + elapsed_us as u64;
        if target_us > sim.now_us() + MAX_LAG_US {
            tracing::warn!(
                "plant is {:.0} ms behind the wall clock: skipping ahead",
                (target_us - sim.now_us()) as f64 / 1000.0
            );
            self.start = Instant::now();
            self.sim_start_us = sim.now_us();
            return;
        }
        while sim.now_us() + sim.dt_us() <= target_us {
            sim.step();
        }
    }
}

fn tick_interval() -> tokio::time::Interval {
    let mut i = tokio::time::interval(TICK);
    i.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    i
}

/// Feeds every message in `bytes` to `sim`.
fn deliver(sim: &mut Sim, bytes: &[u8]) -> bool {
    let mut any = false;
    wire::decode(bytes, |header: MavHeader, msg: MavMessage| {
        any = true;
        sim.handle(&header, &msg);
    });
    any
}

async fn run_udp(
    socket: UdpSocket,
    mut sim: Sim,
    options: ServerOptions,
    shutdown: impl Future<Output = ()>,
) -> io::Result<Sim> {
    tokio::pin!(shutdown);
    let mut peers: Vec<(SocketAddr, Instant)> = Vec::new();
    let mut rx = vec![0u8; DATAGRAM_MAX];
    let mut tx: Vec<u8> = Vec::with_capacity(512);
    let mut ticks = tick_interval();
    let mut pacer = Pacer::new(&sim, options.speed);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = ticks.tick() => pacer.catch_up(&mut sim),
            r = socket.recv_from(&mut rx) => match r {
                Ok((n, from)) => {
                    pacer.catch_up(&mut sim);
                    if deliver(&mut sim, &rx[..n]) {
                        note_peer(&mut peers, from);
                    }
                }
                // ICMP port-unreachable from a departed peer shows up here on Linux: not fatal.
                Err(e) => tracing::debug!("udp recv: {e}"),
            },
        }
        peers.retain(|(_, seen)| seen.elapsed() < options.peer_timeout);
        for frame in sim.outbox().drain() {
            tx.clear();
            wire::encode(&frame, &mut tx);
            for (peer, _) in &peers {
                // A full socket buffer drops the datagram, as UDP would anyway.
                let _ = socket.try_send_to(&tx, *peer);
            }
        }
    }
    Ok(sim)
}

fn note_peer(peers: &mut Vec<(SocketAddr, Instant)>, from: SocketAddr) {
    let now = Instant::now();
    match peers.iter_mut().find(|(a, _)| *a == from) {
        Some(p) => p.1 = now,
        None => {
            tracing::info!("peer {from} connected");
            peers.push((from, now));
        }
    }
}

async fn run_tcp(
    listener: TcpListener,
    mut sim: Sim,
    options: ServerOptions,
    shutdown: impl Future<Output = ()>,
) -> io::Result<Sim> {
    tokio::pin!(shutdown);
    let (to_clients, _) = broadcast::channel::<Arc<[u8]>>(TCP_BACKLOG);
    let (from_clients_tx, mut from_clients) = mpsc::channel::<(MavHeader, MavMessage)>(1024);
    let mut tx: Vec<u8> = Vec::with_capacity(512);
    let mut ticks = tick_interval();
    let mut pacer = Pacer::new(&sim, options.speed);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = ticks.tick() => pacer.catch_up(&mut sim),
            accepted = listener.accept() => match accepted {
                Ok((stream, from)) => {
                    tracing::info!("client {from} connected");
                    spawn_client(stream, to_clients.subscribe(), from_clients_tx.clone());
                }
                Err(e) => tracing::warn!("tcp accept: {e}"),
            },
            Some((header, msg)) = from_clients.recv() => {
                pacer.catch_up(&mut sim);
                sim.handle(&header, &msg);
            }
        }
        // TCP is a byte stream: everything due now goes out as one buffer, one allocation per wake-up
        // rather than one per frame.
        tx.clear();
        for frame in sim.outbox().drain() {
            wire::encode(&frame, &mut tx);
        }
        if !tx.is_empty() {
            // No receivers (no client yet) is not an error.
            let _ = to_clients.send(Arc::from(tx.as_slice()));
        }
    }
    Ok(sim)
}

/// One TCP client: a writer task for what we send and a reader task that parses what it sends.
fn spawn_client(
    stream: TcpStream,
    mut frames: broadcast::Receiver<Arc<[u8]>>,
    inbound: mpsc::Sender<(MavHeader, MavMessage)>,
) {
    let (read, mut write) = stream.into_split();
    tokio::spawn(async move {
        loop {
            match frames.recv().await {
                Ok(bytes) => {
                    if write.write_all(&bytes).await.is_err() {
                        break;
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!("tcp client too slow: {n} writes of frames dropped");
                }
                Err(broadcast::error::RecvError::Closed) => break,
            }
        }
    });
    tokio::spawn(async move {
        let mut reader = AsyncMavlinkReader::new(read);
        loop {
            match reader.read_any_message::<MavMessage>().await {
                Ok(frame) => {
                    if inbound.send(frame).await.is_err() {
                        return;
                    }
                }
                Err(MessageReadError::Parse(_)) => continue,
                Err(MessageReadError::Io(_)) => return,
            }
        }
    });
}
