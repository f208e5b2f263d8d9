//! Control allocation: the thruster forces f (8) for a desired body wrench τ (6), within the limits
//! l ≤ f ≤ u the T200s have at the present battery voltage.
//!
//! Two strategies (config `allocation.strategy`):
//!
//! * `pseudo_inverse`: f = B⁺τ = Bᵀ(BBᵀ)⁻¹τ (B⁺ computed once), then clip to [l, u]. This is the design
//!   note's chain. Clipping one thruster changes the wrench of all the others, so a saturated request
//!   comes out in a distorted direction, and B's two-dimensional null space is never used to stay
//!   inside the limits.
//! * `constrained` (default): the box-constrained weighted least-squares problem
//!
//!   ```text
//!   minimise  J(f) = ½ (B f − τ)ᵀ Q (B f − τ) + ½ λ fᵀ f    subject to  l ≤ f ≤ u,
//!   ```
//!
//!   with Q = diag(q) the per-DOF weights on the wrench error and λ a small regularisation, taken in
//!   the limit λ → 0⁺ wherever τ can be produced: then the answer is the least-norm f with B f = τ
//!   inside the limits (it resolves B's null space to stay within them, with the smallest forces, i.e.
//!   least power), and reproduces τ to round-off. When τ cannot be produced, the answer is J's
//!   minimiser at the configured λ: the achievable wrench closest to τ in the Q-norm, λ choosing among
//!   the forces that achieve it equally well. J is strictly convex (Hessian H = BᵀQB + λI ≻ 0), so
//!   that minimiser is unique.
//!
//! # Exact solutions: B's null space
//!
//! B (6×8, rank 6) has a two-dimensional null space; its orthonormal basis N (8×2) is computed once,
//! from the SVD of B (padded to 8×8 with zero rows, so the SVD returns all eight right singular
//! vectors), so B N = 0 to round-off. Every f with B f = τ is f = B⁺τ + N z, and since B⁺τ ⟂ N,
//! ‖f‖² = ‖B⁺τ‖² + ‖z‖²: the least-norm exact solution within the limits is B⁺τ + N z* with z* the
//! point of the polygon {z : l ≤ B⁺τ + N z ≤ u} (16 half-planes in the plane) nearest the origin. That
//! point is the origin itself (B⁺τ is inside the limits: nothing else runs), the foot of the origin on
//! one of the 16 edge lines, or a vertex where two of them cross; the nearest of these candidates that
//! satisfies all 16 constraints is z*, found in one pass without iterations (the constraints are
//! checked with a 1e-12 relative slack for round-off). No candidate feasible means the polygon is
//! empty: τ cannot be produced.
//!
//! Why not J's normal equations here too: they leave the null-space component of f to the curvature
//! λ alone. H's condition number is ‖B‖²/λ ≈ 10¹⁰ at λ = 1e-9, so a Cholesky solve fixes that
//! component only to about 10⁻⁶ N, and the wrench keeps an O(λ/σ²) bias (2·10⁻⁸ of τ; σ² ≈ 0.06, the
//! smallest eigenvalue of BQBᵀ).
//!
//! # The constrained solver: primal active set on eight variables
//!
//! Box constraints make the classical primal active-set method (Nocedal & Wright, *Numerical
//! Optimization*, 2nd ed., Alg. 16.3) exact and simple: the working set is a list of variables held at
//! one of their bounds. Every iterate is feasible.
//!
//! 1. Start from clip(B⁺τ), the clipped forces held (τ is out of reach, so some must be).
//! 2. Solve the equality-constrained sub-problem: minimise J over the free forces with the held ones
//!    fixed. With static 8×8 matrices this is one Cholesky factorisation of H with the held rows and
//!    columns replaced by the identity (a principal sub-matrix of an SPD matrix is SPD).
//! 3. Ratio test along the step to that minimiser: if a free force would leave its box, stop at the
//!    first bound it meets and hold it there (go to 2).
//! 4. Otherwise take the full step and check the Lagrange multipliers, which for a bound are the
//!    gradient ∇J = H f + g (g = −BᵀQτ): a force held at its lower limit needs ∇J_i ≥ 0, at its upper
//!    limit ∇J_i ≤ 0. If all hold, f satisfies the KKT conditions and is the unique optimum. Otherwise
//!    release the most violated one (go to 2).
//!
//! Termination: step 3 can repeat at most eight times before a full step (each adds a held variable);
//! after step 4 releases a variable with a strictly wrong-signed multiplier the next step strictly
//! lowers J, so a working set is never revisited and the method ends after finitely many of the
//! 3⁸ possible working sets. `max_iterations` guards degenerate ties; if it is reached the last
//! iterate (feasible, and no worse than the start) is returned. Along the null
//! directions left free by the held forces the curvature is λ, so there the forces are fixed only to
//! about 10⁻⁶ N at the default λ; the wrench, the thing that matters when saturated, is well defined.
//!
//! No heap allocation: all matrices are static nalgebra types.

