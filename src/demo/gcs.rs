//! The demo as a ground station on the plant's link: it speaks as (255, 190), QGroundControl's
//! identity, so the plant sees the GCS heartbeat its GCS failsafe watches. Arming, stream rates and
//! parameters, each answered (COMMAND_ACK, PARAM_VALUE) and retried.
//!
//! The link layer's `ArduSubSession` does the same for the daemon but always as component 191 (the
//! daemon's own identity, whose overrides the deadman script obeys); the demo must not borrow it.

use crate::link::ardusub::param_id;
use crate::link::dialect::{
    MavAutopilot, MavCmd, MavModeFlag, MavParamType, MavResult, MavState, MavType, HEARTBEAT_DATA,
    PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
};
use crate::link::operator::command_long;
use crate::link::params::name_of;
use crate::link::{Ident, Link, LinkError, MavMessage};
use anyhow::anyhow;
use std::time::Duration;
use tokio::time::Instant;

/// The ground station's identity: GCS system 255 (ArduSub's MAV_GCS_SYSID default), component 190
/// (MAV_COMP_ID_MISSIONPLANNER, which QGroundControl uses).
pub const GCS: Ident = Ident::new(255, 190);

/// A ground-station HEARTBEAT, every field explicit.
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Ground-station requests to one autopilot.
pub struct GroundStation<'a> {
    pub link: &'a Link,
    pub autopilot: Ident,
    pub reply_timeout: Duration,
    pub attempts: u32,
}

impl GroundStation<'_> {
    /// COMMAND_LONG and its COMMAND_ACK (ACCEPTED → Ok).
    pub async fn command(&self, command: MavCmd, params: [f32; 7]) -> anyhow::Result<()> {
        let mut sub = self.link.subscribe();
        for attempt in 0..self.attempts {
            let msg = command_long(self.autopilot, command, params, attempt.min(255) as u8);
            self.link.send(GCS, &msg).await?;
            let deadline = Instant::now() + self.reply_timeout;
            let result = sub
                .wait_for(deadline, |f| match &f.msg {
                    MavMessage::COMMAND_ACK(d)
                        if f.source() == self.autopilot
                            && d.command == command
                            && d.result != MavResult::MAV_RESULT_IN_PROGRESS =>
                    {
                        Some(d.result)
                    }
                    _ => None,
                })
                .await?;
            match result {
                Some(MavResult::MAV_RESULT_ACCEPTED) => return Ok(()),
                Some(other) => return Err(anyhow!("{command:?}: the plant answered {other:?}")),
                None => {}
            }
        }
        Err(anyhow!(
            "{command:?}: no COMMAND_ACK from the plant {} after {} attempts",
            self.autopilot,
            self.attempts
        ))
    }

    /// Arm or disarm.
    pub async fn arm(&self, arm: bool) -> anyhow::Result<()> {
        let p1 = if arm { 1.0 } else { 0.0 };
        self.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [p1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL at `rate_hz`.
    pub async fn set_rate(&self, message: &str, rate_hz: f64) -> anyhow::Result<()> {
        let id = crate::link::ardusub::message_id(message)
            .ok_or_else(|| anyhow!("unknown message {message}"))?;
        let interval_us = (1e6 / rate_hz) as f32;
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
        .map_err(|e| anyhow!("{message} at {rate_hz} Hz: {e}"))
    }

    /// PARAM_REQUEST_READ → PARAM_VALUE: (value, type).
    pub async fn read_param(&self, name: &str) -> anyhow::Result<(f32, MavParamType)> {
        let request = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.autopilot.system_id,
            target_component: self.autopilot.component_id,
            param_id: param_id(name)?,
        });
        let mut sub = self.link.subscribe();
        for _ in 0..self.attempts {
            self.link.send(GCS, &request).await?;
            if let Some(v) = self.param_value(&mut sub, name).await? {
                return Ok(v);
            }
        }
        Err(anyhow!(
            "parameter {name}: no PARAM_VALUE from the plant after {} attempts",
            self.attempts
        ))
    }

    /// PARAM_SET, confirmed by the echo; returns the value the plant reports.
    pub async fn set_param(&self, name: &str, value: f32) -> anyhow::Result<f32> {
        let (_, kind) = self.read_param(name).await?;
        let request = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: self.autopilot.system_id,
            target_component: self.autopilot.component_id,
            param_id: param_id(name)?,
            param_type: kind,
        });
        let mut sub = self.link.subscribe();
        for _ in 0..self.attempts {
            self.link.send(GCS, &request).await?;
            if let Some((echo, _)) = self.param_value(&mut sub, name).await? {
                return Ok(echo);
            }
        }
        Err(anyhow!(
            "parameter {name}: no PARAM_VALUE echo from the plant after {} attempts",
            self.attempts
        ))
    }

    async fn param_value(
        &self,
        sub: &mut crate::link::Subscription,
        name: &str,
    ) -> Result<Option<(f32, MavParamType)>, LinkError> {
        let deadline = Instant::now() + self.reply_timeout;
        sub.wait_for(deadline, |f| match &f.msg {
            MavMessage::PARAM_VALUE(d)
                if f.source() == self.autopilot && name_of(&d.param_id) == name =>
            {
                Some((d.param_value, d.param_type))
            }
            _ => None,
        })
        .await
    }
}
