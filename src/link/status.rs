//! Status out: the messages rovctl sends about itself, as (vehicle system id, 191).
//!
//! | message | content |
//! |---|---|
//! | HEARTBEAT | type MAV_TYPE_ONBOARD_CONTROLLER, autopilot MAV_AUTOPILOT_INVALID, base_mode CUSTOM_MODE_ENABLED only (never the armed bit: rovctl arms nothing), custom_mode = [`DaemonState`] code, system_status from the state |
//! | POSITION_TARGET_LOCAL_NED | the active setpoint, frame LOCAL_NED, type_mask = position + yaw |
//! | STATUSTEXT | every state change and refusal; texts over 50 bytes are split into chunks sharing an `id` |
//! | NAMED_VALUE_FLOAT | `loop_ms`, `solve_ms`, `err_m` (names ≤ 10 bytes) |
//!
//! Builders refuse non-finite numbers: rovctl never puts a NaN on the wire.

use mavlink::types::CharArray;

use super::dialect::{
    MavAutopilot, MavFrame, MavModeFlag, MavSeverity, MavState, MavType, PositionTargetTypemask,
    HEARTBEAT_DATA, NAMED_VALUE_FLOAT_DATA, POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};
use super::operator::TargetNed;
use super::{LinkError, MavMessage};

/// MAVLink protocol version number carried in HEARTBEAT.mavlink_version.
const MAVLINK_VERSION: u8 = 3;

/// Bytes of text in one STATUSTEXT.
pub const STATUSTEXT_LEN: usize = 50;

/// Bytes of name in one NAMED_VALUE_FLOAT.
pub const NAMED_VALUE_NAME_LEN: usize = 10;

/// What rovctl is doing, as carried in its heartbeat (custom_mode = the discriminant).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DaemonState {
    /// Start-up: waiting for the autopilot, saving and setting parameters.
    Starting = 0,
    /// Ready, outputs neutral, no setpoint (or autopilot disarmed).
    Idle = 1,
    /// Closing the loop on an operator setpoint or hold.
    Engaged = 2,
    /// The pilot's joystick took over; waits for an explicit operator command.
    HandedOver = 3,
    /// A failsafe holds the outputs at neutral.
    Fault = 4,
    /// Shutting down: neutral, restoring parameters.
    Stopping = 5,
}

impl DaemonState {
    pub fn system_status(self) -> MavState {
        match self {
            Self::Starting => MavState::MAV_STATE_BOOT,
            Self::Idle | Self::HandedOver => MavState::MAV_STATE_STANDBY,
            Self::Engaged => MavState::MAV_STATE_ACTIVE,
            Self::Fault => MavState::MAV_STATE_CRITICAL,
            Self::Stopping => MavState::MAV_STATE_POWEROFF,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Idle => "idle",
            Self::Engaged => "engaged",
            Self::HandedOver => "handed over",
            Self::Fault => "fault",
            Self::Stopping => "stopping",
        }
    }
}

/// rovctl's heartbeat, every field explicit (`HEARTBEAT_DATA::DEFAULT` claims to be armed).
pub fn heartbeat(state: DaemonState) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: state as u32,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: state.system_status(),
        mavlink_version: MAVLINK_VERSION,
    })
}

/// type_mask for "position and yaw; velocity, acceleration and yaw rate ignored".
pub fn position_yaw_mask() -> PositionTargetTypemask {
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
}

/// POSITION_TARGET_LOCAL_NED for the active setpoint (velocity fields 0 and ignored).
pub fn position_target(time_boot_ms: u32, target: &TargetNed) -> Result<MavMessage, LinkError> {
    target.check_finite()?;
    Ok(MavMessage::POSITION_TARGET_LOCAL_NED(
        POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms,
            x: target.north_m as f32,
            y: target.east_m as f32,
            z: target.down_m as f32,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: target.yaw_rad as f32,
            yaw_rate: 0.0,
            type_mask: position_yaw_mask(),
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        },
    ))
}

