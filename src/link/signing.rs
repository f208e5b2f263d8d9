//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>), verified here rather
//! than inside the crate's `recv()`, because `recv()` drops bad frames silently and hides whether a good
//! one was signed. rovctl must *count* refusals and must accept unsigned telemetry from the autopilot on
//! the same link as signed operator commands (BlueOS routes everything through one ArduPilot channel).
//!
//! A signed frame carries a 13-byte trailer: link id (1 byte), timestamp (6 bytes, 10 µs units since
//! 2015-01-01 00:00 UTC) and the first 6 bytes of SHA-256(key ‖ header ‖ payload ‖ CRC ‖ link id ‖
//! timestamp). The crate computes that hash (`calculate_signature`); this module holds the key, stamps
//! outgoing frames with a strictly increasing timestamp and applies the acceptance rules to incoming ones:
//!
//! 1. the signature must match the key, else [`Auth::BadSignature`];
//! 2. the timestamp must be greater than the last accepted one of the same stream
//!    (link id, system id, component id), else [`Auth::Replayed`];
//! 3. a stream not seen before must not be more than one minute older than the newest timestamp seen
//!    or the local clock, else [`Auth::Replayed`] (the spec's rule against replaying a recorded stream).
//!
//! # Key file
//! 32 bytes, given either as 64 hexadecimal digits (surrounding whitespace and a trailing newline are
//! ignored; this is what `rovctl` documents and what `xxd -p -c 32` prints) or as exactly 32 raw bytes.
//! MAVProxy's `signing setup PASSPHRASE` uses SHA-256(PASSPHRASE) as the key; write that digest as hex
//! (`printf %s PASSPHRASE | sha256sum | cut -c1-64`) to share a key with MAVProxy or pymavlink.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::SystemTime;

use mavlink::MAVLinkV2MessageRaw;

use super::LinkError;

/// MAVLink 2 incompatibility flag: the frame carries a signature.
pub const IFLAG_SIGNED: u8 = 0x01;

/// Seconds from the Unix epoch to the signing epoch, 2015-01-01 00:00:00 UTC.
const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;

/// One minute in signing-timestamp units (10 µs).
const ONE_MINUTE_TICKS: u64 = 60 * 100_000;

/// The largest value a 48-bit timestamp can hold.
const TIMESTAMP_MASK: u64 = (1 << 48) - 1;

/// A 32-byte MAVLink signing key. `Debug` does not print it.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl SigningKey {
    pub const fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// Read a key file (64 hex digits, or 32 raw bytes; see the module doc).
    pub fn from_file(path: &Path) -> Result<Self, LinkError> {
        let bytes = std::fs::read(path).map_err(|e| LinkError::Key {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::parse(&bytes).map_err(|reason| LinkError::Key {
            path: path.display().to_string(),
            reason,
        })
    }

    /// Parse key-file contents.
    pub fn parse(contents: &[u8]) -> Result<Self, String> {
        if let Ok(text) = std::str::from_utf8(contents) {
            let hex = text.trim();
            if hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()) {
                let mut key = [0u8; 32];
                for (k, pair) in key.iter_mut().zip(hex.as_bytes().chunks(2)) {
                    *k = (hex_digit(pair[0]) << 4) | hex_digit(pair[1]);
                }
                return Ok(Self(key));
            }
        }
        if contents.len() == 32 {
            let mut key = [0u8; 32];
            key.copy_from_slice(contents);
            return Ok(Self(key));
        }
        Err(format!(
            "expected 64 hexadecimal digits or exactly 32 raw bytes, found {} bytes",
            contents.len()
        ))
    }
}

impl fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("SigningKey(<redacted>)")
    }
}

fn hex_digit(b: u8) -> u8 {
    match b {
        b'0'..=b'9' => b - b'0',
        b'a'..=b'f' => b - b'a' + 10,
        _ => b - b'A' + 10,
    }
}

/// Signing on one connection: the key, our link id, and whether we sign what we send.
#[derive(Clone, Debug)]
pub struct SigningSetup {
    pub key: SigningKey,
    /// Link id written into our signatures (one per physical link of the sender).
    pub link_id: u8,
    /// Sign outgoing frames (operator tools: yes; the daemon's replies: yes when a key is set).
    pub sign_outgoing: bool,
}

/// The authentication state of a received frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Auth {
    /// No signature (or a MAVLink 1 frame, which cannot carry one).
    Unsigned,
    /// Signed with our key, fresh timestamp.
    Verified,
    /// Signed, but not with our key (or corrupted).
    BadSignature,
    /// Correct signature, but the timestamp does not advance its stream (or a new stream more than a
    /// minute in the past): a replay.
    Replayed,
    /// Signed, but this connection has no key to check it with.
    Unchecked,
}