use super::{Matrix6x8, Matrix8x2, Matrix8x6, ThrustLimits, ThrusterGeometry, Vector8};
use crate::actuation::{geometry, ActuationError};
use nalgebra::{Cholesky, Matrix6, SMatrix, Vector2, Vector6, SVD};

type Matrix8 = SMatrix<f64, 8, 8>;

/// Relative tolerance on the wrench error below which an allocation counts as exact (not saturated).
pub const WRENCH_TOLERANCE: f64 = 1e-6;

/// Allocation strategy (config `allocation.strategy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// f = Bᵀ(BBᵀ)⁻¹τ, then clip to the limits (the design note's chain).
    PseudoInverse,
    /// The f within the limits that best achieves τ (box-constrained weighted least squares).
    Constrained,
}

impl Strategy {
    /// The config spelling (`pseudo_inverse`, `constrained`).
    pub fn name(self) -> &'static str {
        match self {
            Strategy::PseudoInverse => "pseudo_inverse",
            Strategy::Constrained => "constrained",
        }
    }

    /// Parses the config spelling (a `-` is accepted for `_`).
    pub fn parse(text: &str) -> Option<Self> {
        match text.replace('-', "_").as_str() {
            "pseudo_inverse" => Some(Strategy::PseudoInverse),
            "constrained" => Some(Strategy::Constrained),
            _ => None,
        }
    }
}

/// Settings of the `constrained` solver (config `[allocation]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstrainedSettings {
    /// q: weights on the squared wrench error [X Y Z K M N] (1/N² for forces, 1/(N m)² for moments).
    pub wrench_weights: Vector6<f64>,
    /// λ: weight on ½‖f‖² (1/N²). Small: it only chooses among wrenches the limits allow equally well.
    pub force_regularisation: f64,
    /// Guard on active-set iterations (each one Cholesky solve of an 8×8 system).
    pub max_iterations: usize,
}

impl Default for ConstrainedSettings {
    fn default() -> Self {
        Self {
            wrench_weights: Vector6::repeat(1.0),
            force_regularisation: 1e-9,
            max_iterations: 64,
        }
    }
}

/// Result of one allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation {
    /// Thruster forces within the limits (N), channel order.
    pub forces_n: Vector8,
    /// B f: the wrench these forces actually produce (N, N m).
    pub achieved_wrench: Vector6<f64>,
    /// True when the limits kept τ from being produced: |B f − τ|∞ > [`WRENCH_TOLERANCE`] (1 + |τ|∞).
    /// Also true for a non-finite τ (forces are then zero). Controllers use it for anti-windup.
    pub saturated: bool,
}

/// Allocates body wrenches to thruster forces. Holds B, its pseudo-inverse and its null-space basis;
/// no allocation per call.
#[derive(Debug, Clone)]
pub struct Allocator {
    pub b: Matrix6x8,
    pub b_pinv: Matrix8x6,
    pub strategy: Strategy,
    pub settings: ConstrainedSettings,
    /// H = BᵀQB + λI.
    hessian: Matrix8,
    /// BᵀQ, so that g = −BᵀQτ.
    bt_q: Matrix8x6,
    /// N: orthonormal basis of B's null space (B N = 0).
    null_space: Matrix8x2,
}

