//! `link`: rovctl's MAVLink layer (tokio + the `mavlink` crate, ardupilotmega dialect, MAVLink 2).
//!
//! ```text
//!  address ──► Connection (framing, per-identity sequence numbers, signing) ──► Link (reader task, fan-out)
//!                                                                                  │
//!        ┌──────────────────────────────┬──────────────────────────────┬───────────┴──────────┐
//!   ArduSubSession                 telemetry::decode             operator::decode         ParamTable
//!   (heartbeat wait, params,       (ATTITUDE, SCALED_PRESSURE2,  (SET_POSITION_TARGET_*,  (rovctl's own
//!    GCS sysid, stream rates,       LOCAL_POSITION_NED, DVL, …    COMMAND_LONG → request,  tunables as
//!    RC_CHANNELS_OVERRIDE)          → checked plain structs)      envelope, replies)       component 191)
//! ```
//!
//! The layer knows nothing about the vehicle model or the controllers: it turns bytes into checked,
//! typed values and typed values back into frames. Policy (what to do with a stale measurement, when to
//! engage, which refusal to send) belongs to `daemon`.
//!
//! Identity: rovctl speaks as MAV_COMP_ID_ONBOARD_COMPUTER (191) of the vehicle's system (default 1) for
//! heartbeats and status, and as (GCS system id, 191) for RC_CHANNELS_OVERRIDE, because ArduSub accepts
//! overrides only from the system id in MAV_GCS_SYSID (SYSID_MYGCS on older firmware). The header is
//! chosen per message, so one connection carries both.

pub mod address;
pub mod ardusub;
pub mod client;
pub mod connection;
pub mod operator;
pub mod params;
pub mod signing;
pub mod status;
pub mod telemetry;

pub use address::LinkAddress;
pub use ardusub::{
    ArduSubSession, ChannelMap, OutputCheck, OutputMonitor, SessionSettings, MISMATCH_WINDOW_MAX,
};
pub use connection::{Auth, ConnectOptions, Connection, Frame, Link, LinkStats, Subscription};
pub use operator::{Envelope, OperatorRequest, Refusal};
pub use signing::{SigningKey, SigningSetup};

/// The `mavlink` dialect rovctl speaks.
pub use mavlink::dialects::ardupilotmega as dialect;
pub use mavlink::dialects::ardupilotmega::MavMessage;

/// MAV_COMP_ID_ONBOARD_COMPUTER: rovctl's component id on every message it sends.
pub const COMPONENT_ID: u8 = 191;

/// MAV_COMP_ID_AUTOPILOT1: the component id of ArduSub itself.
pub const AUTOPILOT_COMPONENT_ID: u8 = 1;

/// A MAVLink identity: (system id, component id). rovctl uses 8-bit system ids only; frames with a
/// 32-bit system id are dropped on receive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Ident {
    pub system_id: u8,
    pub component_id: u8,
}

impl Ident {
    pub const fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
        }
    }
}

impl std::fmt::Display for Ident {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {})", self.system_id, self.component_id)
    }
}

/// Everything that can go wrong in the link layer. Each variant names what failed and, where the
/// operator can fix it, how.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(
        "link address '{address}': {reason}; accepted forms: {}",
        address::ACCEPTED_FORMS
    )]
    Address { address: String, reason: String },
    #[error("link {address}: {source}")]
    Io {
        address: String,
        #[source]
        source: std::io::Error,
    },
    #[error("link {address}: closed ({reason})")]
    Closed { address: String, reason: String },
    #[error("link {address}: sending {message} timed out after {timeout_s:.1} s")]
    SendTimeout {
        address: String,
        message: &'static str,
        timeout_s: f64,
    },
    #[error(
        "link {address}: no ArduSub heartbeat (MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA{wanted}) \
         within {timeout_s:.1} s; {seen}"
    )]
    NoHeartbeat {
        address: String,
        wanted: String,
        timeout_s: f64,
        seen: String,
    },
    #[error("parameter {name}: {reason}")]
    Param { name: String, reason: String },
    #[error("{command}: {reason}")]
    Command { command: String, reason: String },
    #[error("signing key {path}: {reason}")]
    Key { path: String, reason: String },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
}

impl LinkError {
    pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }
}
