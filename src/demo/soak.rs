//! `rovctl demo --mission soak`: is the daemon still the same after an hour?
//!
//! While the survey flies, the demo samples the daemon's resident memory (VmRSS of /proc/PID/status)
//! every few seconds and keeps the step and MPC solve times the daemon reports (NAMED_VALUE_FLOAT
//! `loop_ms`, `solve_ms`). At the end it compares:
//! - memory: the largest RSS after the first minute (or the first quarter of a shorter run) against the
//!   RSS at that moment: it may grow by at most [`RSS_GROWTH_LIMIT_KB`];
//! - timing: p99 of the step time and of the MPC solve time in the first and the last fifth of the run
//!   after that baseline: the last may exceed twice the first by at most 3 ms ([`p99_drift_ok`]);
//! - telemetry: the recorder's files in the telemetry folder: they rotated (more than one file) and
//!   never more than `keep_files` old ones plus the current one per recording.

use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::record::percentile;

/// Largest allowed RSS growth after the baseline (kB).
pub const RSS_GROWTH_LIMIT_KB: u64 = 1024;
/// RSS is sampled this often (wall clock, s).
pub const RSS_PERIOD_S: f64 = 5.0;
/// The baseline: one minute in, or a quarter of a shorter run (wall clock, s).
pub const BASELINE_S: f64 = 60.0;

/// VmRSS of process `pid` (kB), from /proc/PID/status; `None` off Linux or once it has exited.
pub fn rss_kb(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// The last p99 may be at most twice the first plus 3 ms. A short soak's window holds a few hundred
/// steps, so its p99 is the two or three worst: on a loaded 2-core host (CI runs the demos side by
/// side) preemption alone took it from 0.34 to 2.94 ms. A leak or a growing search moves the whole
/// distribution, and a 50 ms period has room for neither beyond that.
pub fn p99_drift_ok(first_ms: f64, last_ms: f64) -> bool {
    last_ms <= 2.0 * first_ms + 3.0
}

/// What the demo gathers during a soak (wall-clock seconds since the daemon started).
#[derive(Debug, Clone, Default)]
pub struct SoakMonitor {
    pub rss: Vec<(f64, u64)>,
    pub loop_ms: Vec<(f64, f64)>,
    pub solve_ms: Vec<(f64, f64)>,
    next_rss_s: f64,
    /// Most files seen at once per recording (tlog, csv) and whether any rotation happened.
    pub max_files: [usize; 2],
}

/// The soak's verdict, as in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SoakReport {
    pub wall_s: f64,
    pub baseline_s: f64,
    pub rss_baseline_kb: Option<u64>,
    pub rss_max_after_kb: Option<u64>,
    pub rss_end_kb: Option<u64>,
    pub rss_growth_kb: Option<i64>,
    pub rss_samples: usize,
    pub rss_ok: bool,
    pub loop_p99_first_ms: Option<f64>,
    pub loop_p99_last_ms: Option<f64>,
    pub loop_ok: bool,
    pub mpc_p99_first_ms: Option<f64>,
    pub mpc_p99_last_ms: Option<f64>,
    pub mpc_ok: bool,
    /// Most .tlog and .csv files seen at once; the recorder keeps `keep_files` old ones + the current.
    pub tlog_files_max: usize,
    pub csv_files_max: usize,
    pub keep_files: usize,
    pub rotated: bool,
    pub files_ok: bool,
    pub ok: bool,
}

/// Recording files (`rovctl.tlog`, `rovctl.1.tlog`, …) in `dir` per extension (tlog, csv).
pub fn count_files(dir: &Path) -> [usize; 2] {
    let mut n = [0, 0];
    let Ok(entries) = std::fs::read_dir(dir) else {
        return n;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if !name.starts_with("rovctl") {
            continue;
        }
        if name.ends_with(".tlog") {
            n[0] += 1;
        } else if name.ends_with(".csv") {
            n[1] += 1;
        }
    }
    n
}

fn p99_in(v: &[(f64, f64)], from_s: f64, to_s: f64) -> Option<f64> {
    let w: Vec<f64> = v
        .iter()
        .filter(|(t, x)| *t >= from_s && *t <= to_s && *x > 0.0)
        .map(|(_, x)| *x)
        .collect();
    percentile(&w, 0.99)
}

impl SoakMonitor {
    /// A tick at `t_s`: RSS every [`RSS_PERIOD_S`], the telemetry folder's files.
    pub fn tick(&mut self, t_s: f64, pid: Option<u32>, telemetry: &Path) {
        if t_s < self.next_rss_s {
            return;
        }
        self.next_rss_s = t_s + RSS_PERIOD_S;
        if let Some(kb) = pid.and_then(rss_kb) {
            self.rss.push((t_s, kb));
        }
        let n = count_files(telemetry);
        for (max, now) in self.max_files.iter_mut().zip(n) {
            *max = (*max).max(now);
        }
    }

