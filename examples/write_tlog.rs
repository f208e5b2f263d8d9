//! Write a sample `.tlog` with rovctl's recorder, for `tests/interop/test_tlog.py` to read with pymavlink.
//!
//! ```text
//! cargo run --release --example write_tlog -- target/rovctl-sample.tlog
//! python tests/interop/test_tlog.py target/rovctl-sample.tlog --sample
//! ```
//!
//! The pattern (the Python test recomputes it independently): `CYCLES` control cycles at 20 Hz starting at
//! 2026-01-01T00:00:00Z. Cycle k at t = T0 + k·50 ms records, 1 ms apart: ATTITUDE from the autopilot
//! (1/1, roll = 0.01·k rad, time_boot_ms = 1000 + 50·k), then RC_CHANNELS_OVERRIDE from rovctl
//! (255/191, chan1 = 1500 + k, chan2..8 = 1500); every 20th cycle also a HEARTBEAT from rovctl (1/191, type
//! ONBOARD_CONTROLLER) 2 ms after the cycle start. Before cycle 0, at T0 − 1 ms, a STATUSTEXT from rovctl:
//! "rovctl sample tlog". Frames go through `record_frame` (wire bytes from `write_v2_msg`), `record_raw` and
//! `record_message`, so all three entry points are exercised.

use std::path::PathBuf;
use std::process::ExitCode;

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavMessage, MavModeFlag, MavSeverity, MavState, MavType, ATTITUDE_DATA,
    HEARTBEAT_DATA, RC_CHANNELS_OVERRIDE_DATA, STATUSTEXT_DATA,
};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader};
use rovctl::telemetry::{RecorderSettings, TlogRecorder};

const T0_US: u64 = 1_767_225_600_000_000;
const CYCLE_US: u64 = 50_000;
const CYCLES: u32 = 200;

fn main() -> ExitCode {
    let path = std::env::args_os()
        .nth(1)
        .map_or_else(|| PathBuf::from("target/rovctl-sample.tlog"), PathBuf::from);
    match write(&path) {
        Ok(n) => {
            println!("wrote {n} frames to {}", path.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("write_tlog: {e}");
            ExitCode::FAILURE
        }
    }
}

fn write(path: &std::path::Path) -> Result<u64, Box<dyn std::error::Error>> {
    let autopilot = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let rovctl_gcs = MavHeader {
        system_id: 255,
        component_id: 191,
        sequence: 0,
    };
    let rovctl = MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    };
    // A fresh file each time: keep no rotated copies of earlier samples.
    let settings = RecorderSettings {
        keep_files: 0,
        ..RecorderSettings::default()
    };
    let rec = TlogRecorder::create(path, &settings)?;

    let text = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_INFO,
        text: "rovctl sample tlog".into(),
        ..STATUSTEXT_DATA::DEFAULT
    });
    let mut ok = rec.record_message(T0_US - 1_000, rovctl, &text);

    for k in 0..CYCLES {
        let t = T0_US + u64::from(k) * CYCLE_US;
        let seq = k as u8;
        // received: wire bytes as a transport would hand them over
        let attitude = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 1000 + 50 * k,
            roll: 0.01 * k as f32,
            pitch: 0.0,
            yaw: 0.0,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
        });
        let mut wire = Vec::new();
        mavlink::write_v2_msg(
            &mut wire,
            MavHeader {
                sequence: seq,
                ..autopilot
            },
            &attitude,
        )?;
        ok &= rec.record_frame(t, &wire);

        // sent: a raw frame as given to send_raw
        let pwm = 1500 + k as u16;
        let over = MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
            target_system: 1,
            target_component: 1,
            chan1_raw: pwm,
            chan2_raw: 1500,
            chan3_raw: 1500,
            chan4_raw: 1500,
            chan5_raw: 1500,
            chan6_raw: 1500,
            chan7_raw: 1500,
            chan8_raw: 1500,
            ..RC_CHANNELS_OVERRIDE_DATA::DEFAULT
        });
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(
            MavHeader {
                sequence: seq,
                ..rovctl_gcs
            },
            &over,
        );
        ok &= rec.record_raw(t + 1_000, &MAVLinkMessageRaw::V2(raw));

        if k % 20 == 0 {
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            });
            ok &= rec.record_message(
                t + 2_000,
                MavHeader {
                    sequence: seq,
                    ..rovctl
                },
                &hb,
            );
        }
    }
    let stats = rec.finish()?;
    if !ok || stats.written != stats.queued {
        return Err(format!("records were dropped: {stats:?}").into());
    }
    Ok(stats.written)
}
