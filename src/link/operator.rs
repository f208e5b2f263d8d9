//! The operator protocol: what a ground station (or `rovctl goto/hold/release`) may ask of rovctl,
//! decoded from MAVLink into [`OperatorRequest`], plus the envelope check and the replies.
//!
//! Only messages addressed to rovctl's component (target_system = the vehicle, target_component = 191)
//! are operator messages; anything addressed to ArduSub (component 1) or broadcast (0) is not ours.
//!
//! # Setpoints (the shapes ArduSub takes in GUIDED)
//! | message | frames | fields used |
//! |---|---|---|
//! | SET_POSITION_TARGET_LOCAL_NED | MAV_FRAME_LOCAL_NED (1): absolute N, E, D from the EKF origin, absolute yaw | x, y, z, yaw per type_mask |
//! | | MAV_FRAME_LOCAL_OFFSET_NED (7): N, E, D offset from the current position, absolute yaw | |
//! | | MAV_FRAME_BODY_OFFSET_NED (9): forward, right, down offset from the current pose, yaw relative to the current heading | |
//! | SET_POSITION_TARGET_GLOBAL_INT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6) or _RELATIVE_ALT (3): depth = −alt (home is at the surface) | lat_int, lon_int, alt, yaw |
//! | | MAV_FRAME_GLOBAL_INT (5) or GLOBAL (0): depth = origin altitude − alt (AMSL) | |
//!
//! type_mask: the X/Y/Z/YAW ignore bits select the axes; an ignored axis keeps the active target (or the
//! current pose when nothing is active). A **streamed setpoint** carries its velocity: in
//! MAV_FRAME_LOCAL_NED with x, y, z, yaw and vx, vy, vz, yaw_rate all used (bits 0..5, 10, 11 clear),
//! the reference becomes that pose moving at that velocity (see `control::reference`), for a ground
//! station that streams a trajectory several times a second (`rovctl identify --excite`). Any other use
//! of the velocity or yaw-rate bits, and every acceleration target (bits 6..8 must be set), is refused
//! with that reason (ArduSub drops such combinations silently; rovctl answers). Lat/lon are converted to N/E metres from the EKF origin
//! (GPS_GLOBAL_ORIGIN) with a local flat-earth projection, exact to millimetres over the envelope's
//! tens of metres; without a known origin a horizontal global target is refused. A setpoint is answered
//! by STATUSTEXT (`rovctl: accepted goto …` / `rovctl: refused goto: …`) and, once active, by
//! POSITION_TARGET_LOCAL_NED.
//!
//! # Commands (COMMAND_LONG, answered with COMMAND_ACK)
//! Paste-ready for the README:
//!
//! | command | id | params | effect |
//! |---|---|---|---|
//! | MAV_CMD_OVERRIDE_GOTO | 252 | p1 = 0 (MAV_GOTO_DO_HOLD), p2 = 2 (MAV_GOTO_HOLD_AT_CURRENT_POSITION) | hold here: the current pose becomes the setpoint |
//! | MAV_CMD_OVERRIDE_GOTO | 252 | p1 = 0, p2 = 3 (HOLD_AT_SPECIFIED_POSITION), p3 = 1 (MAV_FRAME_LOCAL_NED), p4 = yaw deg (NaN = keep), p5/p6/p7 = N/E/D m (NaN = keep) | go to and hold that pose |
//! | MAV_CMD_NAV_GUIDED_ENABLE | 92 | p1 = 0 | release: neutral thrust, no setpoint |
//! | MAV_CMD_NAV_GUIDED_ENABLE | 92 | p1 = 1 | engage: same as hold here |
//! | MAV_CMD_USER_1 | 31010 | p1 = 0 PID, 1 MPC | select the controller (live) |
//! | MAV_CMD_USER_1 | 31010 | p1 = 2 | identification run: the PID without its disturbance observer, until the next selection or release (`rovctl identify --excite` sends it) |
//!
//! COMMAND_ACK.result: ACCEPTED; DENIED (outside the envelope, or not authenticated);
//! TEMPORARILY_REJECTED (needs the EKF origin, or not possible in the current state); UNSUPPORTED
//! (command or parameter combination rovctl does not implement); FAILED (malformed: non-finite
//! parameter); COMMAND_LONG_ONLY for any COMMAND_INT. On refusal, result_param2 holds a
//! [`Refusal::code`] and a STATUSTEXT names the field and the limit:
//!
//! | result_param2 | meaning |
//! |---|---|
//! | 1 | non-finite field |
//! | 2 | above a maximum (e.g. max_depth_m) |
//! | 3 | below a minimum (e.g. min_depth_m) |
//! | 4 | outside max_radius_m from the start point |
//! | 5 | unsupported frame, type_mask or parameter |
//! | 6 | needs the EKF origin, which is not known yet |
//! | 7 | not authenticated (signing) |
//! | 8 | not possible in the current state |

// ArduSub takes setpoints in MAV_FRAME_BODY_OFFSET_NED and the *_INT global frames, which the MAVLink
// spec has since deprecated in favour of BODY_FRD and the plain global frames; rovctl accepts both.
#![allow(deprecated)]

