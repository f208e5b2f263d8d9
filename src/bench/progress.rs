//! A one-line progress bar on stderr, redrawn in place with `\r` (only when stderr is a terminal; a
//! redirected stderr gets nothing but the final line).

use std::io::{IsTerminal, Write};

/// Progress over a known number of control cycles and runs.
pub struct Bar {
    enabled: bool,
    tty: bool,
    total_cycles: usize,
    total_runs: usize,
    started: std::time::Instant,
}

impl Bar {
    pub fn new(enabled: bool, total_cycles: usize, total_runs: usize) -> Self {
        Self {
            enabled,
            tty: std::io::stderr().is_terminal(),
            total_cycles: total_cycles.max(1),
            total_runs,
            started: std::time::Instant::now(),
        }
    }

    /// Redraws the bar for `cycles` control cycles and `runs` finished runs.
    pub fn draw(&mut self, cycles: usize, runs: usize) {
        if !(self.enabled && self.tty) {
            return;
        }
        let frac = (cycles as f64 / self.total_cycles as f64).clamp(0.0, 1.0);
        const WIDTH: usize = 30;
        let filled = (frac * WIDTH as f64).round() as usize;
        let mut err = std::io::stderr().lock();
        let _ = write!(
            err,
            "\rbench [{}{}] {:3.0}%  {runs}/{} runs  {:.1} s",
            "#".repeat(filled),
            "-".repeat(WIDTH - filled),
            frac * 100.0,
            self.total_runs,
            self.started.elapsed().as_secs_f64()
        );
        let _ = err.flush();
    }

    /// Ends the bar with a summary line.
    pub fn finish(&mut self) {
        if !self.enabled {
            return;
        }
        self.draw(self.total_cycles, self.total_runs);
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = writeln!(err);
        } else {
            let _ = writeln!(
                err,
                "bench: {} runs in {:.1} s",
                self.total_runs,
                self.started.elapsed().as_secs_f64()
            );
        }
    }
}
