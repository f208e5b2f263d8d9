//! Terminal weight: the discrete algebraic Riccati equation (DARE)
//!
//! ```text
//! P = Q + Aᵀ P A − Aᵀ P B (R + Bᵀ P B)⁻¹ Bᵀ P A
//! ```
//!
//! of the hover linearisation, solved once at start-up by iterating the Riccati recursion from
//! P₀ = Q to a fixed point. With P as terminal weight the finite-horizon cost equals the
//! infinite-horizon LQR cost-to-go near hover, the classic recipe for a stabilising MPC. The result
//! is validated: converged, symmetric positive definite, small DARE residual, and a Schur-stable
//! closed loop A − B K with K = (R + BᵀPB)⁻¹BᵀPA.

use nalgebra::DMatrix;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DareError {
    #[error("DARE did not converge in {iterations} iterations (last relative update {update:e})")]
    NotConverged { iterations: usize, update: f64 },
    #[error("DARE: R + BᵀPB is not positive definite")]
    NotPositiveDefinite,
    #[error("DARE solution fails validation: {0}")]
    Invalid(&'static str),
}

/// Converged DARE solution and its diagnostics.
#[derive(Debug, Clone)]
pub struct DareSolution {
    pub p: DMatrix<f64>,
    pub iterations: usize,
    /// max |residual of the DARE| / max |P|.
    pub relative_residual: f64,
    /// Spectral radius of A − B K.
    pub closed_loop_radius: f64,
}

/// One Riccati step: returns (P⁺, K).
fn riccati_step(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DareError> {
    let pb = p * b;
    let s = r + b.transpose() * &pb;
    let chol = s.cholesky().ok_or(DareError::NotPositiveDefinite)?;
    let pa = p * a;
    let k = chol.solve(&(b.transpose() * &pa));
    let next = q + a.transpose() * &pa - a.transpose() * (&pb * &k);
    let next = 0.5 * (&next + next.transpose());
    Ok((next, k))
}

/// Solves the DARE by fixed-point iteration and validates the result.
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    max_iter: usize,
    tol: f64,
) -> Result<DareSolution, DareError> {
    let mut p = q.clone();
    let mut update = f64::INFINITY;
    for it in 1..=max_iter {
        let (next, _) = riccati_step(a, b, q, r, &p)?;
        update = (&next - &p).amax() / next.amax().max(1e-300);
        p = next;
        if !update.is_finite() {
            break;
        }
        if update <= tol {
            return validate(a, b, q, r, p, it);
        }
    }
    Err(DareError::NotConverged {
        iterations: max_iter,
        update,
    })
}

fn validate(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: DMatrix<f64>,
    iterations: usize,
) -> Result<DareSolution, DareError> {
    if p.iter().any(|v| !v.is_finite()) {
        return Err(DareError::Invalid("non-finite entries"));
    }
    if p.clone().cholesky().is_none() {
        return Err(DareError::Invalid("P is not positive definite"));
    }
    let (next, k) = riccati_step(a, b, q, r, &p)?;
    let relative_residual = (&next - &p).amax() / p.amax();
    if relative_residual > 1e-6 {
        return Err(DareError::Invalid("DARE residual too large"));
    }
    let acl = a - b * k;
    let closed_loop_radius = acl
        .complex_eigenvalues()
        .iter()
        .map(|l| l.norm())
        .fold(0.0, f64::max);
    if closed_loop_radius.is_nan() || closed_loop_radius >= 1.0 {
        return Err(DareError::Invalid("closed loop A − BK is not Schur stable"));
    }
    Ok(DareSolution {
        p,
        iterations,
        relative_residual,
        closed_loop_radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scalar check embedded in 12 states: for a = 1, b = dt the DARE has the closed form
    /// p = (q + sqrt(q² + 4 q r / dt²)) / 2 (from p = q + p − p² dt² /(r + p dt²)).
    #[test]
    fn dare_matches_closed_form_for_integrators() {
        let dt = 0.05;
        let a = DMatrix::identity(12, 12);
        let b = DMatrix::from_diagonal_element(12, 12, dt);
        let qd = 3.0;
        let rd = 0.2;
        let q = DMatrix::identity(12, 12) * qd;
        let r = DMatrix::from_diagonal_element(12, 12, rd);
        let sol = solve_dare(&a, &b, &q, &r, 100_000, 1e-13).expect("dare");
        let expect = 0.5 * (qd + (qd * qd + 4.0 * qd * rd / (dt * dt)).sqrt());
        for i in 0..12 {
            assert!(
                (sol.p[(i, i)] - expect).abs() < 1e-8 * expect,
                "{}",
                sol.p[(i, i)]
            );
        }
        assert!(sol.closed_loop_radius < 1.0);
    }

    #[test]
    fn unstabilisable_system_is_rejected() {
        // an unstable mode with no input cannot converge
        let mut a = DMatrix::identity(12, 12);
        a[(0, 0)] = 1.1;
        let mut b = DMatrix::zeros(12, 1);
        b[(1, 0)] = 1.0;
        let q = DMatrix::identity(12, 12);
        let r = DMatrix::from_element(1, 1, 1.0);
        assert!(solve_dare(&a, &b, &q, &r, 500, 1e-12).is_err());
    }
}