/// Which bound, if any, a force is held at in the active-set working set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Held {
    Free,
    Lower,
    Upper,
}

impl Allocator {
    /// Fails when B has rank < 6. Uses the default [`ConstrainedSettings`].
    pub fn new(geometry: &ThrusterGeometry, strategy: Strategy) -> Result<Self, ActuationError> {
        Self::with_settings(geometry, strategy, ConstrainedSettings::default())
    }

    /// Fails when B has rank < 6 or a setting is out of range (weights > 0, λ > 0, ≥ 1 iteration).
    pub fn with_settings(
        geometry: &ThrusterGeometry,
        strategy: Strategy,
        settings: ConstrainedSettings,
    ) -> Result<Self, ActuationError> {
        let b = geometry::thruster_matrix(geometry);
        let rank = geometry::rank(&b);
        if rank < 6 {
            return Err(ActuationError::RankDeficient { rank });
        }
        let weights_ok = settings
            .wrench_weights
            .iter()
            .all(|q| q.is_finite() && *q > 0.0);
        let lambda = settings.force_regularisation;
        let lambda_ok = lambda.is_finite() && lambda > 0.0;
        if !(weights_ok && lambda_ok) || settings.max_iterations == 0 {
            return Err(ActuationError::BadSettings);
        }
        let bbt_inv = (b * b.transpose())
            .try_inverse()
            .ok_or(ActuationError::RankDeficient { rank })?;
        let b_pinv = b.transpose() * bbt_inv;
        let bt_q = b.transpose() * Matrix6::from_diagonal(&settings.wrench_weights);
        let hessian = bt_q * b + Matrix8::identity() * lambda;
        if Cholesky::new(hessian).is_none() {
            return Err(ActuationError::BadSettings);
        }
        let null_space = null_space_basis(&b).ok_or(ActuationError::RankDeficient { rank })?;
        Ok(Self {
            b,
            b_pinv,
            strategy,
            settings,
            hessian,
            bt_q,
            null_space,
        })
    }

    /// N (8×2): an orthonormal basis of B's null space, B N = 0 to round-off.
    pub fn null_space(&self) -> &Matrix8x2 {
        &self.null_space
    }

    /// Thruster forces for the wrench `tau` within `limits`.
    pub fn allocate(&self, tau: &Vector6<f64>, limits: &ThrustLimits) -> Allocation {
        if !tau.iter().all(|x| x.is_finite()) || !limits_valid(limits) {
            return Allocation {
                forces_n: Vector8::zeros(),
                achieved_wrench: Vector6::zeros(),
                saturated: true,
            };
        }
        let (lower, upper) = (limits.lower(), limits.upper());
        let f_pinv = self.b_pinv * tau;
        let forces_n = match self.strategy {
            Strategy::PseudoInverse => clip(&f_pinv, &lower, &upper),
            Strategy::Constrained if within(&f_pinv, &lower, &upper) => f_pinv,
            Strategy::Constrained => match self.least_norm_exact(&f_pinv, &lower, &upper) {
                Some(f) => f,
                None => self.constrained(tau, &lower, &upper, clip(&f_pinv, &lower, &upper)),
            },
        };
        let achieved_wrench = self.b * forces_n;
        Allocation {
            forces_n,
            achieved_wrench,
            saturated: !wrench_matches(&achieved_wrench, tau),
        }
    }

    /// J(f) of the constrained problem (for diagnostics and tests).
    pub fn objective(&self, forces_n: &Vector8, tau: &Vector6<f64>) -> f64 {
        let e = self.b * forces_n - tau;
        let q = &self.settings.wrench_weights;
        0.5 * e.component_mul(&e).dot(q)
            + 0.5 * self.settings.force_regularisation * forces_n.norm_squared()
    }

    /// ∇J(f) = H f − BᵀQτ: the KKT multipliers of the bounds (for diagnostics and tests).
    pub fn gradient(&self, forces_n: &Vector8, tau: &Vector6<f64>) -> Vector8 {
        self.hessian * forces_n - self.bt_q * tau
    }

