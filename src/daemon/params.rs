//! The autopilot parameters rovctl changes, and the order it changes them in.
//!
//! Start-up: read the originals of every parameter it will change (SERVOn_FUNCTION of the eight thruster
//! outputs), write them to the state file, *then* set the output mode's functions, each confirmed by its
//! PARAM_VALUE echo. A state file left by an earlier crash is restored first and kept: its originals
//! are the truth (the autopilot still carries the crashed daemon's values). Shutdown, hand-over and
//! `rovctl neutral` put the originals back, each confirmed.

use std::path::Path;
use std::time::Duration;

use tokio::time::Instant;

use super::state_file::{self, SavedParam, SavedState};
use crate::actuation::ALL_NEUTRAL_US;
use crate::config::daemon::OutputMode;
use crate::link::ardusub::rc_override;
use crate::link::{ArduSubSession, ChannelMap, Ident, Link, LinkError};

/// Output channels (1-based) of the eight thrusters: thruster k drives output k + 1 (the actuation
/// geometry is sorted by channel and validated to use channels 1..8).
pub const THRUSTER_CHANNELS: [u8; 8] = [1, 2, 3, 4, 5, 6, 7, 8];

/// Name of the function parameter of output `channel` (1-based).
pub fn servo_function(channel: u8) -> String {
    format!("SERVO{channel}_FUNCTION")
}

/// (parameter, value) pairs that put the thruster outputs in `mode`.
pub fn mode_params(mode: OutputMode) -> Vec<(String, f32)> {
    THRUSTER_CHANNELS
        .iter()
        .enumerate()
        .map(|(k, &ch)| (servo_function(ch), mode.servo_function(k)))
        .collect()
}

/// The parameters a [`SavedState`] would put back.
pub fn originals(saved: &SavedState) -> Vec<(String, f32)> {
    saved
        .params
        .iter()
        .map(|p| (p.name.clone(), p.value))
        .collect()
}

/// The system id ArduSub accepts overrides from: MAV_GCS_SYSID, or SYSID_MYGCS on older firmware.
pub async fn gcs_sysid(session: &ArduSubSession) -> Result<u8, LinkError> {
    let mut errors = Vec::new();
    for name in ["MAV_GCS_SYSID", "SYSID_MYGCS"] {
        match session.read_param(name).await {
            Ok(v) if v.fract() == 0.0 && (1.0..=255.0).contains(&v) => {
                tracing::info!("overrides go out as system {v} ({name})");
                return Ok(v as u8);
            }
            Ok(v) => {
                return Err(LinkError::Param {
                    name: name.into(),
                    reason: format!("{v} is not a system id in 1..=255"),
                })
            }
            Err(e) => errors.push(e.to_string()),
        }
    }
    Err(LinkError::Param {
        name: "MAV_GCS_SYSID / SYSID_MYGCS".into(),
        reason: format!(
            "neither answered ({}); ArduSub accepts RC overrides only from that system id, so \
             rovctl cannot drive the thrusters",
            errors.join("; ")
        ),
    })
}

/// Save the originals (or take them from an earlier crash's state file, after restoring them).
pub async fn save_originals(
    session: &ArduSubSession,
    path: &Path,
    autopilot: &str,
    gcs_sysid: u8,
) -> Result<SavedState, String> {
    let earlier = state_file::read(path).map_err(|e| {
        format!("{e}; fix or remove it after checking the SERVOn_FUNCTION values by hand")
    })?;
    if let Some(saved) = earlier {
        tracing::warn!(
            "state file {} from an earlier run: restoring its original parameters first",
            path.display()
        );
        session
            .set_params_confirmed(&originals(&saved))
            .await
            .map_err(|e| format!("restoring the earlier run's parameters: {e}"))?;
        return Ok(saved);
    }
    let names: Vec<String> = THRUSTER_CHANNELS
        .iter()
        .map(|&c| servo_function(c))
        .collect();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let values = session
        .read_params(&refs)
        .await
        .map_err(|e| format!("reading the parameters to save: {e}"))?;
    let saved = SavedState {
        version: state_file::VERSION,
        autopilot: autopilot.to_owned(),
        gcs_sysid,
        channels: THRUSTER_CHANNELS,
        params: values
            .into_iter()
            .map(|(name, value)| SavedParam { name, value })
            .collect(),
    };
    state_file::write(path, &saved).map_err(|e| e.to_string())?;
    tracing::info!(
        "saved {} to {}",
        saved
            .params
            .iter()
            .map(|p| format!("{}={}", p.name, p.value))
            .collect::<Vec<_>>()
            .join(" "),
        path.display()
    );
    Ok(saved)
}

/// Send neutral (1500 µs ×8) every `period` for at least `hold_s`, as (`gcs_sysid`, `component_id`).
pub async fn hold_neutral(
    link: &Link,
    from: Ident,
    autopilot: Ident,
    hold_s: f64,
    period: Duration,
) -> Result<(), LinkError> {
    let msg = rc_override(autopilot, &ChannelMap::identity(), &ALL_NEUTRAL_US)?;
    let until = Instant::now() + Duration::from_secs_f64(hold_s);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut last_err = None;
    loop {
        tick.tick().await;
        if let Err(e) = link.send(from, &msg).await {
            last_err = Some(e);
        }
        if Instant::now() >= until {
            break;
        }
    }
    match last_err {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Put the saved parameters back (each confirmed) and remove the state file.
pub async fn restore(
    session: &ArduSubSession,
    saved: &SavedState,
    path: &Path,
) -> Result<(), String> {
    session
        .set_params_confirmed(&originals(saved))
        .await
        .map_err(|e| {
            format!(
                "restoring parameters: {e}; the state file {} is kept for `rovctl neutral`",
                path.display()
            )
        })?;
    tracing::info!(
        "restored {}",
        saved
            .params
            .iter()
            .map(|p| format!("{}={}", p.name, p.value))
            .collect::<Vec<_>>()
            .join(" ")
    );
    state_file::remove(path).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_params_cover_the_eight_outputs() {
        let p = mode_params(OutputMode::Deadman);
        assert_eq!(p.len(), 8);
        assert_eq!(p[0], ("SERVO1_FUNCTION".to_string(), 94.0));
        assert_eq!(p[7], ("SERVO8_FUNCTION".to_string(), 101.0));
        let p = mode_params(OutputMode::Passthrough);
        assert_eq!(p[3], ("SERVO4_FUNCTION".to_string(), 54.0));
    }
}
