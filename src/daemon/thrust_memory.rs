//! The thrust-effectiveness estimate κ̂ kept between runs (`effectiveness.json` beside the state file).
//!
//! κ̂ is learnt from moves only (`control::effectiveness`: holding a setpoint teaches it nothing), so a
//! daemon that starts afresh flies on the T200 tables until the vehicle has moved: a vehicle whose thrust
//! per newton is half the tables' then holds station in a current with a slow, lightly damped swing
//! (the robustness grid's effectiveness-0.5 point: 0.084 m RMS cold, 0.036 m with its factor known), and
//! a `systemctl restart` under water throws away what the dive taught. The last κ̂ is therefore saved
//! whenever it moves by more than [`SAVE_CHANGE`] (at most every [`SAVE_INTERVAL_S`]) and read at
//! start-up as the estimate's `initial`
//! (the value it starts from and its ridge pulls towards), if it is younger than
//! `control.effectiveness_memory_h` and was learnt with the same vehicle file. A payload changed since
//! is corrected by the next move, as a wrong `initial` is (tests/effectiveness.rs).
//!
//! A missing file is no memory; an unreadable, foreign, stale or out-of-range one is not used and says
//! why in the log (the field and the allowed range). Nothing here runs in the 20 Hz step: the core only
//! offers the factors ([`Offer`]); the I/O shell writes them off the loop.

use std::path::{Path, PathBuf};

use super::state_file::{unix_now_s, write_atomic};

/// Relative change of any factor since the last save that makes a new one.
pub const SAVE_CHANGE: f64 = 0.01;
/// Least time between two saves (s): while a move teaches it, κ̂ changes every cycle, and an SD card
/// need not take an fsync'd file 20 times a second (nor two writers race for the temporary file).
pub const SAVE_INTERVAL_S: f64 = 10.0;

/// The saved file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedThrust {
    pub version: u32,
    /// κ̂ of surge and sway, heave, yaw.
    pub kappa: [f64; 3],
    /// The vehicle file's `name` it was learnt with.
    pub vehicle: String,
    pub saved_unix_s: f64,
}

/// The file that keeps κ̂ for a state file at `state_file`: `effectiveness.json` in the same directory.
pub fn saved_path(state_file: &Path) -> PathBuf {
    state_file.with_file_name("effectiveness.json")
}

/// Why a saved file is not used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NotUsed {
    #[error("{0}")]
    Unreadable(String),
    #[error("learnt with the vehicle \"{saved}\", the vehicle file is now \"{now}\"")]
    OtherVehicle { saved: String, now: String },
    #[error("{age_h:.1} h old, older than control.effectiveness_memory_h = {max_h} h")]
    Stale { age_h: f64, max_h: f64 },
    #[error(
        "saved {ahead_h:.1} h after the system clock's now (a clock set back: its age is unknown)"
    )]
    FromTheFuture { ahead_h: f64 },
    #[error("kappa[{index}] = {value} is outside the estimate's range [{min}, {max}] (mpc.toml [effectiveness] range)")]
    OutOfRange {
        index: usize,
        value: f64,
        min: f64,
        max: f64,
    },
}

/// The saved κ̂ if it may be used: learnt with `vehicle`, at most `max_age_h` old, every factor finite
/// and within `[min, max]`. `Ok(None)`: no file.
pub fn read_saved(
    path: &Path,
    vehicle: &str,
    max_age_h: f64,
    (min, max): (f64, f64),
    now_unix_s: f64,
) -> Result<Option<[f64; 3]>, NotUsed> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(NotUsed::Unreadable(e.to_string())),
    };
    let saved: SavedThrust =
        serde_json::from_str(&text).map_err(|e| NotUsed::Unreadable(e.to_string()))?;
    if saved.vehicle != vehicle {
        return Err(NotUsed::OtherVehicle {
            saved: saved.vehicle,
            now: vehicle.to_owned(),
        });
    }
    let age_h = (now_unix_s - saved.saved_unix_s) / 3600.0;
    if age_h < 0.0 {
        return Err(NotUsed::FromTheFuture { ahead_h: -age_h });
    }
    if age_h.is_nan() || age_h > max_age_h {
        return Err(NotUsed::Stale {
            age_h,
            max_h: max_age_h,
        });
    }
    for (index, &value) in saved.kappa.iter().enumerate() {
        if !(value.is_finite() && (min..=max).contains(&value)) {
            return Err(NotUsed::OutOfRange {
                index,
                value,
                min,
                max,
            });
        }
    }
    Ok(Some(saved.kappa))
}

