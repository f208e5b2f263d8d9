//! [`Connection`]: one MAVLink link (UDP, TCP or serial) with rovctl's framing rules, and [`Link`]: a
//! connection plus the reader task that fans received frames out to every subscriber.
//!
//! Framing rules, on top of the crate:
//! - MAVLink 2 on send, always. MAVLink 1 frames are accepted on receive only when
//!   [`ConnectOptions::accept_v1`] is set.
//! - The header is chosen per message ([`Ident`]), and each identity has its own sequence counter, so a
//!   receiver's loss statistics for (1, 191) are not disturbed by frames sent as (255, 191).
//! - Every receive is bounded by a timeout (the crate's async UDP `recv()` retries forever).
//! - With a signing key, outgoing frames are signed (when asked) and every signed incoming frame is
//!   verified here; [`Frame::auth`] says what was found. Which messages *require* a signature is the
//!   operator gate's decision ([`super::signing::OperatorGate`]), since autopilot telemetry is unsigned.
//! - Frames with 32-bit system ids or unknown incompatibility flags are dropped (MAVLink 2 spec).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::Duration;

use mavlink::{
    AsyncConnectable, AsyncConnection, AsyncMavConnection, ConnectionAddress, MAVLinkMessageRaw,
    MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message,
};
use tokio::sync::broadcast;
use tokio::time::Instant;

pub use super::signing::Auth;
use super::signing::{self, Signer, SigningSetup, Verifier, IFLAG_SIGNED};
use super::{Ident, LinkAddress, LinkError, MavMessage};

/// Frames a subscriber may fall behind before it loses the oldest (it is told how many).
const FANOUT_CAPACITY: usize = 1024;

/// How long the reader task waits per receive before checking whether anyone still listens.
const READER_POLL: Duration = Duration::from_millis(500);

/// Options for opening a connection.
#[derive(Clone, Debug)]
pub struct ConnectOptions {
    /// Also accept MAVLink 1 frames (some radios and old tools); rovctl always sends MAVLink 2.
    pub accept_v1: bool,
    /// Signing key and policy; `None` = no signing on this connection.
    pub signing: Option<SigningSetup>,
    /// Bound on one send (a TCP peer that stops reading must not stall the control loop).
    pub send_timeout: Duration,
    /// Bound on opening the connection (TCP connect, serial open).
    pub open_timeout: Duration,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        Self {
            accept_v1: false,
            signing: None,
            send_timeout: Duration::from_millis(500),
            open_timeout: Duration::from_secs(5),
        }
    }
}

/// One received frame: who sent it, what it says, and how it was authenticated.
#[derive(Clone, Debug)]
pub struct Frame {
    pub header: MavHeader,
    pub msg: MavMessage,
    pub version: MavlinkVersion,
    pub auth: Auth,
}

impl Frame {
    /// The sender's identity.
    pub fn source(&self) -> Ident {
        // recv() drops 32-bit system ids, so this conversion is exact.
        Ident::new(self.header.system_id as u8, self.header.component_id)
    }
}

/// Counters kept by a connection (all monotonic).
#[derive(Debug, Default)]
pub struct LinkStats {
    pub frames_received: AtomicU64,
    /// Frames lost, from sequence-number gaps per sender identity.
    pub frames_lost: AtomicU64,
    /// Frames with a valid CRC that could not be decoded (unknown enum value, …) or were dropped by
    /// the framing rules above.
    pub frames_dropped: AtomicU64,
    pub frames_sent: AtomicU64,
    /// Sends skipped because a `udpin` server has not heard from its peer yet.
    pub sends_without_peer: AtomicU64,
}

/// A snapshot of [`LinkStats`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkCounts {
    pub frames_received: u64,
    pub frames_lost: u64,
    pub frames_dropped: u64,
    pub frames_sent: u64,
    pub sends_without_peer: u64,
}

impl LinkStats {
    pub fn snapshot(&self) -> LinkCounts {
        LinkCounts {
            frames_received: self.frames_received.load(Ordering::Relaxed),
            frames_lost: self.frames_lost.load(Ordering::Relaxed),
            frames_dropped: self.frames_dropped.load(Ordering::Relaxed),
            frames_sent: self.frames_sent.load(Ordering::Relaxed),
            sends_without_peer: self.sends_without_peer.load(Ordering::Relaxed),
        }
    }
}