use std::borrow::Cow;
use std::f64::consts::PI;
use std::fmt;

use super::dialect::{
    MavCmd, MavFrame, MavResult, MavSeverity, PositionTargetTypemask, COMMAND_ACK_DATA,
    COMMAND_LONG_DATA, SET_POSITION_TARGET_GLOBAL_INT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use super::signing::{AuthRefusal, OperatorGate};
use super::status;
use super::telemetry::GeoOrigin;
use super::{Frame, Ident, LinkError, MavMessage};

/// Command: hold here (p1 = MAV_GOTO_DO_HOLD, p2 = MAV_GOTO_HOLD_AT_CURRENT_POSITION).
pub const CMD_HOLD: MavCmd = MavCmd::MAV_CMD_OVERRIDE_GOTO;
/// Command: release (p1 = 0) or engage (p1 = 1).
pub const CMD_RELEASE: MavCmd = MavCmd::MAV_CMD_NAV_GUIDED_ENABLE;
/// Command: select the controller (p1 = 0 PID, 1 MPC, 2 the PID for an identification run).
pub const CMD_SELECT_CONTROLLER: MavCmd = MavCmd::MAV_CMD_USER_1;
/// p1 of [`CMD_SELECT_CONTROLLER`] that starts an identification run.
const IDENTIFICATION_P1: f32 = 2.0;

/// MAV_GOTO values used in MAV_CMD_OVERRIDE_GOTO.
const GOTO_DO_HOLD: f32 = 0.0;
const GOTO_HOLD_AT_CURRENT: f32 = 2.0;
const GOTO_HOLD_AT_SPECIFIED: f32 = 3.0;

/// Prefix of the STATUSTEXT answering an accepted setpoint or command.
pub const TEXT_ACCEPTED: &str = "rovctl: accepted";
/// Prefix of the STATUSTEXT answering a refused setpoint or command.
pub const TEXT_REFUSED: &str = "rovctl: refused";

/// Largest |yaw| accepted in a setpoint, rad: a larger value is almost surely degrees sent by mistake.
pub const YAW_LIMIT_RAD: f64 = 2.0 * PI;

/// Metres per radian of latitude: ArduPilot's Earth radius (RADIUS_OF_EARTH, 6378100 m), so N/E
/// agree with the autopilot's own LOCAL_POSITION_NED.
const EARTH_RADIUS_M: f64 = 6_378_100.0;

/// A pose target in the EKF's local NED frame: metres from the origin, depth positive down, yaw from
/// north (rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetNed {
    pub north_m: f64,
    pub east_m: f64,
    pub down_m: f64,
    pub yaw_rad: f64,
}

impl TargetNed {
    /// Refuse a target with a non-finite field.
    pub fn check_finite(&self) -> Result<(), LinkError> {
        for (name, v) in self.fields() {
            if !v.is_finite() {
                return Err(LinkError::invalid(name, format!("{v} is not finite")));
            }
        }
        Ok(())
    }

    fn fields(&self) -> [(&'static str, f64); 4] {
        [
            ("north_m", self.north_m),
            ("east_m", self.east_m),
            ("down_m", self.down_m),
            ("yaw_rad", self.yaw_rad),
        ]
    }
}

/// The frame a [`Goto`] is expressed in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GotoFrame {
    /// Absolute N, E, D from the EKF origin; absolute yaw.
    LocalNed,
    /// N, E, D offsets from the current position; absolute yaw.
    LocalOffsetNed,
    /// Forward, right, down offsets from the current pose; yaw relative to the current heading.
    BodyOffsetNed,
}

impl GotoFrame {
    pub fn mav_frame(self) -> MavFrame {
        match self {
            Self::LocalNed => MavFrame::MAV_FRAME_LOCAL_NED,
            Self::LocalOffsetNed => MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
            Self::BodyOffsetNed => MavFrame::MAV_FRAME_BODY_OFFSET_NED,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::LocalNed => "local-ned",
            Self::LocalOffsetNed => "local-offset-ned",
            Self::BodyOffsetNed => "body-offset-ned",
        }
    }
}

/// A position/yaw setpoint as requested; `None` = that axis was ignored by the type_mask.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Goto {
    pub frame: GotoFrame,
    pub x_m: Option<f64>,
    pub y_m: Option<f64>,
    pub z_m: Option<f64>,
    pub yaw_rad: Option<f64>,
    /// A streamed setpoint's velocity (LOCAL_NED only, with every position axis and yaw given).
    pub rates: Option<Rates>,
}

/// The velocity of a streamed setpoint: NED (m/s) and the yaw rate (rad/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rates {
    pub north_m_s: f64,
    pub east_m_s: f64,
    pub down_m_s: f64,
    pub yaw_rate_rad_s: f64,
}

/// The controller the operator may select.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControllerKind {
    Pid,
    Mpc,
}

impl ControllerKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Pid => "pid",
            Self::Mpc => "mpc",
        }
    }
}

/// What the operator asked for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OperatorRequest {
    Goto(Goto),
    /// Hold the current pose.
    Hold,
    /// Neutral thrust, no setpoint.
    Release,
    SelectController(ControllerKind),
    /// An identification run: the PID without its disturbance observer, until the next selection or
    /// release.
    Identification,
}