    /// The verdict at `end_s` with the daemon's `keep_files`.
    pub fn report(&self, end_s: f64, keep_files: usize) -> SoakReport {
        let baseline_s = BASELINE_S.min(0.25 * end_s);
        let base = self.rss.iter().find(|(t, _)| *t >= baseline_s).copied();
        let after_max = self
            .rss
            .iter()
            .filter(|(t, _)| base.is_some_and(|(b, _)| *t >= b))
            .map(|(_, kb)| *kb)
            .max();
        let growth = base.zip(after_max).map(|((_, b), m)| m as i64 - b as i64);
        let window_s = (end_s - baseline_s) / 5.0;
        let first = |v: &[(f64, f64)]| p99_in(v, baseline_s, baseline_s + window_s);
        let last = |v: &[(f64, f64)]| p99_in(v, end_s - window_s, end_s);
        let drift = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (Some(a), Some(b)) => p99_drift_ok(a, b),
            // No MPC solves (PID): nothing to drift.
            (None, None) => true,
            _ => false,
        };
        let (loop_first, loop_last) = (first(&self.loop_ms), last(&self.loop_ms));
        let (mpc_first, mpc_last) = (first(&self.solve_ms), last(&self.solve_ms));
        let rss_ok = growth.is_some_and(|g| g <= RSS_GROWTH_LIMIT_KB as i64);
        let loop_ok = loop_first.is_some() && drift(loop_first, loop_last);
        let mpc_ok = drift(mpc_first, mpc_last);
        let rotated = self.max_files[0] > 1 && self.max_files[1] > 1;
        let files_ok = rotated && self.max_files.iter().all(|&n| n <= keep_files + 1);
        SoakReport {
            wall_s: end_s,
            baseline_s,
            rss_baseline_kb: base.map(|b| b.1),
            rss_max_after_kb: after_max,
            rss_end_kb: self.rss.last().map(|r| r.1),
            rss_growth_kb: growth,
            rss_samples: self.rss.len(),
            rss_ok,
            loop_p99_first_ms: loop_first,
            loop_p99_last_ms: loop_last,
            loop_ok,
            mpc_p99_first_ms: mpc_first,
            mpc_p99_last_ms: mpc_last,
            mpc_ok,
            tlog_files_max: self.max_files[0],
            csv_files_max: self.max_files[1],
            keep_files,
            rotated,
            files_ok,
            ok: rss_ok && loop_ok && mpc_ok && files_ok,
        }
    }
}

fn ms(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.2} ms"))
}

fn verdict(ok: bool) -> &'static str {
    if ok {
        "ok"
    } else {
        "FAILED"
    }
}

impl SoakReport {
    /// The soak's lines of the summary table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let kb = |v: Option<u64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v} kB"));
        let _ = writeln!(
            s,
            "soak ({:.0} s wall): daemon RSS {} at {:.0} s, max after {}, end {}: growth {} (limit {} kB): {}",
            self.wall_s,
            kb(self.rss_baseline_kb),
            self.baseline_s,
            kb(self.rss_max_after_kb),
            kb(self.rss_end_kb),
            self.rss_growth_kb
                .map_or_else(|| "-".to_owned(), |g| format!("{g} kB")),
            RSS_GROWTH_LIMIT_KB,
            verdict(self.rss_ok)
        );
        let _ = writeln!(
            s,
            "soak: loop step p99 first fifth {}, last fifth {}: {}; MPC solve p99 first {}, last {}: {} \
             (allowed: last <= 2 x first + 3 ms)",
            ms(self.loop_p99_first_ms),
            ms(self.loop_p99_last_ms),
            verdict(self.loop_ok),
            ms(self.mpc_p99_first_ms),
            ms(self.mpc_p99_last_ms),
            verdict(self.mpc_ok)
        );
        let _ = writeln!(
            s,
            "soak: telemetry files at most {} .tlog and {} .csv at once (keep_files {} + the current one), \
             {}: {}",
            self.tlog_files_max,
            self.csv_files_max,
            self.keep_files,
            if self.rotated { "rotated" } else { "NOT rotated" },
            verdict(self.files_ok)
        );
        s
    }
}

/// The soak's telemetry limits for the daemon config: small files so an hour rotates many times.
pub const SOAK_MAX_FILE_MB: f64 = 0.25;
pub const SOAK_KEEP_FILES: i64 = 3;

/// The telemetry folder the demo gives the daemon.
pub fn telemetry_dir(out: &Path) -> PathBuf {
    out.join("telemetry")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growth_timing_and_files_are_judged() {
        let mut m = SoakMonitor::default();
        for k in 0..100 {
            let t = k as f64 * 5.0;
            m.rss
                .push((t, 20_000 + if t >= 60.0 { 500 } else { k * 100 }));
            m.loop_ms.push((t, 0.5));
            m.solve_ms.push((t, 2.0));
        }
        m.max_files = [4, 4];
        let r = m.report(500.0, 3);
        assert!(r.ok, "{r:?}");
        assert_eq!(r.rss_growth_kb, Some(0));
        // A leak of 2 MB after the baseline, a drifting solver, too many files.
        m.rss.push((480.0, 22_600));
        m.solve_ms.push((499.0, 9.0));
        m.solve_ms.push((498.0, 9.0));
        m.max_files = [5, 4];
        let r = m.report(500.0, 3);
        assert!(!r.rss_ok && !r.mpc_ok && !r.files_ok && !r.ok, "{r:?}");
        assert!(r.table().contains("FAILED"));
    }

    #[test]
    fn own_rss_is_readable() {
        assert!(rss_kb(std::process::id()).is_some_and(|kb| kb > 0));
    }
}