/// A MAVLink connection. `send` and `recv` take `&self`; share it with `Arc` (or use [`Link`]).
pub struct Connection {
    inner: AsyncConnection<MavMessage>,
    address: String,
    send_timeout: Duration,
    tx_sequence: Mutex<HashMap<Ident, u8>>,
    rx_sequence: Mutex<HashMap<Ident, u8>>,
    signer: Option<Signer>,
    verifier: Option<Mutex<Verifier>>,
    stats: LinkStats,
}

impl Connection {
    /// Open a link address.
    pub async fn open(address: &LinkAddress, options: &ConnectOptions) -> Result<Self, LinkError> {
        Self::open_config(
            address.to_connection_address(),
            address.to_string(),
            options,
        )
        .await
    }

    /// Open a crate-level address (for example a `UdpConfig::from_socket` on a port the caller bound
    /// itself). `label` names the link in errors and logs.
    pub async fn open_config(
        config: ConnectionAddress,
        label: String,
        options: &ConnectOptions,
    ) -> Result<Self, LinkError> {
        let opened =
            tokio::time::timeout(options.open_timeout, config.connect_async::<MavMessage>())
                .await
                .map_err(|_| LinkError::Io {
                    address: label.clone(),
                    source: std::io::Error::new(
                        std::io::ErrorKind::TimedOut,
                        format!(
                            "could not open within {:.1} s",
                            options.open_timeout.as_secs_f64()
                        ),
                    ),
                })?
                .map_err(|source| LinkError::Io {
                    address: label.clone(),
                    source,
                })?;
        let mut inner = opened;
        inner.set_protocol_version(MavlinkVersion::V2);
        inner.set_allow_recv_any_version(options.accept_v1);
        let (signer, verifier) = match &options.signing {
            Some(setup) => (
                setup
                    .sign_outgoing
                    .then(|| Signer::new(setup.key.clone(), setup.link_id)),
                Some(Mutex::new(Verifier::new(setup.key.clone()))),
            ),
            None => (None, None),
        };
        Ok(Self {
            inner,
            address: label,
            send_timeout: options.send_timeout,
            tx_sequence: Mutex::new(HashMap::new()),
            rx_sequence: Mutex::new(HashMap::new()),
            signer,
            verifier,
            stats: LinkStats::default(),
        })
    }

    /// The address this connection was opened with.
    pub fn address(&self) -> &str {
        &self.address
    }

    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// Whether incoming signatures are checked (a key is configured).
    pub fn verifies_signatures(&self) -> bool {
        self.verifier.is_some()
    }

    /// Send one message as `from`. Returns the bytes written; 0 when a `udpin` server has no peer yet.
    pub async fn send(&self, from: Ident, msg: &MavMessage) -> Result<usize, LinkError> {
        let raw = self.frame(from, msg);
        let sent = tokio::time::timeout(
            self.send_timeout,
            self.inner.send_raw(&MAVLinkMessageRaw::V2(raw)),
        )
        .await
        .map_err(|_| LinkError::SendTimeout {
            address: self.address.clone(),
            message: msg.message_name(),
            timeout_s: self.send_timeout.as_secs_f64(),
        })?
        .map_err(|e| LinkError::Io {
            address: self.address.clone(),
            source: std::io::Error::other(e.to_string()),
        })?;
        if sent == 0 {
            self.stats
                .sends_without_peer
                .fetch_add(1, Ordering::Relaxed);
        } else {
            self.stats.frames_sent.fetch_add(1, Ordering::Relaxed);
        }
        Ok(sent)
    }

    /// Serialize (and sign, if configured) one MAVLink 2 frame with the next sequence number of `from`.
    fn frame(&self, from: Ident, msg: &MavMessage) -> MAVLinkV2MessageRaw {
        let header = MavHeader {
            system_id: from.system_id.into(),
            component_id: from.component_id,
            sequence: self.next_sequence(from),
        };
        let mut raw = MAVLinkV2MessageRaw::new();
        match &self.signer {
            Some(signer) => {
                raw.serialize_message_for_signing(header, msg);
                signer.sign(&mut raw);
            }
            None => raw.serialize_message(header, msg),
        }
        raw
    }