/// Which message carried a request (decides how it is answered).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Via {
    SetpointLocal,
    SetpointGlobal,
    /// COMMAND_LONG (answered with COMMAND_ACK).
    Command(MavCmd),
    /// COMMAND_INT (always answered COMMAND_LONG_ONLY).
    CommandInt(MavCmd),
    /// PARAM_SET to rovctl (handled by [`super::params::ParamTable`]; appears here only when the
    /// signing gate refused it).
    ParamSet,
}

/// One decoded operator message.
#[derive(Clone, Debug, PartialEq)]
pub struct OperatorInput {
    pub source: Ident,
    pub via: Via,
    pub request: Result<OperatorRequest, Refusal>,
}

/// Why a request was refused: the field and the limit it broke.
#[derive(Clone, Debug, PartialEq)]
pub struct Refusal {
    pub field: Cow<'static, str>,
    pub reason: RefusalReason,
}

#[derive(Clone, Debug, PartialEq)]
pub enum RefusalReason {
    NonFinite,
    AboveMax {
        value: f64,
        max: f64,
        limit: &'static str,
    },
    BelowMin {
        value: f64,
        min: f64,
        limit: &'static str,
    },
    OutsideRadius {
        radius_m: f64,
        max_m: f64,
    },
    Unsupported(Cow<'static, str>),
    NoOrigin,
    NotAuthenticated(AuthRefusal),
    /// Not possible in the current state (the daemon says why).
    NotNow(Cow<'static, str>),
}

impl Refusal {
    pub fn new(field: impl Into<Cow<'static, str>>, reason: RefusalReason) -> Self {
        Self {
            field: field.into(),
            reason,
        }
    }

    fn unsupported(field: &'static str, why: impl Into<Cow<'static, str>>) -> Self {
        Self::new(field, RefusalReason::Unsupported(why.into()))
    }

    fn non_finite(field: &'static str) -> Self {
        Self::new(field, RefusalReason::NonFinite)
    }

    /// COMMAND_ACK.result for this refusal.
    pub fn mav_result(&self) -> MavResult {
        match self.reason {
            RefusalReason::NonFinite => MavResult::MAV_RESULT_FAILED,
            RefusalReason::Unsupported(_) => MavResult::MAV_RESULT_UNSUPPORTED,
            RefusalReason::NoOrigin | RefusalReason::NotNow(_) => {
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            }
            _ => MavResult::MAV_RESULT_DENIED,
        }
    }

    /// COMMAND_ACK.result_param2 for this refusal (table in the module doc).
    pub fn code(&self) -> i32 {
        match self.reason {
            RefusalReason::NonFinite => 1,
            RefusalReason::AboveMax { .. } => 2,
            RefusalReason::BelowMin { .. } => 3,
            RefusalReason::OutsideRadius { .. } => 4,
            RefusalReason::Unsupported(_) => 5,
            RefusalReason::NoOrigin => 6,
            RefusalReason::NotAuthenticated(_) => 7,
            RefusalReason::NotNow(_) => 8,
        }
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let field = &self.field;
        match &self.reason {
            RefusalReason::NonFinite => write!(f, "{field}: not finite"),
            RefusalReason::AboveMax { value, max, limit } => {
                write!(f, "{field} {value:.2} > {limit} {max:.2}")
            }
            RefusalReason::BelowMin { value, min, limit } => {
                write!(f, "{field} {value:.2} < {limit} {min:.2}")
            }
            RefusalReason::OutsideRadius { radius_m, max_m } => {
                write!(
                    f,
                    "{field}: radius {radius_m:.1} m > max_radius_m {max_m:.1}"
                )
            }
            RefusalReason::Unsupported(why) => write!(f, "{field}: unsupported: {why}"),
            RefusalReason::NoOrigin => write!(f, "{field}: EKF origin not known yet"),
            RefusalReason::NotAuthenticated(why) => write!(f, "{field}: {why}"),
            RefusalReason::NotNow(why) => write!(f, "{field}: {why}"),
        }
    }
}

impl std::error::Error for Refusal {}

/// Whether `msg` is an operator message addressed to `us` (and so must pass the signing gate).
/// Includes PARAM_SET, which changes rovctl's tunables.
pub fn is_operator_message(msg: &MavMessage, us: Ident) -> bool {
    let to_us = |sys: u8, comp: u8| sys == us.system_id && comp == us.component_id;
    match msg {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => to_us(d.target_system, d.target_component),
        MavMessage::SET_POSITION_TARGET_GLOBAL_INT(d) => to_us(d.target_system, d.target_component),
        MavMessage::COMMAND_LONG(d) => to_us(d.target_system, d.target_component),
        MavMessage::COMMAND_INT(d) => to_us(d.target_system, d.target_component),
        MavMessage::PARAM_SET(d) => to_us(d.target_system, d.target_component),
        _ => false,
    }
}

/// Decode an operator message addressed to `us`; `None` for anything else. `origin` is the EKF origin
/// when known (needed for horizontal global targets).
pub fn decode(
    msg: &MavMessage,
    source: Ident,
    us: Ident,
    origin: Option<&GeoOrigin>,
) -> Option<OperatorInput> {
    if !is_operator_message(msg, us) {
        return None;
    }
    let (via, request) = match msg {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => (Via::SetpointLocal, decode_local(d)),
        MavMessage::SET_POSITION_TARGET_GLOBAL_INT(d) => {
            (Via::SetpointGlobal, decode_global(d, origin))
        }
        MavMessage::COMMAND_LONG(d) => (Via::Command(d.command), decode_command(d)),
        MavMessage::COMMAND_INT(d) => (
            Via::CommandInt(d.command),
            Err(Refusal::unsupported(
                "COMMAND_INT",
                "rovctl takes its commands as COMMAND_LONG",
            )),
        ),
        _ => return None,
    };
    Some(OperatorInput {
        source,
        via,
        request,
    })
}

/// The message kind of an operator message (`None` for anything else).
pub fn via(msg: &MavMessage) -> Option<Via> {
    Some(match msg {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => Via::SetpointLocal,
        MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_) => Via::SetpointGlobal,
        MavMessage::COMMAND_LONG(d) => Via::Command(d.command),
        MavMessage::COMMAND_INT(d) => Via::CommandInt(d.command),
        MavMessage::PARAM_SET(_) => Via::ParamSet,
        _ => return None,
    })
}

/// The signing gate for one received frame: `Ok(())` when it is not an operator message for `us`
/// or when it passes; otherwise the refused input (counted by the gate), ready for [`reply`]
/// (COMMAND_ACK DENIED with code 7 for commands). Run it before [`decode`] and before the parameter
/// table sees the frame. Rate-limit the replies: a flood of forged frames should not become a flood
/// of STATUSTEXT.
// The refused input is returned by value: boxing it would allocate for every refused frame, and its
// size (a goto with a streamed velocity) only moves bytes on the refusal path.
#[allow(clippy::result_large_err)]
pub fn authenticate(
    gate: &mut OperatorGate,
    frame: &Frame,
    us: Ident,
) -> Result<(), OperatorInput> {
    if !is_operator_message(&frame.msg, us) {
        return Ok(());
    }
    gate.admit(frame.auth).map_err(|why| OperatorInput {
        source: frame.source(),
        via: via(&frame.msg).unwrap_or(Via::ParamSet),
        request: Err(Refusal::new(
            "signature",
            RefusalReason::NotAuthenticated(why),
        )),
    })
}

/// The axes a type_mask selects, and whether it is a streamed setpoint (velocity and yaw rate used);
/// refuses acceleration targets and partial velocity ones.
struct Axes {
    x: bool,
    y: bool,
    z: bool,
    yaw: bool,
    rates: bool,
}

fn axes(mask: PositionTargetTypemask) -> Result<Axes, Refusal> {
    use PositionTargetTypemask as M;
    let acceleration = M::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE;
    if !mask.contains(acceleration) {
        return Err(Refusal::unsupported(
            "type_mask",
            "acceleration targets (set bits 6..8)",
        ));
    }
    let rate_bits = M::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    let pose_bits = M::POSITION_TARGET_TYPEMASK_X_IGNORE
        | M::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | M::POSITION_TARGET_TYPEMASK_Z_IGNORE
        | M::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
    let rates = !mask.intersects(rate_bits);
    if !rates && !mask.contains(rate_bits) {
        return Err(Refusal::unsupported(
            "type_mask",
            "velocity or yaw-rate targets alone: a streamed setpoint uses vx, vy, vz and yaw_rate \
             together with x, y, z and yaw (bits 0..5, 10, 11 clear); otherwise set bits 3..5 and 11",
        ));
    }
    if rates && mask.intersects(pose_bits) {
        return Err(Refusal::unsupported(
            "type_mask",
            "a streamed setpoint (velocity and yaw rate) needs x, y, z and yaw too (bits 0..2, 10 clear)",
        ));
    }
    let a = Axes {
        x: !mask.contains(M::POSITION_TARGET_TYPEMASK_X_IGNORE),
        y: !mask.contains(M::POSITION_TARGET_TYPEMASK_Y_IGNORE),
        z: !mask.contains(M::POSITION_TARGET_TYPEMASK_Z_IGNORE),
        yaw: !mask.contains(M::POSITION_TARGET_TYPEMASK_YAW_IGNORE),
        rates,
    };
    if !(a.x || a.y || a.z || a.yaw) {
        return Err(Refusal::unsupported(
            "type_mask",
            "ignores position and yaw: nothing to do",
        ));
    }
    Ok(a)
}

/// A used field must be finite; returns it as f64.
fn used(field: &'static str, on: bool, value: f32) -> Result<Option<f64>, Refusal> {
    if !on {
        return Ok(None);
    }
    finite(field, value).map(Some)
}

fn used_yaw(on: bool, value: f32) -> Result<Option<f64>, Refusal> {
    let yaw = used("yaw", on, value)?;
    if let Some(y) = yaw {
        if y.abs() > YAW_LIMIT_RAD {
            let reason = if y > 0.0 {
                RefusalReason::AboveMax {
                    value: y,
                    max: YAW_LIMIT_RAD,
                    limit: "yaw limit (rad)",
                }
            } else {
                RefusalReason::BelowMin {
                    value: y,
                    min: -YAW_LIMIT_RAD,
                    limit: "yaw limit (rad)",
                }
            };
            return Err(Refusal::new("yaw", reason));
        }
    }
    Ok(yaw)
}

fn decode_local(d: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Result<OperatorRequest, Refusal> {
    let frame = match d.coordinate_frame {
        MavFrame::MAV_FRAME_LOCAL_NED => GotoFrame::LocalNed,
        MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => GotoFrame::LocalOffsetNed,
        MavFrame::MAV_FRAME_BODY_OFFSET_NED => GotoFrame::BodyOffsetNed,
        other => {
            return Err(Refusal::unsupported(
                "coordinate_frame",
                format!("{other:?}; use LOCAL_NED, LOCAL_OFFSET_NED or BODY_OFFSET_NED"),
            ))
        }
    };
    let a = axes(d.type_mask)?;
    if a.rates && frame != GotoFrame::LocalNed {
        return Err(Refusal::unsupported(
            "coordinate_frame",
            format!("{frame:?} with a velocity: a streamed setpoint is in LOCAL_NED"),
        ));
    }
    let rates = if a.rates {
        Some(Rates {
            north_m_s: finite("vx", d.vx)?,
            east_m_s: finite("vy", d.vy)?,
            down_m_s: finite("vz", d.vz)?,
            yaw_rate_rad_s: finite("yaw_rate", d.yaw_rate)?,
        })
    } else {
        None
    };
    Ok(OperatorRequest::Goto(Goto {
        frame,
        x_m: used("x", a.x, d.x)?,
        y_m: used("y", a.y, d.y)?,
        z_m: used("z", a.z, d.z)?,
        yaw_rad: used_yaw(a.yaw, d.yaw)?,
        rates,
    }))
}

fn finite(field: &'static str, value: f32) -> Result<f64, Refusal> {
    if value.is_finite() {
        Ok(f64::from(value))
    } else {
        Err(Refusal::non_finite(field))
    }
}

fn decode_global(
    d: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
    origin: Option<&GeoOrigin>,
) -> Result<OperatorRequest, Refusal> {
    let relative = match d.coordinate_frame {
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT => {
            true
        }
        MavFrame::MAV_FRAME_GLOBAL_INT | MavFrame::MAV_FRAME_GLOBAL => false,
        other => {
            return Err(Refusal::unsupported(
                "coordinate_frame",
                format!("{other:?}; use GLOBAL_RELATIVE_ALT_INT or GLOBAL_INT"),
            ))
        }
    };
    let a = axes(d.type_mask)?;
    if a.rates {
        return Err(Refusal::unsupported(
            "type_mask",
            "a velocity in a global frame: a streamed setpoint is SET_POSITION_TARGET_LOCAL_NED",
        ));
    }
    if a.x != a.y {
        return Err(Refusal::unsupported(
            "type_mask",
            "lat and lon must be used together",
        ));
    }
    let (north_m, east_m) = if a.x {
        let origin = origin.ok_or_else(|| Refusal::new("lat_int", RefusalReason::NoOrigin))?;
        check_lat_lon(d.lat_int, d.lon_int)?;
        let (n, e) = origin.north_east_m(d.lat_int, d.lon_int);
        (Some(n), Some(e))
    } else {
        (None, None)
    };
    let down_m = match used("alt", a.z, d.alt)? {
        None => None,
        Some(alt) if relative => Some(-alt),
        Some(alt) => {
            let origin = origin.ok_or_else(|| Refusal::new("alt", RefusalReason::NoOrigin))?;
            Some(origin.alt_m - alt)
        }
    };
    Ok(OperatorRequest::Goto(Goto {
        frame: GotoFrame::LocalNed,
        x_m: north_m,
        y_m: east_m,
        z_m: down_m,
        yaw_rad: used_yaw(a.yaw, d.yaw)?,
        rates: None,
    }))
}

fn check_lat_lon(lat_e7: i32, lon_e7: i32) -> Result<(), Refusal> {
    if lat_e7.unsigned_abs() > 900_000_000 {
        return Err(Refusal::new(
            "lat_int",
            RefusalReason::AboveMax {
                value: f64::from(lat_e7) * 1e-7,
                max: 90.0,
                limit: "|latitude| (deg)",
            },
        ));
    }
    if lon_e7.unsigned_abs() > 1_800_000_000 {
        return Err(Refusal::new(
            "lon_int",
            RefusalReason::AboveMax {
                value: f64::from(lon_e7) * 1e-7,
                max: 180.0,
                limit: "|longitude| (deg)",
            },
        ));
    }
    Ok(())
}

impl GeoOrigin {
    /// North and east metres of (lat, lon) (degrees × 1e7) from this origin: flat earth around the
    /// origin with ArduPilot's Earth radius; longitude differences wrap across ±180°.
    pub fn north_east_m(&self, lat_e7: i32, lon_e7: i32) -> (f64, f64) {
        let dlat_deg = f64::from(lat_e7 - self.lat_e7) * 1e-7;
        let mut dlon_e7 = i64::from(lon_e7) - i64::from(self.lon_e7);
        if dlon_e7 > 1_800_000_000 {
            dlon_e7 -= 3_600_000_000;
        } else if dlon_e7 < -1_800_000_000 {
            dlon_e7 += 3_600_000_000;
        }
        let dlon_deg = dlon_e7 as f64 * 1e-7;
        let lat0_rad = (f64::from(self.lat_e7) * 1e-7).to_radians();
        let north_m = dlat_deg.to_radians() * EARTH_RADIUS_M;
        let east_m = dlon_deg.to_radians() * EARTH_RADIUS_M * lat0_rad.cos();
        (north_m, east_m)
    }
}

fn decode_command(d: &COMMAND_LONG_DATA) -> Result<OperatorRequest, Refusal> {
    match d.command {
        MavCmd::MAV_CMD_OVERRIDE_GOTO => decode_override_goto(d),
        MavCmd::MAV_CMD_NAV_GUIDED_ENABLE => {
            if !d.param1.is_finite() {
                return Err(Refusal::non_finite("param1"));
            }
            Ok(if d.param1 > 0.5 {
                OperatorRequest::Hold
            } else {
                OperatorRequest::Release
            })
        }
        MavCmd::MAV_CMD_USER_1 => {
            let p = d.param1;
            if p == 0.0 {
                Ok(OperatorRequest::SelectController(ControllerKind::Pid))
            } else if p == 1.0 {
                Ok(OperatorRequest::SelectController(ControllerKind::Mpc))
            } else if p == IDENTIFICATION_P1 {
                Ok(OperatorRequest::Identification)
            } else if !p.is_finite() {
                Err(Refusal::non_finite("param1"))
            } else {
                Err(Refusal::unsupported(
                    "param1",
                    "controller 0 = PID, 1 = MPC, 2 = PID for identification",
                ))
            }
        }
        other => Err(Refusal::unsupported(
            "command",
            format!("{other:?} is not a rovctl command"),
        )),
    }
}

fn decode_override_goto(d: &COMMAND_LONG_DATA) -> Result<OperatorRequest, Refusal> {
    if d.param1 != GOTO_DO_HOLD {
        return Err(Refusal::unsupported(
            "param1",
            "only MAV_GOTO_DO_HOLD (0); release with MAV_CMD_NAV_GUIDED_ENABLE 0",
        ));
    }
    if d.param2 == GOTO_HOLD_AT_CURRENT {
        return Ok(OperatorRequest::Hold);
    }
    if d.param2 != GOTO_HOLD_AT_SPECIFIED {
        return Err(Refusal::unsupported(
            "param2",
            "2 = hold at current position, 3 = hold at specified position",
        ));
    }
    if d.param3 != MavFrame::MAV_FRAME_LOCAL_NED as u32 as f32 {
        return Err(Refusal::unsupported(
            "param3",
            "specified position must be MAV_FRAME_LOCAL_NED (1)",
        ));
    }
    // NaN means "keep" here (the command has no type_mask); infinities are refused.
    let keep_or = |field: &'static str, v: f32| -> Result<Option<f64>, Refusal> {
        if v.is_nan() {
            Ok(None)
        } else if v.is_infinite() {
            Err(Refusal::non_finite(field))
        } else {
            Ok(Some(f64::from(v)))
        }
    };
    let yaw_deg = keep_or("param4", d.param4)?;
    let yaw_rad = match yaw_deg {
        Some(deg) => used_yaw(true, deg.to_radians() as f32)?,
        None => None,
    };
    let goto = Goto {
        frame: GotoFrame::LocalNed,
        x_m: keep_or("param5", d.param5)?,
        y_m: keep_or("param6", d.param6)?,
        z_m: keep_or("param7", d.param7)?,
        yaw_rad,
        rates: None,
    };
    if goto.x_m.is_none() && goto.y_m.is_none() && goto.z_m.is_none() && goto.yaw_rad.is_none() {
        return Ok(OperatorRequest::Hold);
    }
    Ok(OperatorRequest::Goto(goto))
}

/// Wrap an angle to (−π, π].
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let a = (angle_rad + PI).rem_euclid(2.0 * PI) - PI;
    if a == -PI {
        PI
    } else {
        a
    }
}

