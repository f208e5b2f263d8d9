//! The battery voltage the T200 curves are evaluated at: a median of the last reports per source.
//!
//! One SYS_STATUS with a wrong voltage (a garbled frame, a spoofed one, a glitch of the power module)
//! would otherwise move the thrust-per-µs curves for every thruster at once. The median of the last
//! [`WINDOW`] reports ignores any minority of outliers; a real change (a sag under load, a power module
//! that stopped reporting) wins once it is the majority, ⌈WINDOW/2⌉ reports later (1.5 s at SYS_STATUS's
//! 2 Hz). Until [`MIN_REPORTS`] reports have come, the source counts as not reporting.

/// Reports per median.
pub const WINDOW: usize = 5;
/// Reports needed before the median is used.
pub const MIN_REPORTS: usize = 3;

/// The last [`WINDOW`] reports of one source (V; NaN = "unknown" in that report). No allocation.
#[derive(Debug, Clone, Copy, Default)]
pub struct MedianFilter {
    values_v: [f64; WINDOW],
    len: usize,
    next: usize,
}

impl MedianFilter {
    /// Adds a report (`None`: the report said "unknown") and returns the median, `None` while fewer
    /// than [`MIN_REPORTS`] reports came or when most of the window said "unknown".
    pub fn push(&mut self, report_v: Option<f64>) -> Option<f64> {
        self.values_v[self.next] = report_v.filter(|v| v.is_finite()).unwrap_or(f64::NAN);
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
        self.median()
    }

    pub fn median(&self) -> Option<f64> {
        if self.len < MIN_REPORTS {
            return None;
        }
        let mut sorted = [f64::NAN; WINDOW];
        sorted[..self.len].copy_from_slice(&self.values_v[..self.len]);
        // NaN sorts last: with most reports unknown the middle element is NaN.
        sorted[..self.len].sort_by(f64::total_cmp);
        let mid = sorted[self.len / 2];
        mid.is_finite().then_some(mid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_outlier_moves_nothing() {
        let mut f = MedianFilter::default();
        for _ in 0..5 {
            f.push(Some(15.8));
        }
        for outlier in [3.0, 60.0, f64::NAN, f64::INFINITY] {
            assert_eq!(f.push(Some(outlier)), Some(15.8), "{outlier}");
            for _ in 0..WINDOW - 1 {
                assert_eq!(f.push(Some(15.8)), Some(15.8));
            }
        }
        // Two outliers among five are still a minority.
        f.push(Some(3.0));
        assert_eq!(f.push(Some(60.0)), Some(15.8));
        assert_eq!(f.push(None), Some(15.8));
    }

    #[test]
    fn a_real_change_wins_after_a_majority() {
        let mut f = MedianFilter::default();
        for _ in 0..5 {
            f.push(Some(16.0));
        }
        assert_eq!(f.push(Some(14.0)), Some(16.0));
        assert_eq!(f.push(Some(14.0)), Some(16.0));
        assert_eq!(f.push(Some(14.0)), Some(14.0));
        // The power module stops reporting: unknown once most reports say so.
        f.push(None);
        f.push(None);
        assert_eq!(f.push(None), None);
    }

    #[test]
    fn nothing_before_three_reports() {
        let mut f = MedianFilter::default();
        assert_eq!(f.push(Some(16.0)), None);
        assert_eq!(f.push(Some(16.0)), None);
        assert_eq!(f.push(Some(16.0)), Some(16.0));
    }
}
