//! Set-up shared by the integration tests: the shipped configuration, scratch directories, a FIFO
//! whose reader stalls. Each test crate uses part of it (`mod common;`).
#![allow(dead_code)]

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;

use rovctl::actuation::{Actuation, T200Curves, ThrusterGeometry};
use rovctl::config::actuation::{self, ActuationConfig};

/// The embedded `thrusters.toml` with its T200 tables.
pub fn shipped_actuation() -> ActuationConfig {
    actuation::load(None).expect("shipped thrusters.toml loads")
}

/// The shipped thruster geometry.
pub fn shipped_geometry() -> ThrusterGeometry {
    shipped_actuation().geometry
}

/// The shipped T200 curves.
pub fn shipped_curves() -> T200Curves {
    shipped_actuation().curves
}

/// The whole shipped τ → PWM chain.
pub fn shipped_chain() -> Actuation {
    shipped_actuation()
        .build()
        .expect("shipped actuation builds")
}

/// A fresh, empty directory under the system temp dir, `<prefix>-<pid>-<name>`, removed when the guard
/// drops (kept when the test panics, for its files).
pub fn test_dir(prefix: &str, name: &str) -> TestDir {
    let dir = std::env::temp_dir().join(format!("{prefix}-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    TestDir(dir)
}

/// A scratch directory that removes itself (see [`test_dir`]).
pub struct TestDir(PathBuf);

impl std::ops::Deref for TestDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TestDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = fs::remove_dir_all(&self.0);
        }
    }
}

/// A FIFO whose reader opens it at once and then reads nothing until [`StalledFifo::release`]: a
/// writer into it gets stuck once the pipe is full.
pub struct StalledFifo {
    pub path: PathBuf,
    go: mpsc::Sender<()>,
    reader: JoinHandle<u64>,
}

impl StalledFifo {
    /// `dir/name` as a FIFO with its stalled reader; `None` where `mkfifo` is not available.
    pub fn create(dir: &std::path::Path, name: &str) -> Option<Self> {
        let path = dir.join(name);
        let made = std::process::Command::new("mkfifo").arg(&path).status();
        if !made.map(|s| s.success()).unwrap_or(false) {
            eprintln!("mkfifo not available: skipping");
            return None;
        }
        let (go, go_rx) = mpsc::channel::<()>();
        let reader_path = path.clone();
        let reader = std::thread::spawn(move || {
            let mut f = fs::File::open(&reader_path).unwrap(); // pairs with the writer's open
            go_rx.recv().unwrap(); // read nothing until the test has filled everything
            let mut all = Vec::new();
            f.read_to_end(&mut all).unwrap();
            all.len() as u64
        });
        Some(Self { path, go, reader })
    }

    /// Lets the reader drain the FIFO (to its end: until the writer closes it).
    pub fn release(&self) {
        self.go.send(()).unwrap();
    }

    /// Waits for the released reader; the bytes it read.
    pub fn join(self) -> u64 {
        self.reader.join().unwrap()
    }
}
