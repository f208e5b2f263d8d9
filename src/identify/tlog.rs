//! A `.tlog` (rovctl's, MAVProxy's, QGroundControl's) as a [`Recording`]: ATTITUDE (φ θ ψ p q r),
//! LOCAL_POSITION_NED (NED velocity, rotated into the body with the attitude), SERVO_OUTPUT_RAW (the
//! PWMs the outputs gave, held between samples) and SYS_STATUS (battery voltage), resampled onto a
//! uniform grid at `resample_hz` between the first and last ATTITUDE.

use std::path::Path;

use mavlink::{MavlinkVersion, Message};
use nalgebra::{Vector3, Vector6};

use super::recording::{empty, Available, Recording, SourceKind};
use super::IdentifyError;
use crate::actuation::N_THRUSTERS;
use crate::link::MavMessage;
use crate::model::rotation_zyx;
use crate::telemetry::TlogReader;

/// Time-stamped samples of one signal.
type Track<const N: usize> = Vec<(f64, [f64; N])>;

#[derive(Default)]
struct Tracks {
    attitude: Track<6>,
    velocity_ned: Track<3>,
    position_ned: Track<3>,
    pwm: Track<N_THRUSTERS>,
    voltage: Track<1>,
}

/// Reads `path` and resamples at `resample_hz`.
pub fn read_tlog_at(path: &Path, resample_hz: f64) -> Result<Recording, IdentifyError> {
    let name = path.display().to_string();
    let err = |message: String| IdentifyError::Read {
        source_name: name.clone(),
        message,
    };
    let reader = TlogReader::open(path).map_err(|e| err(e.to_string()))?;
    let mut tracks = Tracks::default();
    for entry in reader {
        let entry = entry.map_err(|e| err(e.to_string()))?;
        if let Some(msg) = parse_frame(&entry.frame) {
            collect(&mut tracks, entry.time_us as f64 * 1e-6, msg);
        }
    }
    Ok(resample(&name, &tracks, resample_hz))
}

/// Reads `path` at the default grid of 20 Hz (the daemon's control rate).
pub fn read_tlog(path: &Path) -> Result<Recording, IdentifyError> {
    read_tlog_at(path, 20.0)
}

/// The message in one recorded frame (checksum not checked: the recorder wrote what it had accepted or
/// sent); `None` for a frame this dialect does not know.
fn parse_frame(frame: &[u8]) -> Option<MavMessage> {
    match *frame.first()? {
        0xFD if frame.len() >= 10 => {
            let len = usize::from(frame[1]);
            let id = u32::from(frame[7]) | u32::from(frame[8]) << 8 | u32::from(frame[9]) << 16;
            MavMessage::parse(MavlinkVersion::V2, id, frame.get(10..10 + len)?).ok()
        }
        0xFE if frame.len() >= 6 => {
            let len = usize::from(frame[1]);
            MavMessage::parse(
                MavlinkVersion::V1,
                u32::from(frame[5]),
                frame.get(6..6 + len)?,
            )
            .ok()
        }
        _ => None,
    }
}

fn collect(t: &mut Tracks, time_s: f64, msg: MavMessage) {
    match msg {
        MavMessage::ATTITUDE(d) => t.attitude.push((
            time_s,
            [
                d.roll,
                d.pitch,
                d.yaw,
                d.rollspeed,
                d.pitchspeed,
                d.yawspeed,
            ]
            .map(f64::from),
        )),
        MavMessage::LOCAL_POSITION_NED(d) => {
            t.velocity_ned
                .push((time_s, [d.vx, d.vy, d.vz].map(f64::from)));
            t.position_ned
                .push((time_s, [d.x, d.y, d.z].map(f64::from)));
        }
        MavMessage::SERVO_OUTPUT_RAW(d) if d.port == 0 => t.pwm.push((
            time_s,
            [
                d.servo1_raw,
                d.servo2_raw,
                d.servo3_raw,
                d.servo4_raw,
                d.servo5_raw,
                d.servo6_raw,
                d.servo7_raw,
                d.servo8_raw,
            ]
            .map(f64::from),
        )),
        // 0 mV and u16::MAX are "unknown" on the wire.
        MavMessage::SYS_STATUS(d) if d.voltage_battery > 0 && d.voltage_battery < u16::MAX => t
            .voltage
            .push((time_s, [f64::from(d.voltage_battery) * 1e-3])),
        _ => {}
    }
}

