//! Telemetry scheduling: one interval per streamed message, in simulated time.
//!
//! Rates change through `MAV_CMD_SET_MESSAGE_INTERVAL` (param2 µs: 0 = default, −1 = off, > 0 interval)
//! or the older `REQUEST_DATA_STREAM` (a stream group at a rate in Hz, start_stop 0 = off). As on an
//! ArduPilot link, one table is shared by every client. Due times advance by whole intervals, so the mean
//! rate is exact and the jitter is at most one physics step.

// REQUEST_DATA_STREAM and its stream groups are deprecated in MAVLink but ArduSub (and QGroundControl,
// MAVProxy, pymavlink's examples) still use them, so the plant implements them.
#![allow(deprecated)]

use crate::config::sim::StreamRates;
use mavlink::dialects::ardupilotmega::MavDataStream;

/// Message ids the plant streams.
pub mod id {
    pub const HEARTBEAT: u32 = 0;
    pub const SYS_STATUS: u32 = 1;
    pub const SYSTEM_TIME: u32 = 2;
    pub const SCALED_PRESSURE: u32 = 29;
    pub const ATTITUDE: u32 = 30;
    pub const LOCAL_POSITION_NED: u32 = 32;
    pub const GLOBAL_POSITION_INT: u32 = 33;
    pub const SERVO_OUTPUT_RAW: u32 = 36;
    pub const RC_CHANNELS: u32 = 65;
    pub const VFR_HUD: u32 = 74;
    pub const SCALED_PRESSURE2: u32 = 137;
    pub const BATTERY_STATUS: u32 = 147;
    pub const AUTOPILOT_VERSION: u32 = 148;
}

/// Every streamable message in a fixed order (also the order of emission within one step).
pub const STREAMED: [u32; 12] = [
    id::HEARTBEAT,
    id::SYS_STATUS,
    id::SYSTEM_TIME,
    id::SCALED_PRESSURE,
    id::ATTITUDE,
    id::LOCAL_POSITION_NED,
    id::GLOBAL_POSITION_INT,
    id::SERVO_OUTPUT_RAW,
    id::RC_CHANNELS,
    id::VFR_HUD,
    id::SCALED_PRESSURE2,
    id::BATTERY_STATUS,
];

/// ArduPilot's stream groups (SRn_ parameters) for REQUEST_DATA_STREAM.
pub fn group(stream: MavDataStream) -> &'static [u32] {
    use MavDataStream::*;
    match stream {
        MAV_DATA_STREAM_RAW_SENSORS => &[id::SCALED_PRESSURE, id::SCALED_PRESSURE2],
        MAV_DATA_STREAM_EXTENDED_STATUS => &[id::SYS_STATUS],
        MAV_DATA_STREAM_RC_CHANNELS => &[id::SERVO_OUTPUT_RAW, id::RC_CHANNELS],
        MAV_DATA_STREAM_POSITION => &[id::GLOBAL_POSITION_INT, id::LOCAL_POSITION_NED],
        MAV_DATA_STREAM_EXTRA1 => &[id::ATTITUDE],
        MAV_DATA_STREAM_EXTRA2 => &[id::VFR_HUD],
        MAV_DATA_STREAM_EXTRA3 => &[id::BATTERY_STATUS, id::SYSTEM_TIME],
        // ALL is every group; RAW_CONTROLLER carries nothing ArduSub streams here.
        MAV_DATA_STREAM_ALL | MAV_DATA_STREAM_RAW_CONTROLLER => &[],
    }
}

/// The groups REQUEST_DATA_STREAM's MAV_DATA_STREAM_ALL covers.
pub const ALL_GROUPS: [MavDataStream; 7] = [
    MavDataStream::MAV_DATA_STREAM_RAW_SENSORS,
    MavDataStream::MAV_DATA_STREAM_EXTENDED_STATUS,
    MavDataStream::MAV_DATA_STREAM_RC_CHANNELS,
    MavDataStream::MAV_DATA_STREAM_POSITION,
    MavDataStream::MAV_DATA_STREAM_EXTRA1,
    MavDataStream::MAV_DATA_STREAM_EXTRA2,
    MavDataStream::MAV_DATA_STREAM_EXTRA3,
];