/// Resolve a [`Goto`] to an absolute target. `now` is the current pose (estimate), `active` the
/// target being held, if any. Used axes of offset frames are offsets from `now`; ignored axes keep
/// `active` (or `now` when nothing is active). Body offsets rotate by the current heading.
pub fn resolve(goto: &Goto, now: &TargetNed, active: Option<&TargetNed>) -> TargetNed {
    let base = active.unwrap_or(now);
    let (north_m, east_m) = match goto.frame {
        GotoFrame::LocalNed => (
            goto.x_m.unwrap_or(base.north_m),
            goto.y_m.unwrap_or(base.east_m),
        ),
        GotoFrame::LocalOffsetNed => (
            goto.x_m.map_or(base.north_m, |dx| now.north_m + dx),
            goto.y_m.map_or(base.east_m, |dy| now.east_m + dy),
        ),
        GotoFrame::BodyOffsetNed => {
            if goto.x_m.is_none() && goto.y_m.is_none() {
                (base.north_m, base.east_m)
            } else {
                let (fwd, right) = (goto.x_m.unwrap_or(0.0), goto.y_m.unwrap_or(0.0));
                let (s, c) = now.yaw_rad.sin_cos();
                (
                    now.north_m + c * fwd - s * right,
                    now.east_m + s * fwd + c * right,
                )
            }
        }
    };
    let down_m = match goto.frame {
        GotoFrame::LocalNed => goto.z_m.unwrap_or(base.down_m),
        GotoFrame::LocalOffsetNed | GotoFrame::BodyOffsetNed => {
            goto.z_m.map_or(base.down_m, |dz| now.down_m + dz)
        }
    };
    let yaw_rad = match goto.frame {
        GotoFrame::BodyOffsetNed => goto.yaw_rad.map_or(base.yaw_rad, |dy| now.yaw_rad + dy),
        _ => goto.yaw_rad.unwrap_or(base.yaw_rad),
    };
    TargetNed {
        north_m,
        east_m,
        down_m,
        yaw_rad: wrap_pi(yaw_rad),
    }
}