/// Linear interpolation in `track` at `t` (held at the ends); `None` for an empty track.
fn linear<const N: usize>(track: &Track<N>, cursor: &mut usize, t: f64) -> Option<[f64; N]> {
    let n = track.len();
    if n == 0 {
        return None;
    }
    while *cursor + 1 < n && track[*cursor + 1].0 <= t {
        *cursor += 1;
    }
    let (t0, a) = track[*cursor];
    match track.get(*cursor + 1) {
        Some(&(t1, b)) if t >= t0 && t1 > t0 => {
            let w = (t - t0) / (t1 - t0);
            Some(std::array::from_fn(|i| a[i] + w * (b[i] - a[i])))
        }
        _ => Some(a),
    }
}

/// The last sample at or before `t` (zero-order hold, what an output does between updates).
fn held<const N: usize>(track: &Track<N>, cursor: &mut usize, t: f64) -> Option<[f64; N]> {
    let n = track.len();
    while *cursor + 1 < n && track[*cursor + 1].0 <= t {
        *cursor += 1;
    }
    track.get(*cursor).filter(|s| s.0 <= t).map(|s| s.1)
}

fn resample(name: &str, tr: &Tracks, hz: f64) -> Recording {
    let available = Available {
        velocity: [
            !tr.velocity_ned.is_empty(),
            !tr.velocity_ned.is_empty(),
            !tr.velocity_ned.is_empty(),
            !tr.attitude.is_empty(),
            !tr.attitude.is_empty(),
            !tr.attitude.is_empty(),
        ],
        attitude: !tr.attitude.is_empty(),
        pwm: !tr.pwm.is_empty(),
        voltage: !tr.voltage.is_empty(),
        depth: !tr.position_ned.is_empty(),
    };
    let mut rec = empty(name, SourceKind::Tlog, available);
    let (Some(first), Some(last)) = (tr.attitude.first(), tr.attitude.last()) else {
        return rec;
    };
    let t0 = first.0;
    let steps = ((last.0 - t0) * hz).floor() as usize;
    let mut cur = [0usize; 5];
    for k in 0..=steps {
        let t = t0 + k as f64 / hz;
        let Some(att) = linear(&tr.attitude, &mut cur[0], t) else {
            break;
        };
        let v_ned = linear(&tr.velocity_ned, &mut cur[1], t).unwrap_or([0.0; 3]);
        let p_ned = linear(&tr.position_ned, &mut cur[2], t).unwrap_or([0.0; 3]);
        // An absent signal is zeros (the DOFs needing it are refused by `Recording::require`); a present
        // one with no sample yet at this time skips the grid point.
        let pwm = match (available.pwm, held(&tr.pwm, &mut cur[3], t)) {
            (false, _) => [0.0; N_THRUSTERS],
            (true, Some(p)) => p,
            (true, None) => continue,
        };
        let volt = match (available.voltage, linear(&tr.voltage, &mut cur[4], t)) {
            (false, _) => [0.0],
            (true, Some(v)) => v,
            (true, None) => continue,
        };
        let r = rotation_zyx(att[0], att[1], att[2]);
        let v_body = r.transpose() * Vector3::from(v_ned);
        rec.t_s.push(t - t0);
        rec.nu.push(Vector6::new(
            v_body.x, v_body.y, v_body.z, att[3], att[4], att[5],
        ));
        rec.eta.push(Vector6::new(
            p_ned[0], p_ned[1], p_ned[2], att[0], att[1], att[2],
        ));
        rec.pwm_us.push(pwm);
        rec.voltage_v.push(volt[0]);
    }
    rec
}