#[derive(Debug, Clone, Copy, PartialEq)]
struct Stream {
    id: u32,
    default_us: Option<u64>,
    interval_us: Option<u64>,
    next_due_us: u64,
}

/// Why an interval request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntervalError {
    /// The plant does not stream this message.
    NotStreamed,
    /// The interval is not −1, 0 or positive.
    BadInterval,
}

/// The stream table.
#[derive(Debug, Clone, PartialEq)]
pub struct Streams {
    streams: Vec<Stream>,
}

fn interval_for_hz(hz: f64) -> Option<u64> {
    (hz > 0.0).then(|| (1e6 / hz).round() as u64)
}

impl Streams {
    /// The default rates of `sim.toml`, first due at `now_us`.
    pub fn new(rates: &StreamRates, now_us: u64) -> Self {
        let hz = |id: u32| match id {
            id::HEARTBEAT => rates.heartbeat_hz,
            id::SYS_STATUS => rates.sys_status_hz,
            id::SYSTEM_TIME => rates.system_time_hz,
            id::SCALED_PRESSURE => rates.scaled_pressure_hz,
            id::ATTITUDE => rates.attitude_hz,
            id::LOCAL_POSITION_NED => rates.local_position_ned_hz,
            id::GLOBAL_POSITION_INT => rates.global_position_int_hz,
            id::SERVO_OUTPUT_RAW => rates.servo_output_raw_hz,
            id::RC_CHANNELS => rates.rc_channels_hz,
            id::VFR_HUD => rates.vfr_hud_hz,
            id::SCALED_PRESSURE2 => rates.scaled_pressure2_hz,
            id::BATTERY_STATUS => rates.battery_status_hz,
            _ => 0.0,
        };
        let streams = STREAMED
            .iter()
            .map(|&id| {
                let default_us = interval_for_hz(hz(id));
                Stream {
                    id,
                    default_us,
                    interval_us: default_us,
                    next_due_us: now_us,
                }
            })
            .collect();
        Streams { streams }
    }

    fn find(&mut self, id: u32) -> Option<&mut Stream> {
        self.streams.iter_mut().find(|s| s.id == id)
    }

    /// Present interval of `id` (µs); `None` = off; `Err` = not streamed.
    pub fn interval_us(&self, id: u32) -> Result<Option<u64>, IntervalError> {
        self.streams
            .iter()
            .find(|s| s.id == id)
            .map(|s| s.interval_us)
            .ok_or(IntervalError::NotStreamed)
    }

    /// SET_MESSAGE_INTERVAL semantics: −1 off, 0 default, > 0 interval (µs).
    pub fn set_interval(
        &mut self,
        id: u32,
        interval_us: f64,
        now_us: u64,
    ) -> Result<(), IntervalError> {
        let s = self.find(id).ok_or(IntervalError::NotStreamed)?;
        let interval = if interval_us == -1.0 {
            None
        } else if interval_us == 0.0 {
            s.default_us
        } else if interval_us.is_finite() && interval_us >= 1.0 {
            Some(interval_us.round() as u64)
        } else {
            return Err(IntervalError::BadInterval);
        };
        s.interval_us = interval;
        if let Some(i) = interval {
            // param2 is any float from the wire: an absurd interval saturates (never due), never wraps.
            s.next_due_us = now_us.saturating_add(i);
        }
        Ok(())
    }

    /// REQUEST_DATA_STREAM: a group (or all) at `rate_hz`, or off when `start` is false.
    pub fn request_data_stream(
        &mut self,
        stream: MavDataStream,
        rate_hz: u16,
        start: bool,
        now_us: u64,
    ) {
        if start && rate_hz == 0 {
            return;
        }
        let interval = if start { 1e6 / rate_hz as f64 } else { -1.0 };
        let groups: &[MavDataStream] = if stream == MavDataStream::MAV_DATA_STREAM_ALL {
            &ALL_GROUPS
        } else {
            std::slice::from_ref(&stream)
        };
        for &g in groups {
            for &id in group(g) {
                // Every id in a group is streamed, so this cannot fail.
                let _ = self.set_interval(id, interval, now_us);
            }
        }
    }