/// Writes κ̂ atomically (a temporary file, fsync'd, renamed over the old one).
pub fn write_saved(path: &Path, kappa: [f64; 3], vehicle: &str) -> std::io::Result<()> {
    let saved = SavedThrust {
        version: 1,
        kappa,
        vehicle: vehicle.to_owned(),
        saved_unix_s: unix_now_s(),
    };
    let text = serde_json::to_string_pretty(&saved).map_err(std::io::Error::other)?;
    write_atomic(path, &text)
}

/// What the core offers to save: κ̂ when it has moved by more than [`SAVE_CHANGE`] since the last
/// offer (or the value the run started from), at most every [`SAVE_INTERVAL_S`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offer {
    last: [f64; 3],
    last_at_s: Option<f64>,
}

impl Offer {
    /// Starting from the factors the run started with (saved or configured).
    pub fn new(initial: [f64; 3]) -> Self {
        Self {
            last: initial,
            last_at_s: None,
        }
    }

    /// `kappa` if any factor differs from the last offer by more than [`SAVE_CHANGE`] of it and the
    /// last offer is at least [`SAVE_INTERVAL_S`] before `now_s`.
    pub fn take(&mut self, kappa: [f64; 3], now_s: f64) -> Option<[f64; 3]> {
        if self.last_at_s.is_some_and(|t| now_s - t < SAVE_INTERVAL_S) {
            return None;
        }
        let moved = kappa
            .iter()
            .zip(&self.last)
            .any(|(k, l)| k.is_finite() && (k - l).abs() > SAVE_CHANGE * l.abs());
        moved.then(|| {
            self.last = kappa;
            self.last_at_s = Some(now_s);
            kappa
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RANGE: (f64, f64) = (0.4, 16.0);

    #[test]
    fn round_trip_and_the_reasons_a_file_is_not_used() {
        let dir = std::env::temp_dir().join(format!("rovctl-thrust-{}", std::process::id()));
        let path = saved_path(&dir.join("state.json"));
        assert_eq!(path.file_name().unwrap(), "effectiveness.json");
        let now = unix_now_s();
        assert_eq!(read_saved(&path, "set A", 24.0, RANGE, now), Ok(None));
        write_saved(&path, [1.2, 2.77, 1.0], "set A").unwrap();
        assert_eq!(
            read_saved(&path, "set A", 24.0, RANGE, now + 60.0),
            Ok(Some([1.2, 2.77, 1.0]))
        );
        assert!(matches!(
            read_saved(&path, "identified", 24.0, RANGE, now),
            Err(NotUsed::OtherVehicle { .. })
        ));
        let stale = read_saved(&path, "set A", 24.0, RANGE, now + 25.0 * 3600.0);
        assert!(matches!(stale, Err(NotUsed::Stale { .. })), "{stale:?}");
        // A factor outside the estimate's range names its index and the range.
        write_saved(&path, [1.0, 20.0, 1.0], "set A").unwrap();
        let err = read_saved(&path, "set A", 24.0, RANGE, unix_now_s()).unwrap_err();
        assert!(err.to_string().contains("kappa[1] = 20"), "{err}");
        assert!(err.to_string().contains("[0.4, 16]"), "{err}");
        std::fs::write(&path, "{ not json").unwrap();
        assert!(matches!(
            read_saved(&path, "set A", 24.0, RANGE, unix_now_s()),
            Err(NotUsed::Unreadable(_))
        ));
        // A file from the future (a clock set back) is not trusted either.
        write_saved(&path, [1.0, 2.0, 1.0], "set A").unwrap();
        assert!(matches!(
            read_saved(&path, "set A", 24.0, RANGE, unix_now_s() - 3600.0),
            Err(NotUsed::FromTheFuture { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn offers_a_change_beyond_one_percent_at_most_every_ten_seconds() {
        let mut offer = Offer::new([1.0, 1.0, 1.0]);
        assert_eq!(offer.take([1.005, 1.0, 1.0], 0.0), None);
        assert_eq!(offer.take([1.0, 1.02, 1.0], 0.0), Some([1.0, 1.02, 1.0]));
        // A further change within the interval waits, and is offered once the interval has passed.
        assert_eq!(offer.take([1.0, 1.5, 1.0], 9.9), None);
        assert_eq!(offer.take([1.0, 1.5, 1.0], 10.0), Some([1.0, 1.5, 1.0]));
        assert_eq!(offer.take([1.0, 1.51, 1.0], 30.0), None);
        assert_eq!(offer.take([f64::NAN, 1.5, 1.0], 40.0), None);
    }
}