/// STATUSTEXT frames for `text`. Up to 50 bytes: one frame with id 0. Longer: 50-byte chunks with
/// the given non-zero `id` and chunk_seq 0, 1, …; a text whose length is a multiple of 50 gets an
/// empty final chunk so receivers see the terminating NUL. Non-ASCII characters become '?'.
pub fn statustext(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    let bytes: Vec<u8> = text
        .chars()
        .map(|c| {
            if c.is_ascii() && !c.is_ascii_control() {
                c as u8
            } else {
                b'?'
            }
        })
        .collect();
    let frame = |chunk: &[u8], id: u16, seq: u8| {
        let mut data = [0u8; STATUSTEXT_LEN];
        data[..chunk.len()].copy_from_slice(chunk);
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: CharArray::new(data),
            id,
            chunk_seq: seq,
        })
    };
    if bytes.len() <= STATUSTEXT_LEN {
        return vec![frame(&bytes, 0, 0)];
    }
    let id = id.max(1);
    let mut out: Vec<MavMessage> = bytes
        .chunks(STATUSTEXT_LEN)
        .enumerate()
        .map(|(i, chunk)| frame(chunk, id, i as u8))
        .collect();
    if bytes.len() % STATUSTEXT_LEN == 0 {
        out.push(frame(&[], id, out.len() as u8));
    }
    out
}

/// NAMED_VALUE_FLOAT names of the distance from the estimate to the active target (m) and the heading
/// error, target minus estimate (deg, −180..180), sent while a target is active.
pub const VALUE_DIST_M: &str = "dist_m";
pub const VALUE_HEADING_ERR_DEG: &str = "hdg_err";

/// NAMED_VALUE_FLOAT `name` = `value` (name ≤ 10 ASCII bytes, value finite).
pub fn named_value_float(
    time_boot_ms: u32,
    name: &str,
    value: f64,
) -> Result<MavMessage, LinkError> {
    if name.is_empty() || name.len() > NAMED_VALUE_NAME_LEN || !name.is_ascii() {
        return Err(LinkError::invalid(
            "NAMED_VALUE_FLOAT.name",
            format!("'{name}' must be 1..={NAMED_VALUE_NAME_LEN} ASCII bytes"),
        ));
    }
    if !value.is_finite() {
        return Err(LinkError::invalid(
            format!("NAMED_VALUE_FLOAT {name}"),
            format!("value {value} is not finite"),
        ));
    }
    Ok(MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms,
        value: value as f32,
        name: CharArray::from(name),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text_of(m: &MavMessage) -> (u16, u8, String) {
        match m {
            MavMessage::STATUSTEXT(d) => (d.id, d.chunk_seq, d.text.to_str().unwrap().to_string()),
            _ => panic!("not a STATUSTEXT"),
        }
    }

    #[test]
    fn heartbeat_is_not_armed_and_every_field_is_ours() {
        let MavMessage::HEARTBEAT(h) = heartbeat(DaemonState::Engaged) else {
            panic!()
        };
        assert!(!h
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
        assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
        assert_eq!(h.custom_mode, 2);
        assert_eq!(h.mavlink_version, 3);
    }

    #[test]
    fn short_text_is_one_frame() {
        let m = statustext(MavSeverity::MAV_SEVERITY_INFO, "rovctl: engaged", 9);
        assert_eq!(m.len(), 1);
        assert_eq!(text_of(&m[0]), (0, 0, "rovctl: engaged".into()));
    }

    #[test]
    fn long_text_is_chunked_and_terminated() {
        let long: String = "abcdefghij".repeat(12); // 120 bytes → 50 + 50 + 20
        let m = statustext(MavSeverity::MAV_SEVERITY_WARNING, &long, 7);
        assert_eq!(m.len(), 3);
        let parts: Vec<_> = m.iter().map(text_of).collect();
        assert_eq!(parts[0].0, 7);
        assert_eq!(parts.iter().map(|p| p.1).collect::<Vec<_>>(), vec![0, 1, 2]);
        let joined: String = parts.iter().map(|p| p.2.as_str()).collect();
        assert_eq!(joined, long);

        let exact = "x".repeat(100);
        let m = statustext(MavSeverity::MAV_SEVERITY_WARNING, &exact, 0);
        assert_eq!(m.len(), 3, "exact multiple of 50 gets an empty terminator");
        assert_eq!(text_of(&m[2]), (1, 2, String::new()));
    }

    #[test]
    fn named_value_checks() {
        assert!(named_value_float(1, "loop_ms", 2.5).is_ok());
        assert!(named_value_float(1, "much_too_long", 2.5).is_err());
        assert!(named_value_float(1, "err_m", f64::NAN).is_err());
        let t = TargetNed {
            north_m: f64::INFINITY,
            east_m: 0.0,
            down_m: 1.0,
            yaw_rad: 0.0,
        };
        assert!(position_target(0, &t).is_err());
    }
}
