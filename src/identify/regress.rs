//! Ordinary least squares with the parameter covariance and 95 % intervals.
//!
//! θ̂ = argmin ‖y − Xθ‖², solved on column-scaled normal equations by Cholesky (a handful of
//! parameters; scaling makes the conditioning independent of the regressors' units). Covariance
//! σ̂² (XᵀX)⁻¹ with σ̂² = ‖y − Xθ̂‖²/(n − p). That formula assumes independent residuals; filtered signals
//! are correlated over about fs/(2 f_c) samples, so the covariance is multiplied by that
//! `correlation_inflation` (the ratio of samples to independent samples), which widens the intervals by
//! its square root instead of reporting an over-confident fit.

use nalgebra::{DMatrix, DVector};

/// The two-sided 95 % quantile of the normal distribution (n is in the thousands: t ≈ z).
pub const Z_95: f64 = 1.959964;

/// One solved regression.
#[derive(Debug, Clone)]
pub struct LsFit {
    pub theta: DVector<f64>,
    pub covariance: DMatrix<f64>,
    /// RMS of the residual y − Xθ̂ (units of y).
    pub residual_rms: f64,
    /// 1 − ‖r‖²/‖y − ȳ‖².
    pub r_squared: f64,
    pub samples: usize,
}

impl LsFit {
    /// Half-width of parameter j's 95 % interval.
    pub fn half_width(&self, j: usize) -> f64 {
        Z_95 * self.covariance[(j, j)].max(0.0).sqrt()
    }
}

/// Solves the regression; `None` when X has fewer rows than columns or is rank deficient.
pub fn least_squares(
    x: &DMatrix<f64>,
    y: &DVector<f64>,
    correlation_inflation: f64,
) -> Option<LsFit> {
    let (n, p) = x.shape();
    if n <= p || p == 0 {
        return None;
    }
    let scale = DVector::from_fn(p, |j, _| {
        let norm = x.column(j).norm();
        if norm > 0.0 {
            1.0 / norm
        } else {
            0.0
        }
    });
    if scale.iter().any(|s| *s == 0.0) {
        return None;
    }
    let xs = x * DMatrix::from_diagonal(&scale);
    let normal = xs.transpose() * &xs;
    // A Gram matrix of unit columns: a tiny pivot means two regressors are (nearly) the same signal.
    let chol = normal.clone().cholesky()?;
    if normal.symmetric_eigenvalues().min() < 1e-12 {
        return None;
    }
    let theta_s = chol.solve(&(xs.transpose() * y));
    let residual = y - &xs * &theta_s;
    let rss = residual.norm_squared();
    let sigma2 = rss / (n - p) as f64;
    let inv = chol.inverse();
    let d = DMatrix::from_diagonal(&scale);
    let covariance = &d * inv * &d * (sigma2 * correlation_inflation.max(1.0));
    let mean = y.mean();
    let tss: f64 = y.iter().map(|v| (v - mean).powi(2)).sum();
    Some(LsFit {
        theta: theta_s.component_mul(&scale),
        covariance,
        residual_rms: (rss / n as f64).sqrt(),
        r_squared: if tss > 0.0 { 1.0 - rss / tss } else { 0.0 },
        samples: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_line_and_its_interval_shrinks_with_data() {
        let n = 200;
        let x = DMatrix::from_fn(n, 2, |i, j| if j == 0 { 1.0 } else { i as f64 / n as f64 });
        let noise = |i: usize| if i % 2 == 0 { 0.01 } else { -0.01 };
        let y = DVector::from_fn(n, |i, _| 2.0 + 3.0 * (i as f64 / n as f64) + noise(i));
        let fit = least_squares(&x, &y, 1.0).unwrap();
        assert!((fit.theta[0] - 2.0).abs() < 0.01);
        assert!((fit.theta[1] - 3.0).abs() < 0.01);
        assert!(fit.half_width(1) < 0.01);
        assert!(
            fit.half_width(1) * 2.0 <= least_squares(&x, &y, 4.0).unwrap().half_width(1) + 1e-12
        );
    }

    #[test]
    fn collinear_columns_are_refused() {
        let x = DMatrix::from_fn(10, 2, |i, _| i as f64);
        let y = DVector::from_fn(10, |i, _| i as f64);
        assert!(least_squares(&x, &y, 1.0).is_none());
    }
}
