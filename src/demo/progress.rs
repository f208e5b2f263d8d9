//! The live progress line on stderr: rewritten in place on a terminal, a plain line every few seconds
//! otherwise (a log file, a test harness).

use std::collections::VecDeque;
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// How progress is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiveMode {
    /// One line rewritten in place (stderr is a terminal).
    Terminal,
    /// A line every `PLAIN_PERIOD`.
    Plain,
    Quiet,
}

impl LiveMode {
    /// Terminal if stderr is one, else plain.
    pub fn detect() -> Self {
        if std::io::stderr().is_terminal() {
            LiveMode::Terminal
        } else {
            LiveMode::Plain
        }
    }
}

const TERMINAL_PERIOD: Duration = Duration::from_millis(250);
const PLAIN_PERIOD: Duration = Duration::from_secs(5);
/// Loop-time samples in the live p99 (5 s at the daemon's 10 Hz status rate).
const LOOP_WINDOW: usize = 50;

/// What the line shows.
#[derive(Debug, Clone, Default)]
pub struct Status {
    pub elapsed_s: f64,
    pub waypoint: usize,
    pub waypoints: usize,
    pub leg_name: String,
    pub pos_err_m: Option<f64>,
    pub yaw_err_deg: Option<f64>,
    /// Seconds of the hold done so far.
    pub hold_s: Option<f64>,
    pub depth_m: Option<f64>,
    pub controller: String,
    pub daemon_state: String,
}

/// The progress printer.
pub struct Progress {
    mode: LiveMode,
    last: Option<Instant>,
    loop_ms: VecDeque<f64>,
    shown: bool,
}

impl Progress {
    pub fn new(mode: LiveMode) -> Self {
        Progress {
            mode,
            last: None,
            loop_ms: VecDeque::with_capacity(LOOP_WINDOW),
            shown: false,
        }
    }

    /// One of the daemon's step times (ms).
    pub fn loop_sample(&mut self, ms: f64) {
        if self.loop_ms.len() == LOOP_WINDOW {
            self.loop_ms.pop_front();
        }
        self.loop_ms.push_back(ms);
    }

    fn loop_p99(&self) -> Option<f64> {
        let v: Vec<f64> = self.loop_ms.iter().copied().collect();
        super::record::percentile(&v, 0.99)
    }

    /// The line for `s`.
    pub fn line(&self, s: &Status) -> String {
        let f = |v: Option<f64>, unit: &str, d: usize| {
            v.map_or_else(|| "-".to_owned(), |v| format!("{v:.d$}{unit}"))
        };
        let hold = s
            .hold_s
            .map_or_else(String::new, |h| format!("  holding {h:.1} s"));
        format!(
            "[{:6.1} s] waypoint {}/{} {:<8} err {} yaw {} depth {}  {}  {}  loop p99 {}{}",
            s.elapsed_s,
            s.waypoint,
            s.waypoints,
            s.leg_name,
            f(s.pos_err_m, " m", 2),
            f(s.yaw_err_deg, "°", 1),
            f(s.depth_m, " m", 2),
            s.controller,
            s.daemon_state,
            f(self.loop_p99(), " ms", 2),
            hold
        )
    }

    /// Shows `s` if it is time to.
    pub fn tick(&mut self, s: &Status) {
        let period = match self.mode {
            LiveMode::Quiet => return,
            LiveMode::Terminal => TERMINAL_PERIOD,
            LiveMode::Plain => PLAIN_PERIOD,
        };
        if self.last.is_some_and(|t| t.elapsed() < period) {
            return;
        }
        self.last = Some(Instant::now());
        let line = self.line(s);
        let mut err = std::io::stderr().lock();
        let _ = match self.mode {
            LiveMode::Terminal => write!(err, "\r\x1b[K{line}"),
            _ => writeln!(err, "{line}"),
        };
        let _ = err.flush();
        self.shown = true;
    }

    /// A permanent line (a leg reached, an event), clearing the live line first.
    pub fn note(&mut self, text: &str) {
        if self.mode == LiveMode::Quiet {
            return;
        }
        let mut err = std::io::stderr().lock();
        if self.mode == LiveMode::Terminal && self.shown {
            let _ = write!(err, "\r\x1b[K");
        }
        let _ = writeln!(err, "{text}");
        let _ = err.flush();
        // Redraw the live line at the next tick.
        self.last = None;
    }

    /// Ends the live line.
    pub fn finish(&mut self) {
        if self.mode == LiveMode::Terminal && self.shown {
            let _ = write!(std::io::stderr(), "\r\x1b[K");
            self.shown = false;
        }
    }
}