    fn next_sequence(&self, from: Ident) -> u8 {
        let mut map = self
            .tx_sequence
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let seq = map.entry(from).or_insert(0);
        let now = *seq;
        *seq = seq.wrapping_add(1);
        now
    }

    /// Receive the next frame, or `Ok(None)` when `timeout` passes first. Undecodable frames are
    /// counted and skipped. An error means the transport failed (TCP closed, serial gone).
    pub async fn recv(&self, timeout: Duration) -> Result<Option<Frame>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            let raw = match tokio::time::timeout_at(deadline, self.inner.recv_raw()).await {
                Err(_) => return Ok(None),
                Ok(Err(e)) => {
                    return Err(LinkError::Closed {
                        address: self.address.clone(),
                        reason: e.to_string(),
                    })
                }
                Ok(Ok(raw)) => raw,
            };
            match self.decode(&raw) {
                Some(frame) => {
                    self.stats.frames_received.fetch_add(1, Ordering::Relaxed);
                    self.count_loss(frame.source(), frame.header.sequence);
                    return Ok(Some(frame));
                }
                None => {
                    self.stats.frames_dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    fn decode(&self, raw: &MAVLinkMessageRaw) -> Option<Frame> {
        match raw {
            MAVLinkMessageRaw::V1(v1) => {
                let msg =
                    MavMessage::parse(MavlinkVersion::V1, v1.message_id().into(), v1.payload())
                        .ok()?;
                Some(Frame {
                    header: MavHeader {
                        system_id: v1.system_id().into(),
                        component_id: v1.component_id(),
                        sequence: v1.sequence(),
                    },
                    msg,
                    version: MavlinkVersion::V1,
                    auth: Auth::Unsigned,
                })
            }
            MAVLinkMessageRaw::V2(v2) => {
                let flags = v2.incompatibility_flags();
                // Only the signed flag is understood; 32-bit system ids (0x02) and unknown flags are dropped.
                if flags & !IFLAG_SIGNED != 0 {
                    return None;
                }
                let msg =
                    MavMessage::parse(MavlinkVersion::V2, v2.message_id(), v2.payload()).ok()?;
                let auth = self.authenticate(v2);
                Some(Frame {
                    header: MavHeader {
                        system_id: v2.system_id(),
                        component_id: v2.component_id(),
                        sequence: v2.sequence(),
                    },
                    msg,
                    version: MavlinkVersion::V2,
                    auth,
                })
            }
        }
    }

    fn authenticate(&self, raw: &MAVLinkV2MessageRaw) -> Auth {
        let signed = raw.incompatibility_flags() & IFLAG_SIGNED != 0;
        match &self.verifier {
            Some(verifier) => verifier
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .verify(raw, signing::timestamp_now()),
            None if signed => Auth::Unchecked,
            None => Auth::Unsigned,
        }
    }

    fn count_loss(&self, source: Ident, sequence: u8) {
        let mut map = self
            .rx_sequence
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(last) = map.insert(source, sequence) {
            let gap = sequence.wrapping_sub(last.wrapping_add(1));
            // A gap of more than half the sequence space is a restart or reordering, not loss.
            if gap < 128 {
                self.stats
                    .frames_lost
                    .fetch_add(u64::from(gap), Ordering::Relaxed);
            }
        }
    }
}

/// A connection with a reader task: every received frame is delivered to every [`Subscription`].
///
/// Dropping the `Link` stops the reader. When the transport fails, subscribers get
/// [`LinkError::Closed`] with the reason.
pub struct Link {
    conn: Arc<Connection>,
    fanout: Weak<broadcast::Sender<Frame>>,
    closed_reason: Arc<Mutex<Option<String>>>,
    reader: tokio::task::JoinHandle<()>,
}

impl Link {
    /// Start the reader task (call inside a tokio runtime).
    pub fn spawn(conn: Connection) -> Self {
        let conn = Arc::new(conn);
        let (tx, _) = broadcast::channel(FANOUT_CAPACITY);
        let tx = Arc::new(tx);
        let fanout = Arc::downgrade(&tx);
        let closed_reason = Arc::new(Mutex::new(None));
        let reader = tokio::spawn(read_loop(conn.clone(), tx, closed_reason.clone()));
        Self {
            conn,
            fanout,
            closed_reason,
            reader,
        }
    }

    /// Open an address and start its reader.
    pub async fn open(address: &LinkAddress, options: &ConnectOptions) -> Result<Self, LinkError> {
        Ok(Self::spawn(Connection::open(address, options).await?))
    }

    /// A new subscription; it sees frames received from now on.
    pub fn subscribe(&self) -> Subscription {
        let rx = match self.fanout.upgrade() {
            Some(tx) => tx.subscribe(),
            None => broadcast::channel(1).1,
        };
        Subscription {
            rx,
            address: self.conn.address().to_string(),
            closed_reason: self.closed_reason.clone(),
            missed: 0,
        }
    }

    /// Send one message as `from` (see [`Connection::send`]).
    pub async fn send(&self, from: Ident, msg: &MavMessage) -> Result<usize, LinkError> {
        self.conn.send(from, msg).await
    }

    pub fn connection(&self) -> &Arc<Connection> {
        &self.conn
    }

    pub fn address(&self) -> &str {
        self.conn.address()
    }

    /// Whether the reader has stopped (transport failure).
    pub fn is_closed(&self) -> bool {
        self.reader.is_finished()
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

async fn read_loop(
    conn: Arc<Connection>,
    tx: Arc<broadcast::Sender<Frame>>,
    closed_reason: Arc<Mutex<Option<String>>>,
) {
    loop {
        match conn.recv(READER_POLL).await {
            Ok(Some(frame)) => {
                // No subscriber is not an error: frames are simply not needed right now.
                let _ = tx.send(frame);
            }
            Ok(None) => {}
            Err(e) => {
                tracing::warn!("{e}");
                *closed_reason
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(e.to_string());
                return;
            }
        }
    }
}

/// A receiver of every frame the link reads.
pub struct Subscription {
    rx: broadcast::Receiver<Frame>,
    address: String,
    closed_reason: Arc<Mutex<Option<String>>>,
    missed: u64,
}

impl Subscription {
    /// The next frame, or `Ok(None)` after `timeout`. Frames this subscriber fell too far behind
    /// on are skipped and counted in [`Subscription::missed`].
    pub async fn next(&mut self, timeout: Duration) -> Result<Option<Frame>, LinkError> {
        self.next_before(Instant::now() + timeout).await
    }

    /// The next frame, or `Ok(None)` at `deadline`.
    pub async fn next_before(&mut self, deadline: Instant) -> Result<Option<Frame>, LinkError> {
        loop {
            match tokio::time::timeout_at(deadline, self.rx.recv()).await {
                Err(_) => return Ok(None),
                Ok(Ok(frame)) => return Ok(Some(frame)),
                Ok(Err(broadcast::error::RecvError::Lagged(n))) => self.missed += n,
                Ok(Err(broadcast::error::RecvError::Closed)) => return Err(self.closed()),
            }
        }
    }

    /// A frame already received, without waiting (`Ok(None)` when there is none).
    pub fn try_next(&mut self) -> Result<Option<Frame>, LinkError> {
        loop {
            match self.rx.try_recv() {
                Ok(frame) => return Ok(Some(frame)),
                Err(broadcast::error::TryRecvError::Empty) => return Ok(None),
                Err(broadcast::error::TryRecvError::Lagged(n)) => self.missed += n,
                Err(broadcast::error::TryRecvError::Closed) => return Err(self.closed()),
            }
        }
    }

    /// Wait until `pick` returns `Some` for a frame, or `Ok(None)` at `deadline`.
    pub async fn wait_for<T>(
        &mut self,
        deadline: Instant,
        mut pick: impl FnMut(&Frame) -> Option<T>,
    ) -> Result<Option<T>, LinkError> {
        while let Some(frame) = self.next_before(deadline).await? {
            if let Some(found) = pick(&frame) {
                return Ok(Some(found));
            }
        }
        Ok(None)
    }

    /// Frames skipped because this subscriber fell behind.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    fn closed(&self) -> LinkError {
        let reason = self
            .closed_reason
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
            .unwrap_or_else(|| "reader stopped".to_string());
        LinkError::Closed {
            address: self.address.clone(),
            reason,
        }
    }
}