/// The operating envelope a setpoint must lie in. Depths positive down; the radius is horizontal,
/// from the start point (`center_*`, set by the daemon at start-up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Envelope {
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    pub max_radius_m: f64,
    pub center_north_m: f64,
    pub center_east_m: f64,
}

impl Envelope {
    /// Check the envelope itself (config validation).
    pub fn validate(&self) -> Result<(), LinkError> {
        let finite = [
            ("min_depth_m", self.min_depth_m),
            ("max_depth_m", self.max_depth_m),
            ("max_radius_m", self.max_radius_m),
            ("center_north_m", self.center_north_m),
            ("center_east_m", self.center_east_m),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return Err(LinkError::invalid(name, format!("{v} is not finite")));
            }
        }
        if self.min_depth_m > self.max_depth_m {
            return Err(LinkError::invalid(
                "min_depth_m",
                format!(
                    "{} must not exceed max_depth_m {}",
                    self.min_depth_m, self.max_depth_m
                ),
            ));
        }
        if self.max_radius_m <= 0.0 {
            return Err(LinkError::invalid(
                "max_radius_m",
                format!("{} must be > 0", self.max_radius_m),
            ));
        }
        Ok(())
    }
}

/// Refuse a resolved target outside the envelope (or with a non-finite field), naming the limit.
pub fn check_envelope(envelope: &Envelope, target: &TargetNed) -> Result<(), Refusal> {
    for (name, v) in target.fields() {
        if !v.is_finite() {
            return Err(Refusal::new(name, RefusalReason::NonFinite));
        }
    }
    if target.down_m > envelope.max_depth_m {
        return Err(Refusal::new(
            "depth",
            RefusalReason::AboveMax {
                value: target.down_m,
                max: envelope.max_depth_m,
                limit: "max_depth_m",
            },
        ));
    }
    if target.down_m < envelope.min_depth_m {
        return Err(Refusal::new(
            "depth",
            RefusalReason::BelowMin {
                value: target.down_m,
                min: envelope.min_depth_m,
                limit: "min_depth_m",
            },
        ));
    }
    let radius_m =
        (target.north_m - envelope.center_north_m).hypot(target.east_m - envelope.center_east_m);
    if radius_m > envelope.max_radius_m {
        return Err(Refusal::new(
            "position",
            RefusalReason::OutsideRadius {
                radius_m,
                max_m: envelope.max_radius_m,
            },
        ));
    }
    Ok(())
}

