//! Filter consistency: the normalised innovation squared (NIS) ε = yᵀ S⁻¹ y of every measurement
//! that reached the filter, accumulated per measurement type. For a consistent filter ε is χ² with
//! the measurement's dimension as its degrees of freedom: its mean is the dof and 1 % of samples lie
//! beyond the 99 % point. Counting costs a few additions per sample and no allocation.

use super::chi2;

/// NIS figures of one measurement type since start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NisStats {
    /// Degrees of freedom (the measurement's dimension).
    pub dof: usize,
    /// Samples counted (gated ones included, whether accepted or refused).
    pub samples: u64,
    /// Σ ε.
    pub nis_sum: f64,
    /// Samples with ε beyond the χ² 99 % point for `dof`.
    pub beyond_p99: u64,
    /// Largest ε seen.
    pub nis_max: f64,
    /// The χ² 99 % point for `dof`.
    pub p99: f64,
}

impl NisStats {
    fn new(dof: usize) -> Self {
        Self {
            dof,
            samples: 0,
            nis_sum: 0.0,
            beyond_p99: 0,
            nis_max: 0.0,
            p99: chi2::quantile_upper(dof, 0.01),
        }
    }

    /// Counts one ε.
    pub fn push(&mut self, nis: f64) {
        self.samples += 1;
        self.nis_sum += nis;
        self.nis_max = self.nis_max.max(nis);
        if nis > self.p99 {
            self.beyond_p99 += 1;
        }
    }

    /// Mean ε (NaN before the first sample); a consistent filter gives `dof`.
    pub fn mean(&self) -> f64 {
        self.nis_sum / self.samples as f64
    }

    /// Fraction of samples beyond the 99 % point (NaN before the first sample); consistent: 0.01.
    pub fn fraction_beyond_p99(&self) -> f64 {
        self.beyond_p99 as f64 / self.samples as f64
    }
}

/// NIS per measurement type. LOCAL_POSITION_NED counts its two parts apart: they are gated apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovations {
    /// ATTITUDE, φ θ ψ p q r (6 dof).
    pub attitude: NisStats,
    /// Depth from the pressure sensor (1 dof).
    pub depth: NisStats,
    /// LOCAL_POSITION_NED x, y (2 dof; not counted when the fix re-anchors the frame).
    pub local_position: NisStats,
    /// LOCAL_POSITION_NED velocity, NED (3 dof).
    pub local_velocity: NisStats,
    /// DVL body velocity (3 dof).
    pub dvl: NisStats,
}

impl Default for Innovations {
    fn default() -> Self {
        Self {
            attitude: NisStats::new(6),
            depth: NisStats::new(1),
            local_position: NisStats::new(2),
            local_velocity: NisStats::new(3),
            dvl: NisStats::new(3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_mean_and_tail() {
        let mut s = NisStats::new(1);
        for nis in [0.5, 1.5, 7.0, 1.0] {
            s.push(nis);
        }
        assert_eq!(s.samples, 4);
        assert!((s.mean() - 2.5).abs() < 1e-12);
        assert_eq!(s.beyond_p99, 1); // 7.0 > 6.635
        assert_eq!(s.nis_max, 7.0);
    }
}