/// The current signing timestamp from the system clock (10 µs units since 2015-01-01).
pub fn timestamp_now() -> u64 {
    let since_unix_us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_micros())
        .unwrap_or(0);
    let since_epoch_us = since_unix_us.saturating_sub(u128::from(SIGNING_EPOCH_UNIX_S) * 1_000_000);
    ((since_epoch_us / 10) as u64) & TIMESTAMP_MASK
}

/// Stamps and signs outgoing frames. Timestamps strictly increase even when the clock stands still
/// or steps back.
#[derive(Debug)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    last_timestamp: AtomicU64,
}

impl Signer {
    pub fn new(key: SigningKey, link_id: u8) -> Self {
        Self {
            key,
            link_id,
            last_timestamp: AtomicU64::new(0),
        }
    }

    /// The next timestamp: max(clock, last + 1).
    fn next_timestamp(&self) -> u64 {
        let now = timestamp_now();
        let previous = self
            .last_timestamp
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |last| {
                Some(now.max(last + 1))
            })
            .unwrap_or(0);
        now.max(previous + 1)
    }

    /// Sign a frame serialized with the signed flag set (`serialize_message_for_signing`).
    pub fn sign(&self, raw: &mut MAVLinkV2MessageRaw) {
        let timestamp = self.next_timestamp();
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&timestamp.to_le_bytes()[..6]);
        *raw.signature_link_id_mut() = self.link_id;
        let mut signature = [0u8; 6];
        raw.calculate_signature(self.key.as_bytes(), &mut signature);
        raw.signature_value_mut().copy_from_slice(&signature);
    }
}

/// Checks incoming signatures and keeps the per-stream timestamps (see the module doc for the rules).
#[derive(Debug)]
pub struct Verifier {
    key: SigningKey,
    /// Last accepted timestamp per (link id, system id, component id).
    streams: HashMap<(u8, u8, u8), u64>,
    /// Newest timestamp accepted on any stream.
    newest: u64,
}

impl Verifier {
    pub fn new(key: SigningKey) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            newest: 0,
        }
    }

    /// Classify a MAVLink 2 frame; `now` is the local signing clock ([`timestamp_now`]).
    /// Only [`Auth::Verified`] updates the stream state.
    pub fn verify(&mut self, raw: &MAVLinkV2MessageRaw, now: u64) -> Auth {
        if raw.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return Auth::Unsigned;
        }
        let mut expected = [0u8; 6];
        raw.calculate_signature(self.key.as_bytes(), &mut expected);
        if expected != raw.signature_value() {
            return Auth::BadSignature;
        }
        let timestamp = raw.signature_timestamp();
        let stream = (
            raw.signature_link_id(),
            raw.system_id() as u8,
            raw.component_id(),
        );
        let fresh = match self.streams.get(&stream) {
            Some(&last) => timestamp > last,
            None => timestamp + ONE_MINUTE_TICKS >= self.newest.max(now),
        };
        if !fresh {
            return Auth::Replayed;
        }
        self.streams.insert(stream, timestamp);
        self.newest = self.newest.max(timestamp);
        Auth::Verified
    }
}

/// Counters of operator frames by authentication outcome.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AuthCounters {
    pub accepted: u64,
    pub unsigned: u64,
    pub bad_signature: u64,
    pub replayed: u64,
}

/// Why an operator frame was refused by the signing gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AuthRefusal {
    #[error("unsigned (a signing key is configured: every setpoint and command must be signed)")]
    Unsigned,
    #[error("bad signature (not signed with the configured key)")]
    BadSignature,
    #[error("replayed (signature timestamp does not advance)")]
    Replayed,
    #[error("signed, but no key on this connection to verify it")]
    Unchecked,
}

/// The operator-path gate: with signing required, only [`Auth::Verified`] frames pass; every other
/// outcome is refused and counted. Without a key every frame passes (and is counted as accepted).
#[derive(Clone, Debug)]
pub struct OperatorGate {
    signing_required: bool,
    counters: AuthCounters,
}

impl OperatorGate {
    pub fn new(signing_required: bool) -> Self {
        Self {
            signing_required,
            counters: AuthCounters::default(),
        }
    }

    pub fn signing_required(&self) -> bool {
        self.signing_required
    }