/// What to send back for one operator input.
#[derive(Clone, Debug, PartialEq)]
pub struct Reply {
    /// COMMAND_ACK for commands; `None` for setpoints.
    pub ack: Option<MavMessage>,
    /// STATUSTEXT severity and text (send with [`status::statustext`]).
    pub severity: MavSeverity,
    pub text: String,
}

/// A short name of the request for texts.
fn describe(via: &Via, request: Option<&OperatorRequest>) -> &'static str {
    match request {
        Some(OperatorRequest::Goto(_)) => "goto",
        Some(OperatorRequest::Hold) => "hold",
        Some(OperatorRequest::Release) => "release",
        Some(OperatorRequest::SelectController(_) | OperatorRequest::Identification) => {
            "controller"
        }
        None => match via {
            Via::SetpointLocal | Via::SetpointGlobal => "goto",
            Via::Command(_) | Via::CommandInt(_) => "command",
            Via::ParamSet => "param set",
        },
    }
}

/// The reply to an operator input once the daemon has decided: `outcome` is `Ok(target)` (the
/// resolved target for a goto or hold, when there is one) or the refusal.
pub fn reply(input: &OperatorInput, outcome: Result<Option<&TargetNed>, &Refusal>) -> Reply {
    let what = describe(&input.via, input.request.as_ref().ok());
    let (severity, text) = match outcome {
        Ok(target) => (
            MavSeverity::MAV_SEVERITY_INFO,
            accepted_text(what, input.request.as_ref().ok(), target),
        ),
        Err(refusal) => (
            MavSeverity::MAV_SEVERITY_WARNING,
            format!("{TEXT_REFUSED} {what}: {refusal}"),
        ),
    };
    let ack = match input.via {
        Via::Command(command) => Some(command_ack(command, outcome.err(), input.source)),
        Via::CommandInt(command) => Some(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result: MavResult::MAV_RESULT_COMMAND_LONG_ONLY,
            progress: 0,
            result_param2: outcome.err().map_or(0, Refusal::code),
            target_system: input.source.system_id,
            target_component: input.source.component_id,
        })),
        Via::SetpointLocal | Via::SetpointGlobal | Via::ParamSet => None,
    };
    Reply {
        ack,
        severity,
        text,
    }
}