    /// The least-norm f = `f_pinv` + N z within [`lower`, `upper`] (so B f = τ), or `None` when no z
    /// brings all eight forces inside: the nearest point to the origin of the polygon
    /// {z : lower − f_pinv ≤ N z ≤ upper − f_pinv}, by the candidates of the module doc.
    fn least_norm_exact(
        &self,
        f_pinv: &Vector8,
        lower: &Vector8,
        upper: &Vector8,
    ) -> Option<Vector8> {
        // Edge lines aᵀz = c: a = row i of N, c its bound relative to f_pinv; lower ones first.
        let lines: [(Vector2<f64>, f64); 16] = std::array::from_fn(|k| {
            let i = k % 8;
            let a = self.null_space.row(i).transpose();
            let c = if k < 8 { lower[i] } else { upper[i] } - f_pinv[i];
            (a, c)
        });
        // Round-off of N z and of the intersections, relative to the forces involved.
        let tol = FEASIBILITY_TOLERANCE * (1.0 + lower.amax().max(upper.amax()) + f_pinv.amax());
        let inside = |z: &Vector2<f64>| {
            (0..8).all(|i| {
                let s = lines[i].0.dot(z);
                s >= lines[i].1 - tol && s <= lines[i + 8].1 + tol
            })
        };
        let mut best: Option<Vector2<f64>> = None;
        let mut consider = |z: Vector2<f64>| {
            if best.map_or(true, |b| z.norm_squared() < b.norm_squared()) && inside(&z) {
                best = Some(z);
            }
        };
        for (a, c) in &lines {
            let a2 = a.norm_squared();
            if a2 > DEGENERATE_ROW {
                consider(a * (c / a2));
            }
        }
        for (k, (a, c)) in lines.iter().enumerate() {
            for (d, e) in &lines[k + 1..] {
                // Cramer's rule on [aᵀ; dᵀ] z = [c; e]; parallel lines have no vertex.
                let det = a.x * d.y - a.y * d.x;
                if det.abs() > DEGENERATE_ROW {
                    consider(Vector2::new(c * d.y - e * a.y, a.x * e - d.x * c) / det);
                }
            }
        }
        best.map(|z| clip(&(f_pinv + self.null_space * z), lower, upper))
    }

    /// The primal active-set method of the module doc, from the feasible point `start`.
    fn constrained(
        &self,
        tau: &Vector6<f64>,
        lower: &Vector8,
        upper: &Vector8,
        start: Vector8,
    ) -> Vector8 {
        let g = -(self.bt_q * tau);
        let mut f = start;
        let mut held = [Held::Free; 8];
        for i in 0..8 {
            if f[i] <= lower[i] {
                held[i] = Held::Lower;
            } else if f[i] >= upper[i] {
                held[i] = Held::Upper;
            }
        }
        let multiplier_tol = 1e-10 * (1.0 + g.amax() + upper.amax().max(lower.amax()));
        for _ in 0..self.settings.max_iterations {
            let Some(target) = self.subproblem_minimiser(&g, &f, &held) else {
                break; // H is SPD, so this cannot happen; keep the feasible iterate if it does.
            };
            let step = target - f;
            match blocking_bound(&f, &step, &held, lower, upper) {
                Some((alpha, i, side)) => {
                    f += step * alpha;
                    f[i] = if side == Held::Lower {
                        lower[i]
                    } else {
                        upper[i]
                    };
                    held[i] = side;
                }
                None => {
                    f = target;
                    let grad = self.hessian * f + g;
                    match most_violated_multiplier(&grad, &held, multiplier_tol) {
                        Some(i) => held[i] = Held::Free,
                        // Clipping only removes round-off of the last solve at a bound.
                        None => return clip(&f, lower, upper),
                    }
                }
            }
        }
        clip(&f, lower, upper)
    }

