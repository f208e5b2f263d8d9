//! The state file: every ArduSub parameter the daemon is about to change, saved *before* it changes any.
//!
//! `rovctl run` writes it after reading the originals and removes it after restoring them on a clean exit.
//! If the daemon dies without restoring (crash, SIGKILL, OOM, watchdog), the file is still there and
//! `rovctl neutral` (systemd's `ExecStopPost`) reads it, sends neutral and puts the parameters back. A file
//! left by an earlier crash is never overwritten by a new start: the originals in it are the truth.
//!
//! Writes are atomic (temporary file, fsync, rename), so a power cut leaves the old file or the new one.

use std::io::Write;
use std::path::Path;

/// One parameter as it was before the daemon touched it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedParam {
    pub name: String,
    pub value: f32,
}

/// What `rovctl neutral` needs to undo a daemon's changes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedState {
    /// Format version of this file.
    pub version: u32,
    /// The autopilot address the daemon used (`rovctl neutral` uses it unless told otherwise).
    pub autopilot: String,
    /// System id ArduSub accepts overrides from (MAV_GCS_SYSID / SYSID_MYGCS).
    pub gcs_sysid: u8,
    /// Output channels (1..16) of the eight thrusters, in thruster order.
    pub channels: [u8; 8],
    /// The original values, in the order they were read.
    pub params: Vec<SavedParam>,
}

pub const VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum StateFileError {
    #[error("state file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("state file {path} is not a rovctl state file: {message}")]
    Format { path: String, message: String },
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> StateFileError + '_ {
    move |source| StateFileError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Writes `state` to `path` atomically.
pub fn write(path: &Path, state: &SavedState) -> Result<(), StateFileError> {
    let text = serde_json::to_string_pretty(state).map_err(|e| StateFileError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    write_atomic(path, &text).map_err(io_err(path))
}

/// Writes `text` to `path` atomically: a temporary file beside it (`path` with the extension `tmp`),
/// fsync'd, renamed over `path`; the directory is made if missing. The daemon's other small files (the
/// surface pressure, the thrust factor) are written the same way.
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("tmp");
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(text.as_bytes())?;
    file.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// Seconds since the Unix epoch by the system clock (0 if it reads before the epoch).
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Reads the state file; `Ok(None)` when there is none (nothing to restore).
pub fn read(path: &Path) -> Result<Option<SavedState>, StateFileError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_err(path)(e)),
    };
    let state: SavedState = serde_json::from_str(&text).map_err(|e| StateFileError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    if state.version != VERSION {
        return Err(StateFileError::Format {
            path: path.display().to_string(),
            message: format!(
                "version {} (this rovctl reads version {VERSION})",
                state.version
            ),
        });
    }
    Ok(Some(state))
}

/// Removes the state file once everything in it was restored and confirmed.
pub fn remove(path: &Path) -> Result<(), StateFileError> {
    match std::fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(io_err(path)(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> SavedState {
        SavedState {
            version: VERSION,
            autopilot: "udpin:127.0.0.1:14550".into(),
            gcs_sysid: 255,
            channels: [1, 2, 3, 4, 5, 6, 7, 8],
            params: vec![SavedParam {
                name: "SERVO1_FUNCTION".into(),
                value: 33.0,
            }],
        }
    }

    #[test]
    fn round_trip_and_remove() {
        let dir = std::env::temp_dir().join(format!("rovctl-state-{}", std::process::id()));
        let path = dir.join("state.json");
        assert!(read(&path).unwrap().is_none());
        write(&path, &sample()).unwrap();
        assert_eq!(read(&path).unwrap(), Some(sample()));
        remove(&path).unwrap();
        assert!(read(&path).unwrap().is_none());
        remove(&path).unwrap();
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn garbage_is_an_error_not_an_empty_restore() {
        let path =
            std::env::temp_dir().join(format!("rovctl-bad-state-{}.json", std::process::id()));
        std::fs::write(&path, "{\"version\": 1}").unwrap();
        assert!(matches!(read(&path), Err(StateFileError::Format { .. })));
        std::fs::remove_file(path).ok();
    }
}