fn accepted_text(
    what: &str,
    request: Option<&OperatorRequest>,
    target: Option<&TargetNed>,
) -> String {
    match (request, target) {
        (Some(OperatorRequest::SelectController(kind)), _) => {
            format!("{TEXT_ACCEPTED} controller {}", kind.name())
        }
        (Some(OperatorRequest::Identification), _) => {
            format!("{TEXT_ACCEPTED} controller pid, identification")
        }
        // One decimal keeps the longest text ("… goto N-123.4 E-123.4 D100.0 Y-180") in one frame.
        (_, Some(t)) => format!(
            "{TEXT_ACCEPTED} {what} N{:.1} E{:.1} D{:.1} Y{:.0}",
            t.north_m,
            t.east_m,
            t.down_m,
            t.yaw_rad.to_degrees()
        ),
        _ => format!("{TEXT_ACCEPTED} {what}"),
    }
}

/// COMMAND_ACK for `command` to `to`: ACCEPTED, or the refusal's result and code.
pub fn command_ack(command: MavCmd, refusal: Option<&Refusal>, to: Ident) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result: refusal.map_or(MavResult::MAV_RESULT_ACCEPTED, Refusal::mav_result),
        progress: 0,
        result_param2: refusal.map_or(0, Refusal::code),
        target_system: to.system_id,
        target_component: to.component_id,
    })
}