    /// Calls `emit(id)` for every message due at `now_us` and advances its due time.
    pub fn due(&mut self, now_us: u64, mut emit: impl FnMut(u32)) {
        for s in &mut self.streams {
            let Some(interval) = s.interval_us else {
                continue;
            };
            if now_us < s.next_due_us {
                continue;
            }
            emit(s.id);
            s.next_due_us = s.next_due_us.saturating_add(interval);
            if s.next_due_us <= now_us {
                // Fell more than an interval behind (a pause, a reboot): restart from now.
                s.next_due_us = now_us.saturating_add(interval);
            }
        }
    }

    /// All defaults again, first due at `now_us` (a reboot).
    pub fn reset(&mut self, now_us: u64) {
        for s in &mut self.streams {
            s.interval_us = s.default_us;
            s.next_due_us = now_us;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::sim::SimConfig;

    fn streams() -> Streams {
        Streams::new(&SimConfig::builtin().unwrap().streams, 0)
    }

    fn count(s: &mut Streams, id_: u32, until_us: u64, step_us: u64) -> usize {
        let mut n = 0;
        let mut t = 0;
        while t < until_us {
            s.due(t, |i| n += usize::from(i == id_));
            t += step_us;
        }
        n
    }

    #[test]
    fn default_rates_give_the_right_counts() {
        let mut s = streams();
        // 10 s at 2.5 ms steps: ATTITUDE 10 Hz → 100, HEARTBEAT 1 Hz → 10.
        assert_eq!(count(&mut s.clone(), id::ATTITUDE, 10_000_000, 2_500), 100);
        assert_eq!(count(&mut s, id::HEARTBEAT, 10_000_000, 2_500), 10);
    }

    #[test]
    fn set_interval_off_default_and_custom() {
        let mut s = streams();
        s.set_interval(id::ATTITUDE, 20_000.0, 0).unwrap();
        // First one interval after the request, then every 20 ms: 20, 40, … 980 ms in [0, 1 s).
        assert_eq!(count(&mut s.clone(), id::ATTITUDE, 1_000_000, 2_500), 49);
        s.set_interval(id::ATTITUDE, -1.0, 0).unwrap();
        assert_eq!(s.interval_us(id::ATTITUDE), Ok(None));
        s.set_interval(id::ATTITUDE, 0.0, 0).unwrap();
        assert_eq!(s.interval_us(id::ATTITUDE), Ok(Some(100_000)));
        assert_eq!(
            s.set_interval(9999, 1.0, 0),
            Err(IntervalError::NotStreamed)
        );
        assert_eq!(
            s.set_interval(id::ATTITUDE, -5.0, 0),
            Err(IntervalError::BadInterval)
        );
    }

    #[test]
    fn an_absurd_interval_from_the_wire_means_never_not_every_step() {
        // SET_MESSAGE_INTERVAL's param2 is a float: 1e30 µs saturates the u64 interval. The due time
        // must saturate too; wrapping around would make the stream due on every physics step.
        let mut s = streams();
        let start_us = 1_000_000;
        s.set_interval(id::ATTITUDE, 1e30, start_us).unwrap();
        let mut n = 0;
        for k in 0..400u64 {
            s.due(start_us + 2_500 * k, |i| {
                n += usize::from(i == id::ATTITUDE)
            });
        }
        assert_eq!(n, 0);
    }

    #[test]
    fn request_data_stream_sets_groups() {
        let mut s = streams();
        s.request_data_stream(MavDataStream::MAV_DATA_STREAM_RC_CHANNELS, 10, true, 0);
        assert_eq!(s.interval_us(id::SERVO_OUTPUT_RAW), Ok(Some(100_000)));
        s.request_data_stream(MavDataStream::MAV_DATA_STREAM_ALL, 0, false, 0);
        assert_eq!(s.interval_us(id::ATTITUDE), Ok(None));
        assert_eq!(s.interval_us(id::HEARTBEAT), Ok(Some(1_000_000)));
    }
}