    /// Minimiser of J over the free forces, the held ones fixed at their present values.
    fn subproblem_minimiser(&self, g: &Vector8, f: &Vector8, held: &[Held; 8]) -> Option<Vector8> {
        let mut h = self.hessian;
        let mut rhs = -g;
        for j in (0..8).filter(|&j| held[j] != Held::Free) {
            rhs -= self.hessian.column(j) * f[j];
        }
        for j in (0..8).filter(|&j| held[j] != Held::Free) {
            h.row_mut(j).fill(0.0);
            h.column_mut(j).fill(0.0);
            h[(j, j)] = 1.0;
            rhs[j] = f[j];
        }
        Cholesky::new(h).map(|c| c.solve(&rhs))
    }
}

/// Relative slack on the 16 constraints of the least-norm exact solution: round-off, not physics.
const FEASIBILITY_TOLERANCE: f64 = 1e-12;

/// A row of N (or a 2×2 determinant of two) below this is treated as zero: the thruster has no part
/// in the null space (or the two edge lines are parallel). N is orthonormal, so the scale is 1.
const DEGENERATE_ROW: f64 = 1e-12;

/// N: the right singular vectors of B (padded to 8×8 with zero rows) for its two smallest singular
/// values, which are zero for a rank-6 B. Orthonormal to round-off; `None` if the SVD fails.
fn null_space_basis(b: &Matrix6x8) -> Option<Matrix8x2> {
    let mut padded = Matrix8::zeros();
    padded.fixed_rows_mut::<6>(0).copy_from(b);
    let svd = SVD::new(padded, false, true);
    let v_t = svd.v_t?;
    let mut order: [usize; 8] = std::array::from_fn(|i| i);
    order.sort_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]));
    let mut n = Matrix8x2::zeros();
    for (col, &i) in order.iter().take(2).enumerate() {
        n.set_column(col, &v_t.row(i).transpose());
    }
    Some(n)
}

/// Limits that make sense: finite, reverse < 0 < forward.
fn limits_valid(limits: &ThrustLimits) -> bool {
    limits.max_forward_n.is_finite()
        && limits.max_reverse_n.is_finite()
        && limits.max_forward_n > 0.0
        && limits.max_reverse_n < 0.0
}

fn within(f: &Vector8, lower: &Vector8, upper: &Vector8) -> bool {
    (0..8).all(|i| f[i] >= lower[i] && f[i] <= upper[i])
}

fn clip(f: &Vector8, lower: &Vector8, upper: &Vector8) -> Vector8 {
    Vector8::from_fn(|i, _| f[i].clamp(lower[i], upper[i]))
}

/// |B f − τ|∞ ≤ [`WRENCH_TOLERANCE`] (1 + |τ|∞).
fn wrench_matches(achieved: &Vector6<f64>, tau: &Vector6<f64>) -> bool {
    (achieved - tau).amax() <= WRENCH_TOLERANCE * (1.0 + tau.amax())
}

/// Ratio test: the first bound a free force meets along `step`, as (step length < 1, index, side).
fn blocking_bound(
    f: &Vector8,
    step: &Vector8,
    held: &[Held; 8],
    lower: &Vector8,
    upper: &Vector8,
) -> Option<(f64, usize, Held)> {
    let mut best: Option<(f64, usize, Held)> = None;
    for i in (0..8).filter(|&i| held[i] == Held::Free) {
        let (alpha, side) = if step[i] < 0.0 {
            ((lower[i] - f[i]) / step[i], Held::Lower)
        } else if step[i] > 0.0 {
            ((upper[i] - f[i]) / step[i], Held::Upper)
        } else {
            continue;
        };
        let alpha = alpha.max(0.0);
        if alpha < 1.0 && best.map_or(true, |(a, _, _)| alpha < a) {
            best = Some((alpha, i, side));
        }
    }
    best
}

/// The held force whose multiplier has the wrong sign by the most (beyond `tol`), if any.
fn most_violated_multiplier(grad: &Vector8, held: &[Held; 8], tol: f64) -> Option<usize> {
    let mut worst: Option<(f64, usize)> = None;
    for i in 0..8 {
        let violation = match held[i] {
            Held::Free => continue,
            Held::Lower => -grad[i],
            Held::Upper => grad[i],
        };
        if violation > tol && worst.map_or(true, |(v, _)| violation > v) {
            worst = Some((violation, i));
        }
    }
    worst.map(|(_, i)| i)
}