/// SET_POSITION_TARGET_LOCAL_NED for a goto (the operator tools' encoder; `None` axes are masked).
pub fn set_position_target(
    to: Ident,
    time_boot_ms: u32,
    goto: &Goto,
) -> Result<MavMessage, LinkError> {
    use PositionTargetTypemask as M;
    let mut mask = status::position_yaw_mask();
    let mut axis = |v: Option<f64>, bit: M, name: &str| -> Result<f32, LinkError> {
        match v {
            None => {
                mask |= bit;
                Ok(0.0)
            }
            Some(v) if v.is_finite() => Ok(v as f32),
            Some(v) => Err(LinkError::invalid(name, format!("{v} is not finite"))),
        }
    };
    let x = axis(goto.x_m, M::POSITION_TARGET_TYPEMASK_X_IGNORE, "x")?;
    let y = axis(goto.y_m, M::POSITION_TARGET_TYPEMASK_Y_IGNORE, "y")?;
    let z = axis(goto.z_m, M::POSITION_TARGET_TYPEMASK_Z_IGNORE, "z")?;
    let yaw = axis(goto.yaw_rad, M::POSITION_TARGET_TYPEMASK_YAW_IGNORE, "yaw")?;
    let mut rates = [0.0f32; 4];
    if let Some(r) = goto.rates {
        let v = [r.north_m_s, r.east_m_s, r.down_m_s, r.yaw_rate_rad_s];
        if let Some(bad) = v.iter().position(|x| !x.is_finite()) {
            let name = ["vx", "vy", "vz", "yaw_rate"][bad];
            return Err(LinkError::invalid(
                name,
                format!("{} is not finite", v[bad]),
            ));
        }
        rates = v.map(|x| x as f32);
        mask.remove(
            M::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        );
    }
    Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
        SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms,
            x,
            y,
            z,
            vx: rates[0],
            vy: rates[1],
            vz: rates[2],
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw,
            yaw_rate: rates[3],
            type_mask: mask,
            target_system: to.system_id,
            target_component: to.component_id,
            coordinate_frame: goto.frame.mav_frame(),
        },
    ))
}

/// COMMAND_LONG `command` with parameters `p` to `to`.
pub fn command_long(to: Ident, command: MavCmd, p: [f32; 7], confirmation: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: to.system_id,
        target_component: to.component_id,
        confirmation,
    })
}

/// Parameters of the hold-here command.
pub const HOLD_PARAMS: [f32; 7] = [GOTO_DO_HOLD, GOTO_HOLD_AT_CURRENT, 0.0, 0.0, 0.0, 0.0, 0.0];
/// Parameters of the release command.
pub const RELEASE_PARAMS: [f32; 7] = [0.0; 7];

/// Parameters of the select-controller command.
pub fn select_controller_params(kind: ControllerKind) -> [f32; 7] {
    let p1 = match kind {
        ControllerKind::Pid => 0.0,
        ControllerKind::Mpc => 1.0,
    };
    [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
}

/// COMMAND_LONG parameters of MAV_CMD_USER_1 for an identification run.
pub const IDENTIFICATION_PARAMS: [f32; 7] = [IDENTIFICATION_P1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
