//! Loop timing: step time and tick period distributions (p50 / p99 / max) without allocating in the loop.
//!
//! A fixed ring of the last [`WINDOW`] samples per quantity; `summary` sorts a copy in a preallocated
//! scratch buffer, so the 20 Hz step only writes one number per quantity.

/// Samples kept per quantity (12.8 s at 20 Hz).
pub const WINDOW: usize = 256;

/// The last [`WINDOW`] samples of one quantity.
#[derive(Debug, Clone)]
pub struct Window {
    samples: [f64; WINDOW],
    len: usize,
    next: usize,
    scratch: [f64; WINDOW],
}

/// p50 / p99 / max of a window, in the window's unit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Summary {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub count: usize,
}

impl Default for Window {
    fn default() -> Self {
        Self {
            samples: [0.0; WINDOW],
            len: 0,
            next: 0,
            scratch: [0.0; WINDOW],
        }
    }
}

impl Window {
    pub fn push(&mut self, value: f64) {
        if !value.is_finite() {
            return;
        }
        self.samples[self.next] = value;
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
    }

    /// The newest sample.
    pub fn last(&self) -> Option<f64> {
        (self.len > 0).then(|| self.samples[(self.next + WINDOW - 1) % WINDOW])
    }

    /// Nearest-rank percentiles of the samples in the window.
    pub fn summary(&mut self) -> Summary {
        let n = self.len;
        if n == 0 {
            return Summary::default();
        }
        let s = &mut self.scratch[..n];
        s.copy_from_slice(&self.samples[..n]);
        s.sort_unstable_by(f64::total_cmp);
        let rank = |p: f64| s[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        Summary {
            p50: rank(0.50),
            p99: rank(0.99),
            max: s[n - 1],
            count: n,
        }
    }
}

/// Timing of the control loop.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    /// Time spent inside one control step (ms).
    pub step_ms: Window,
    /// Time between consecutive ticks (ms).
    pub period_ms: Window,
    /// MPC solve time (ms), when the MPC ran.
    pub solve_ms: Window,
    /// Ticks the loop missed because a step overran its period.
    pub missed_ticks: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_sequence() {
        let mut w = Window::default();
        for v in 1..=100 {
            w.push(v as f64);
        }
        let s = w.summary();
        assert_eq!((s.p50, s.p99, s.max, s.count), (50.0, 99.0, 100.0, 100));
    }

    #[test]
    fn window_keeps_only_the_latest_samples_and_ignores_nan() {
        let mut w = Window::default();
        for v in 0..(WINDOW + 10) {
            w.push(v as f64);
        }
        w.push(f64::NAN);
        let s = w.summary();
        assert_eq!(s.count, WINDOW);
        assert_eq!(s.max, (WINDOW + 9) as f64);
        assert_eq!(s.p50, (10 + WINDOW / 2 - 1) as f64);
    }

    #[test]
    fn empty_window_is_zero() {
        assert_eq!(Window::default().summary(), Summary::default());
    }
}