    /// Admit or refuse one operator frame, counting the outcome.
    pub fn admit(&mut self, auth: Auth) -> Result<(), AuthRefusal> {
        let verdict = match (self.signing_required, auth) {
            (false, _) | (true, Auth::Verified) => Ok(()),
            (true, Auth::Unsigned) => Err(AuthRefusal::Unsigned),
            (true, Auth::BadSignature) => Err(AuthRefusal::BadSignature),
            (true, Auth::Replayed) => Err(AuthRefusal::Replayed),
            (true, Auth::Unchecked) => Err(AuthRefusal::Unchecked),
        };
        match verdict {
            Ok(()) => self.counters.accepted += 1,
            Err(AuthRefusal::Unsigned) => self.counters.unsigned += 1,
            Err(AuthRefusal::BadSignature | AuthRefusal::Unchecked) => {
                self.counters.bad_signature += 1
            }
            Err(AuthRefusal::Replayed) => self.counters.replayed += 1,
        }
        verdict
    }

    pub fn counters(&self) -> AuthCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::status::{heartbeat, DaemonState};
    use mavlink::MavHeader;

    fn key(b: u8) -> SigningKey {
        SigningKey::from_bytes([b; 32])
    }

    fn signed_ping(signer: &Signer, sys: u8) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id: sys.into(),
            component_id: 190,
            sequence: 0,
        };
        raw.serialize_message_for_signing(header, &heartbeat(DaemonState::Idle));
        signer.sign(&mut raw);
        raw
    }

    #[test]
    fn key_file_forms() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF\n";
        let k = SigningKey::parse(hex.as_bytes()).unwrap();
        assert_eq!(k.as_bytes()[1], 0x11);
        assert_eq!(k.as_bytes()[31], 0xff);
        let raw = [7u8; 32];
        assert_eq!(SigningKey::parse(&raw).unwrap().as_bytes(), &raw);
        let e = SigningKey::parse(b"abc").unwrap_err();
        assert!(e.contains("64 hexadecimal digits"), "{e}");
        assert_eq!(format!("{k:?}"), "SigningKey(<redacted>)");
    }

    #[test]
    fn signing_epoch_is_2015() {
        // 2015-01-01 is 45 years (11 of them leap) after 1970.
        assert_eq!(SIGNING_EPOCH_UNIX_S, (45 * 365 + 11) * 86_400);
    }

    #[test]
    fn verify_rules() {
        let signer = Signer::new(key(1), 3);
        let mut v = Verifier::new(key(1));
        let now = timestamp_now();
        let a = signed_ping(&signer, 255);
        let b = signed_ping(&signer, 255);
        assert!(b.signature_timestamp() > a.signature_timestamp());
        assert_eq!(v.verify(&a, now), Auth::Verified);
        assert_eq!(v.verify(&a, now), Auth::Replayed);
        assert_eq!(v.verify(&b, now), Auth::Verified);
        assert_eq!(v.verify(&a, now), Auth::Replayed);

        let mut wrong = Verifier::new(key(2));
        assert_eq!(wrong.verify(&a, now), Auth::BadSignature);

        let mut tampered = a;
        tampered.signature_value_mut()[0] ^= 0x01;
        assert_eq!(
            Verifier::new(key(1)).verify(&tampered, now),
            Auth::BadSignature
        );

        let mut unsigned = MAVLinkV2MessageRaw::new();
        unsigned.serialize_message(MavHeader::default(), &heartbeat(DaemonState::Idle));
        assert_eq!(v.verify(&unsigned, now), Auth::Unsigned);
    }

    #[test]
    fn new_stream_older_than_a_minute_is_a_replay() {
        let signer = Signer::new(key(1), 0);
        let raw = signed_ping(&signer, 200);
        let then = raw.signature_timestamp();
        let mut v = Verifier::new(key(1));
        assert_eq!(v.verify(&raw, then + ONE_MINUTE_TICKS + 1), Auth::Replayed);
        assert_eq!(v.verify(&raw, then + ONE_MINUTE_TICKS), Auth::Verified);
    }

    #[test]
    fn gate_counts() {
        let mut g = OperatorGate::new(true);
        assert!(g.admit(Auth::Verified).is_ok());
        assert_eq!(g.admit(Auth::Unsigned), Err(AuthRefusal::Unsigned));
        assert_eq!(g.admit(Auth::BadSignature), Err(AuthRefusal::BadSignature));
        assert_eq!(g.admit(Auth::Replayed), Err(AuthRefusal::Replayed));
        assert_eq!(
            g.counters(),
            AuthCounters {
                accepted: 1,
                unsigned: 1,
                bad_signature: 1,
                replayed: 1
            }
        );
        let mut open = OperatorGate::new(false);
        assert!(open.admit(Auth::Unsigned).is_ok());
    }
}
