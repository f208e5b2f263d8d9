//! The linear-time-varying MPC quadratic program in clarabel's standard form
//!
//! ```text
//! minimise ½ zᵀ P z + qᵀ z   subject to   A z + s = b,   s ∈ {0}^(Σ nx_k) × R₊^m
//! ```
//!
//! in the sparse ("multiple shooting") form: the decision vector z stacks, stage by stage,
//! z = [u₀ x₁ u₁ x₂ … u_{N−1} x_N], inputs u_k ∈ R^nu (nu = 8 thruster forces or 6 wrench
//! components) and stage states x_k ∈ R^{nx_k} (12, or 18 while x_k carries the thruster-lag state;
//! the size may change along the horizon, `QpShape::nx`; x₀ = x̂ is data, not a variable). Rows of
//! A, in cone order:
//!
//! ```text
//! dynamics   x_{k+1} − A_k x_k − B_k u_k = c_k          (zero cone; k = 0 moves A₀ x̂ into b)
//! box         u_k ≤ u_max,  −u_k ≤ −u_min                (nonnegative cone)
//! rate        u_k − u_{k−1} ≤ Δ,  −(u_k − u_{k−1}) ≤ Δ   (nonnegative cone; u₋₁ = u_prev, optional)
//! ```
//!
//! and the cost J = Σ_{k=1}^{N−1} ‖x_k − r_k‖²_Q + ‖x_N − r_N‖²_P + Σ_{k=0}^{N−1} ‖u_k − ū^s_k‖²_R
//! + ‖u_k − u_{k−1}‖²_{R_Δ}, so P = 2·(Hessian blocks) and q = −2·(weighted references).
//!
//! Absolute variables, not deviations from the reference: the objective then carries a large
//! negative offset (the dropped constant Σ rᵀQr), which makes clarabel's relative gap test loose,
//! yet measured against a 1e-10 re-solve over a closed loop, this form reaches a given accuracy of
//! u₀ in ~40 % fewer iterations than the deviation form (tolerance 1e-5: u₀ within 0.06 N on
//! average, 0.9 N at worst, of the T200's ±50 N).
//!
//! The sparsity of P and A is fixed here once. A_k and B_k use the structural pattern of the model's
//! Jacobians (every entry that is non-zero at some state, found by the caller), so the pattern never
//! changes while their numbers do; each cycle only the numbers are overwritten and handed to
//! clarabel's `update_P/q/A/b`, which keep the symbolic factorisation. Nothing here allocates after
//! construction.

use std::fs::File;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultInfo, DefaultSettings, DefaultSolver, IPSolver, SolverJSONReadWrite, SolverStatus,
    SupportedConeT,
};
use nalgebra::DMatrix;

/// Indices of the horizontal position (north, east) in the stage state: the terminal weight is
/// rotated in this plane.
const NORTH: usize = 6;
const EAST: usize = 7;

/// The fixed structure of the problem: horizon, state and input sizes, which optional rows exist,
/// and the structural patterns of A_k and B_k. The stage state size may vary along the horizon
/// (the thruster-lag state is carried only over the first stages).
#[derive(Debug, Clone)]
pub struct QpShape {
    pub horizon: usize,
    /// Stage state size nx_k of x_k, k = 0..=N: 12 (x = [ν; η]) or 18 with the delivered-wrench
    /// lag state. x₀ is data.
    pub nx: Vec<usize>,
    pub nu: usize,
    /// Stages k < `delta_stages` carry the Δu terms (u_k − u_{k−1}, u₋₁ = u_prev): the R_Δ cost
    /// and, with `rate_rows`, the rate limit rows.
    pub delta_stages: usize,
    pub rate_rows: bool,
    /// Per stage k: column-major structural mask of A_k (nx_{k+1}×nx_k, index r + nx_{k+1} c).
    pub a_mask: Vec<Vec<bool>>,
    /// Per stage k: column-major structural mask of B_k (nx_{k+1}×nu).
    pub b_mask: Vec<Vec<bool>>,
}

impl QpShape {
    /// Largest stage state size (the stride of the state references handed to `set_tracking`).
    pub fn nx_max(&self) -> usize {
        self.nx.iter().copied().max().unwrap_or(0)
    }
}

/// Constant cost data: Q (diagonal, nx_max; stage k uses its first nx_k entries), terminal P at
/// yaw 0 (nx_N×nx_N, rotated per cycle), R and R_Δ (nu×nu).
#[derive(Debug, Clone)]
pub struct QpCost {
    pub q_diag: Vec<f64>,
    pub p_terminal: DMatrix<f64>,
    pub r: DMatrix<f64>,
    pub r_delta: DMatrix<f64>,
}

/// Outcome of one solve, mapped from clarabel's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QpStatus {
    Solved,
    AlmostSolved,
    MaxIterations,
    MaxTime,
    Infeasible,
    NumericalError,
    InsufficientProgress,
    /// clarabel refused the data update (cannot happen with a fixed pattern; kept for safety).
    UpdateRejected,
    /// The solve was not run (bad input or a non-finite linearisation).
    NotRun,
}

impl QpStatus {
    fn from_clarabel(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => Self::Solved,
            SolverStatus::AlmostSolved => Self::AlmostSolved,
            SolverStatus::MaxIterations => Self::MaxIterations,
            SolverStatus::MaxTime => Self::MaxTime,
            SolverStatus::PrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::AlmostDualInfeasible => Self::Infeasible,
            SolverStatus::NumericalError => Self::NumericalError,
            SolverStatus::InsufficientProgress => Self::InsufficientProgress,
            // the only termination callback installed is the deadline
            SolverStatus::CallbackTerminated => Self::MaxTime,
            SolverStatus::Unsolved => Self::NotRun,
        }
    }

    /// The name written to `solution.json` (clarabel's own spelling).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Solved => "Solved",
            Self::AlmostSolved => "AlmostSolved",
            Self::MaxIterations => "MaxIterations",
            Self::MaxTime => "MaxTime",
            Self::Infeasible => "Infeasible",
            Self::NumericalError => "NumericalError",
            Self::InsufficientProgress => "InsufficientProgress",
            Self::UpdateRejected => "UpdateRejected",
            Self::NotRun => "NotRun",
        }
    }
}

/// What a solve reports besides the solution vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpReport {
    pub status: QpStatus,
    /// Duration of the solve call on the deadline's monotonic clock (s).
    pub solve_time_s: f64,
    pub iterations: u32,
    pub obj_val: f64,
}

/// Builds a CSC matrix column by column; rows must be pushed in ascending order within a column.
struct CscBuilder {
    m: usize,
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
}

impl CscBuilder {
    fn new(m: usize) -> Self {
        Self {
            m,
            colptr: vec![0],
            rowval: Vec::new(),
            nzval: Vec::new(),
        }
    }
    /// Pushes (row, value) into the current column and returns its slot in `nzval`.
    fn push(&mut self, row: usize, value: f64) -> usize {
        let col_start = self.colptr.last().copied().unwrap_or(0);
        debug_assert!(row < self.m);
        debug_assert!(self.rowval.len() == col_start || self.rowval.last() < Some(&row));
        self.rowval.push(row);
        self.nzval.push(value);
        self.nzval.len() - 1
    }
    fn end_column(&mut self) {
        self.colptr.push(self.rowval.len());
    }
    fn finish(self) -> CscMatrix<f64> {
        let n = self.colptr.len() - 1;
        CscMatrix::new(self.m, n, self.colptr, self.rowval, self.nzval)
    }
}

/// The problem data (P, q, A, b, cones) with its index maps. Unscaled: this is the problem as
/// stated, kept beside clarabel's equilibrated copy for export and independent checks.
#[derive(Debug, Clone)]
pub struct QpData {
    pub shape: QpShape,
    pub p: CscMatrix<f64>,
    pub q: Vec<f64>,
    pub a: CscMatrix<f64>,
    pub b: Vec<f64>,
    pub cones: Vec<SupportedConeT<f64>>,
    cost: QpCost,
    /// Per stage: structural (row, col) entries of A_k / B_k, column-major order, and their
    /// slots in A.nzval (`a_slots[0]` is empty: A₀ x₀ is data).
    a_entries: Vec<Vec<(usize, usize)>>,
    b_entries: Vec<Vec<(usize, usize)>>,
    a_slots: Vec<Vec<usize>>,
    b_slots: Vec<Vec<usize>>,
    /// Per stage: column-major indices outside the patterns of A_k / B_k (checked for misses).
    a_off: Vec<Vec<usize>>,
    b_off: Vec<Vec<usize>>,
    /// Index of u_k in z (k = 0..N−1), of x_k (k = 1..=N; `x_off[0]` unused), first dynamics row
    /// of stage k (k = 0..=N, the last one is the number of equality rows).
    u_off: Vec<usize>,
    x_off: Vec<usize>,
    eq_off: Vec<usize>,
    /// slots of the terminal block in P.nzval, upper triangle column-major.
    p_terminal_slots: Vec<usize>,
    /// The terminal weight as last written (rotated), nx×nx.
    p_terminal_now: DMatrix<f64>,
}

impl QpData {
    /// Index of u_k in z.
    pub fn u_index(&self, k: usize) -> usize {
        self.u_off[k]
    }
    /// Index of x_k (k = 1..N) in z.
    pub fn x_index(&self, k: usize) -> usize {
        self.x_off[k]
    }
    /// Number of equality rows (the dynamics) at the top of A.
    pub fn n_eq(&self) -> usize {
        self.eq_off[self.shape.horizon]
    }
    /// Where the variables and dynamics rows are, for the stage-structured solver.
    pub fn stage_layout(&self) -> super::riccati_ipm::StageLayout {
        super::riccati_ipm::StageLayout {
            horizon: self.shape.horizon,
            nu: self.shape.nu,
            nx: self.shape.nx.clone(),
            u_index: self.u_off.clone(),
            x_index: self.x_off.clone(),
            eq_index: self.eq_off.clone(),
        }
    }
    fn box_base(&self, k: usize) -> usize {
        self.n_eq() + 2 * self.shape.nu * k
    }
    fn rate_base(&self, k: usize) -> usize {
        self.n_eq() + 2 * self.shape.nu * (self.shape.horizon + k)
    }

    /// Lays out P, A and the cones once; numbers are zero until the `set_*` calls fill them.
    pub fn new(shape: QpShape, cost: QpCost) -> Self {
        let n = shape.horizon;
        let nx = shape.nx.clone();
        let nu = shape.nu;
        debug_assert!(nx.len() == n + 1 && shape.a_mask.len() == n && shape.b_mask.len() == n);
        let entries = |mask: &[bool], rows: usize, cols: usize| -> Vec<(usize, usize)> {
            (0..cols)
                .flat_map(|c| (0..rows).map(move |r| (r, c)))
                .filter(|&(r, c)| mask[r + rows * c])
                .collect()
        };
        let a_entries: Vec<Vec<(usize, usize)>> = (0..n)
            .map(|k| entries(&shape.a_mask[k], nx[k + 1], nx[k]))
            .collect();
        let b_entries: Vec<Vec<(usize, usize)>> = (0..n)
            .map(|k| entries(&shape.b_mask[k], nx[k + 1], nu))
            .collect();
        let nd = shape.delta_stages.min(n);
        let n_rate = if shape.rate_rows { 2 * nu * nd } else { 0 };
        let nineq = 2 * nu * n + n_rate;
        let mut u_off = vec![0; n];
        let mut x_off = vec![0; n + 1];
        let mut eq_off = vec![0; n + 1];
        let mut next = 0;
        for k in 0..n {
            u_off[k] = next;
            x_off[k + 1] = next + nu;
            next += nu + nx[k + 1];
            eq_off[k + 1] = eq_off[k] + nx[k + 1];
        }
        let n_var = next;
        let n_eq = eq_off[n];
        let m = n_eq + nineq;
        let box_base = |k: usize| n_eq + 2 * nu * k;
        let rate_base = |k: usize| n_eq + 2 * nu * (n + k);

        // ---- A ----
        let mut a_slots: Vec<Vec<usize>> = (0..n)
            .map(|k| vec![usize::MAX; if k == 0 { 0 } else { a_entries[k].len() }])
            .collect();
        let mut b_slots: Vec<Vec<usize>> = b_entries
            .iter()
            .map(|e| vec![usize::MAX; e.len()])
            .collect();
        let mut ab = CscBuilder::new(m);
        for k in 0..n {
            for i in 0..nu {
                // column u_{k,i}
                for (e, &(r, c)) in b_entries[k].iter().enumerate() {
                    if c == i {
                        b_slots[k][e] = ab.push(eq_off[k] + r, 0.0);
                    }
                }
                ab.push(box_base(k) + i, 1.0);
                ab.push(box_base(k) + nu + i, -1.0);
                if shape.rate_rows {
                    if k < nd {
                        ab.push(rate_base(k) + i, 1.0);
                        ab.push(rate_base(k) + nu + i, -1.0);
                    }
                    if k + 1 < nd {
                        ab.push(rate_base(k + 1) + i, -1.0);
                        ab.push(rate_base(k + 1) + nu + i, 1.0);
                    }
                }
                ab.end_column();
            }
            for j in 0..nx[k + 1] {
                // column x_{k+1, j}
                ab.push(eq_off[k] + j, 1.0);
                if k + 1 < n {
                    for (e, &(r, c)) in a_entries[k + 1].iter().enumerate() {
                        if c == j {
                            a_slots[k + 1][e] = ab.push(eq_off[k + 1] + r, 0.0);
                        }
                    }
                }
                ab.end_column();
            }
        }
        let a = ab.finish();
        debug_assert_eq!(a.n, n_var);

        // ---- P (upper triangle) ----
        let mut pb = CscBuilder::new(n_var);
        let mut p_terminal_slots = Vec::with_capacity(nx[n] * (nx[n] + 1) / 2);
        for k in 0..n {
            // Δu terms touching u_k: its own (k < nd) and the next stage's (k + 1 < nd)
            let delta_terms = f64::from(u8::from(k < nd)) + f64::from(u8::from(k + 1 < nd));
            for i in 0..nu {
                if k >= 1 && k < nd {
                    for ip in 0..nu {
                        let rd = cost.r_delta[(ip, i)];
                        if rd != 0.0 {
                            pb.push(u_off[k - 1] + ip, -2.0 * rd);
                        }
                    }
                }
                for ip in 0..=i {
                    let v = 2.0 * cost.r[(ip, i)] + delta_terms * 2.0 * cost.r_delta[(ip, i)];
                    if v != 0.0 || ip == i {
                        pb.push(u_off[k] + ip, v);
                    }
                }
                pb.end_column();
            }
            for j in 0..nx[k + 1] {
                let xk = k + 1;
                if xk < n {
                    pb.push(x_off[xk] + j, 2.0 * cost.q_diag[j]);
                } else {
                    for jp in 0..=j {
                        p_terminal_slots.push(pb.push(x_off[xk] + jp, 0.0));
                    }
                }
                pb.end_column();
            }
        }
        let p = pb.finish();
        let a_off_all: Vec<Vec<usize>> = shape.a_mask.iter().map(|m| off_pattern(m)).collect();
        let b_off_all: Vec<Vec<usize>> = shape.b_mask.iter().map(|m| off_pattern(m)).collect();

        let cones = vec![
            SupportedConeT::ZeroConeT(n_eq),
            SupportedConeT::NonnegativeConeT(nineq),
        ];

        let mut data = Self {
            shape,
            p,
            q: vec![0.0; n_var],
            a,
            b: vec![0.0; m],
            cones,
            p_terminal_now: cost.p_terminal.clone(),
            cost,
            a_entries,
            b_entries,
            a_slots,
            b_slots,
            a_off: a_off_all,
            b_off: b_off_all,
            u_off,
            x_off,
            eq_off,
            p_terminal_slots,
        };
        data.set_terminal_yaw(0.0);
        data
    }

    /// Writes stage k's dynamics x_{k+1} = A_k x_k + B_k u_k + c_k (`a_k` nx_{k+1}×nx_k, `b_k`
    /// nx_{k+1}×nu, column-major; `c_k` nx_{k+1}). For k = 0, x₀ = `x0` (nx₀) is data: A₀ x₀ + c₀
    /// goes to b. Returns how many non-zero entries fell outside the structural pattern (and were
    /// dropped): zero unless the pattern is wrong.
    pub fn set_stage(
        &mut self,
        k: usize,
        a_k: &[f64],
        b_k: &[f64],
        c_k: &[f64],
        x0: &[f64],
    ) -> usize {
        let rows = self.shape.nx[k + 1];
        let cols = self.shape.nx[k];
        let row0 = self.eq_off[k];
        let a_k = &a_k[..rows * cols];
        let b_k = &b_k[..rows * self.shape.nu];
        let mut misses = 0;
        if k == 0 {
            for r in 0..rows {
                let mut v = c_k[r];
                for (c, x) in x0[..cols].iter().enumerate() {
                    v += a_k[r + rows * c] * x;
                }
                self.b[row0 + r] = v;
            }
        } else {
            let mut scale = 0.0_f64;
            for (&(r, c), &slot) in self.a_entries[k].iter().zip(&self.a_slots[k]) {
                let v = a_k[r + rows * c];
                scale = scale.max(v.abs());
                self.a.nzval[slot] = -v;
            }
            misses += count_misses(a_k, &self.a_off[k], scale);
            self.b[row0..row0 + rows].copy_from_slice(&c_k[..rows]);
        }
        let mut scale = 0.0_f64;
        for (&(r, c), &slot) in self.b_entries[k].iter().zip(&self.b_slots[k]) {
            let v = b_k[r + rows * c];
            scale = scale.max(v.abs());
            self.a.nzval[slot] = -v;
        }
        misses + count_misses(b_k, &self.b_off[k], scale)
    }

    /// Box limits `lo ≤ u_k ≤ hi`, rate limit |u_k − u_{k−1}| ≤ `du` and u₋₁ = `u_prev`.
    pub fn set_bounds(&mut self, lo: &[f64], hi: &[f64], du: &[f64], u_prev: &[f64]) {
        let nu = self.shape.nu;
        for k in 0..self.shape.horizon {
            let base = self.box_base(k);
            for i in 0..nu {
                self.b[base + i] = hi[i];
                self.b[base + nu + i] = -lo[i];
            }
        }
        if self.shape.rate_rows {
            for k in 0..self.shape.delta_stages.min(self.shape.horizon) {
                let base = self.rate_base(k);
                for i in 0..nu {
                    let prev = if k == 0 { u_prev[i] } else { 0.0 };
                    self.b[base + i] = du[i] + prev;
                    self.b[base + nu + i] = du[i] - prev;
                }
            }
        }
    }

    /// The linear cost: state references r_k (`x_ref`, (N + 1) rows of stride nx_max, stage k
    /// using its first nx_k entries, r₀ unused), input references ū^s_k (`u_ref`, N×nu) and u_prev
    /// for the first Δu term. The Δu terms are on the change beyond the reference's own,
    /// Σ (Δu_k − δ_k)ᵀ R_Δ (Δu_k − δ_k) with δ_k = ū^s_k − ū^s_{k−1} (δ₀ = ū^s_1 − ū^s_0: last cycle's
    /// reference would carry the change of d̂, noise, into the cost), so a plan that follows the
    /// reference's thrust profile pays nothing for it and only its corrections are smoothed.
    pub fn set_tracking(&mut self, x_ref: &[f64], u_ref: &[f64], u_prev: &[f64]) {
        let n = self.shape.horizon;
        let stride = self.shape.nx_max();
        let nu = self.shape.nu;
        for k in 0..n {
            let ui = self.u_index(k);
            for i in 0..nu {
                let mut g = 0.0;
                for ip in 0..nu {
                    g -= 2.0 * self.cost.r[(i, ip)] * u_ref[k * nu + ip];
                    if k == 0 && self.shape.delta_stages > 0 {
                        g -= 2.0 * self.cost.r_delta[(i, ip)] * u_prev[ip];
                    }
                }
                self.q[ui + i] = g;
            }
            let xk = k + 1;
            let xi = self.x_index(xk);
            let nx = self.shape.nx[xk];
            let r = &x_ref[xk * stride..xk * stride + nx];
            if xk < n {
                for (j, (qd, rv)) in self.cost.q_diag.iter().zip(r).enumerate() {
                    self.q[xi + j] = -2.0 * qd * rv;
                }
            } else {
                for j in 0..nx {
                    let mut g = 0.0;
                    for (jp, rv) in r.iter().enumerate() {
                        g += self.p_terminal_now[(j, jp)] * rv;
                    }
                    self.q[xi + j] = -2.0 * g;
                }
            }
        }
        self.add_reference_increments(u_ref);
    }

    /// The linear part of the Δu terms' −2 δ_kᵀ R_Δ (u_k − u_{k−1}) (see `set_tracking`).
    fn add_reference_increments(&mut self, u_ref: &[f64]) {
        let n = self.shape.horizon;
        let nu = self.shape.nu;
        let stages = self.shape.delta_stages.min(n);
        for k in 0..stages {
            // δ_k from stages (to, from)
            let (to, from) = if k == 0 {
                (1.min(n - 1), 0)
            } else {
                (k, k - 1)
            };
            let (uk, uk_prev) = (self.u_index(k), (k > 0).then(|| self.u_index(k - 1)));
            for i in 0..nu {
                let mut g = 0.0;
                for ip in 0..nu {
                    let delta = u_ref[to * nu + ip] - u_ref[from * nu + ip];
                    g += 2.0 * self.cost.r_delta[(i, ip)] * delta;
                }
                self.q[uk + i] -= g;
                if let Some(uj) = uk_prev {
                    self.q[uj + i] += g;
                }
            }
        }
    }

    /// Rotates the terminal weight to yaw ψ: the hover linearisation is yaw-invariant in the
    /// coordinates (ν, R_z(ψ)ᵀ[x y], z, φ, θ, ψ, …), so P(ψ) = Tᵀ P(0) T with T rotating the
    /// horizontal position error into the heading frame (identity elsewhere). Call before
    /// `set_tracking`. No allocation: the rotation touches two rows and two columns in place.
    pub fn set_terminal_yaw(&mut self, psi_rad: f64) {
        let nx = self.shape.nx[self.shape.horizon];
        let (s, c) = psi_rad.sin_cos();
        // T restricted to (north, east): R₂ᵀ = [[c, s], [−s, c]]
        let (t00, t01, t10, t11) = (c, s, -s, c);
        let p = &mut self.p_terminal_now;
        p.copy_from(&self.cost.p_terminal);
        for i in 0..nx {
            // P ← P T (columns north, east)
            let (a, b) = (p[(i, NORTH)], p[(i, EAST)]);
            p[(i, NORTH)] = a * t00 + b * t10;
            p[(i, EAST)] = a * t01 + b * t11;
        }
        for j in 0..nx {
            // P ← Tᵀ P (rows north, east)
            let (a, b) = (p[(NORTH, j)], p[(EAST, j)]);
            p[(NORTH, j)] = t00 * a + t10 * b;
            p[(EAST, j)] = t01 * a + t11 * b;
        }
        let mut k = 0;
        for j in 0..nx {
            for jp in 0..=j {
                // symmetrise against round-off
                let v = 0.5 * (p[(jp, j)] + p[(j, jp)]);
                self.p.nzval[self.p_terminal_slots[k]] = 2.0 * v;
                k += 1;
            }
        }
    }
}

/// Entries of a block at the indices outside its structural pattern (`off`) that are not
/// negligible next to `scale` (the largest entry in the pattern).
fn count_misses(block: &[f64], off: &[usize], scale: f64) -> usize {
    let tol = 1e-12 * (1.0 + scale);
    off.iter().filter(|&&i| block[i].abs() > tol).count()
}

/// Column-major indices of the entries outside a structural mask.
fn off_pattern(mask: &[bool]) -> Vec<usize> {
    (0..mask.len()).filter(|&i| !mask[i]).collect()
}

/// Clarabel settings for the real-time problem: presolve off (data updates need the original
/// structure), quiet, the configured tolerances and iteration cap. No `time_limit`: see [`LtvQp`].
pub fn clarabel_settings(solver: &super::settings::SolverSettings) -> DefaultSettings<f64> {
    DefaultSettings::<f64> {
        verbose: false,
        presolve_enable: false,
        input_sparse_dropzeros: false,
        max_iter: solver.max_iter,
        max_step_fraction: solver.max_step_fraction,
        tol_gap_abs: solver.tol_gap_abs,
        tol_gap_rel: solver.tol_gap_rel,
        tol_feas: solver.tol_feas,
        iterative_refinement_enable: solver.iterative_refinement,
        static_regularization_constant: solver.static_regularization_constant,
        equilibrate_enable: solver.equilibrate,
        direct_solve_method: "qdldl".to_owned(),
        ..Default::default()
    }
}

/// The QP and its clarabel solver, built once.
///
/// The time budget is enforced through clarabel's termination callback against a monotonic clock
/// started at each solve, not through clarabel's `time_limit`: clarabel 0.11 counts the solver's
/// one-time set-up into every solve's time ("includes setup"), so a solver whose construction took
/// longer than the budget would time out every cycle.
pub struct LtvQp {
    pub data: QpData,
    solver: DefaultSolver<f64>,
    /// Set when the numbers changed and clarabel has not seen them yet.
    dirty_p: bool,
    clock_origin: Instant,
    /// Deadline of the running solve, in ns since `clock_origin` (read by the callback).
    deadline_ns: Arc<AtomicU64>,
    budget_ns: u64,
}

fn nanos_since(origin: Instant) -> u64 {
    u64::try_from(origin.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

fn budget_ns(budget_s: f64) -> u64 {
    // validated finite and positive by the settings; saturate rather than wrap
    (budget_s * 1e9).clamp(1.0, u64::MAX as f64) as u64
}

#[derive(Debug, thiserror::Error)]
pub enum QpBuildError {
    #[error("clarabel rejected the MPC problem: {0}")]
    Solver(#[from] clarabel::solver::SolverError),
}

impl LtvQp {
    /// Creates the solver from filled-in data (its equilibration is computed from these numbers,
    /// so pass a representative problem, e.g. the hover linearisation).
    pub fn new(
        data: QpData,
        settings: DefaultSettings<f64>,
        time_budget_s: f64,
    ) -> Result<Self, QpBuildError> {
        let mut solver =
            DefaultSolver::new(&data.p, &data.q, &data.a, &data.b, &data.cones, settings)?;
        let clock_origin = Instant::now();
        let deadline_ns = Arc::new(AtomicU64::new(u64::MAX));
        let deadline = Arc::clone(&deadline_ns);
        solver.set_termination_callback(move |_: &DefaultInfo<f64>| {
            nanos_since(clock_origin) >= deadline.load(Ordering::Relaxed)
        });
        Ok(Self {
            data,
            solver,
            dirty_p: false,
            clock_origin,
            deadline_ns,
            budget_ns: budget_ns(time_budget_s),
        })
    }

    /// Marks the terminal weight as changed (after `data.set_terminal_yaw`).
    pub fn mark_p_changed(&mut self) {
        self.dirty_p = true;
    }

    /// Hands the current numbers to clarabel (without solving). False if clarabel refused them.
    pub fn sync(&mut self) -> bool {
        let mut ok = true;
        if self.dirty_p {
            ok &= self.solver.update_P(&self.data.p.nzval).is_ok();
            self.dirty_p = false;
        }
        ok &= self.solver.update_A(&self.data.a.nzval).is_ok();
        ok &= self.solver.update_q(&self.data.q).is_ok();
        ok &= self.solver.update_b(&self.data.b).is_ok();
        ok
    }

    /// Hands the current numbers to clarabel and solves once.
    pub fn solve(&mut self) -> QpReport {
        if !self.sync() {
            return QpReport {
                status: QpStatus::UpdateRejected,
                solve_time_s: 0.0,
                iterations: 0,
                obj_val: f64::NAN,
            };
        }
        let start = nanos_since(self.clock_origin);
        self.deadline_ns
            .store(start.saturating_add(self.budget_ns), Ordering::Relaxed);
        self.solver.solve();
        let elapsed_ns = nanos_since(self.clock_origin).saturating_sub(start);
        let sol = &self.solver.solution;
        QpReport {
            status: QpStatus::from_clarabel(sol.status),
            solve_time_s: elapsed_ns as f64 * 1e-9,
            iterations: sol.iterations,
            obj_val: sol.obj_val,
        }
    }

    /// Primal solution z of the last solve.
    pub fn primal(&self) -> &[f64] {
        &self.solver.solution.x
    }
    /// Dual solution (one per row of A) of the last solve.
    pub fn dual(&self) -> &[f64] {
        &self.solver.solution.z
    }
    /// Slacks s = b − A z of the last solve.
    pub fn slack(&self) -> &[f64] {
        &self.solver.solution.s
    }

    /// Non-zeros of the KKT matrix and of its LDLᵀ factor (the per-iteration cost driver).
    pub fn kkt_nnz(&self) -> (usize, usize) {
        let info = &self.solver.info.linsolver;
        (info.nnzA, info.nnzL)
    }

    /// Writes the problem as clarabel's JSON (loadable by clarabel's other front ends).
    pub fn save_json(&self, path: &Path) -> std::io::Result<()> {
        let mut f = File::create(path)?;
        self.solver.save_to_file(&mut f)
    }

    /// Replaces the real-time guards (iteration cap, time budget). Allocates: not for the cycle.
    pub fn set_guards(&mut self, max_iter: u32, time_budget_s: f64) -> bool {
        let mut s = self.solver.settings().clone();
        s.max_iter = max_iter;
        let ok = self.solver.update_settings(s).is_ok();
        if ok {
            self.budget_ns = budget_ns(time_budget_s);
        }
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::mpc::settings::SolverSettings;
    use crate::model::{Matrix12, State};

    const NX: usize = 12;

    /// A synthetic LTV system: a 12-state chain of damped double integrators driven by nu inputs.
    fn synthetic(nu: usize, horizon: usize, rate: bool) -> (LtvQp, Vec<Matrix12>, Vec<f64>) {
        let dt = 0.05;
        let mut a_mask = vec![false; NX * NX];
        let mut a_list = Vec::new();
        for k in 0..horizon {
            let mut a = Matrix12::identity();
            for i in 0..6 {
                a[(i, i)] = 1.0 - dt * (0.5 + 0.1 * i as f64 + 0.01 * k as f64);
                a[(6 + i, i)] = dt;
            }
            a[(6, 1)] = 0.01 * k as f64; // time-varying coupling
            a_list.push(a);
        }
        for a in &a_list {
            for (idx, v) in a.iter().enumerate() {
                if *v != 0.0 {
                    a_mask[idx] = true;
                }
            }
        }
        a_mask[6 + NX] = true; // (6,1) is zero at k = 0: structural nonetheless
        let mut b = vec![0.0; NX * nu];
        for c in 0..nu {
            for r in 0..6 {
                b[r + NX * c] = dt * (((r * 7 + c * 3) % 5) as f64 - 2.0) * 0.1;
            }
        }
        let b_mask: Vec<bool> = b.iter().map(|v| *v != 0.0).collect();
        let shape = QpShape {
            horizon,
            nx: vec![NX; horizon + 1],
            nu,
            delta_stages: horizon,
            rate_rows: rate,
            a_mask: vec![a_mask; horizon],
            b_mask: vec![b_mask; horizon],
        };
        let mut q_diag = vec![1.0; NX];
        q_diag[6..].fill(10.0);
        let cost = QpCost {
            q_diag,
            p_terminal: DMatrix::identity(NX, NX) * 50.0,
            r: DMatrix::identity(nu, nu) * 0.01,
            r_delta: DMatrix::identity(nu, nu) * 0.1,
        };
        let mut data = QpData::new(shape, cost);
        let x0 = State::from_fn(|i, _| if i >= 6 { 1.0 } else { 0.0 });
        for (k, a) in a_list.iter().enumerate() {
            data.set_stage(k, a.as_slice(), &b, &[0.0; NX], x0.as_slice());
        }
        let lo = vec![-2.0; nu];
        let hi = vec![3.0; nu];
        let du = vec![0.5; nu];
        let u_prev = vec![0.0; nu];
        data.set_bounds(&lo, &hi, &du, &u_prev);
        let x_ref = vec![0.0; (horizon + 1) * NX];
        data.set_tracking(&x_ref, &vec![0.0; horizon * nu], &u_prev);
        let qp =
            LtvQp::new(data, clarabel_settings(&SolverSettings::default()), 1.0).expect("build");
        (qp, a_list, b)
    }

    fn spmv(m: &CscMatrix<f64>, x: &[f64], y: &mut [f64], transpose: bool) {
        for c in 0..m.n {
            for idx in m.colptr[c]..m.colptr[c + 1] {
                let r = m.rowval[idx];
                if transpose {
                    y[c] += m.nzval[idx] * x[r];
                } else {
                    y[r] += m.nzval[idx] * x[c];
                }
            }
        }
    }

    #[test]
    fn synthetic_qp_solution_satisfies_dynamics_bounds_and_kkt() {
        for &(nu, rate) in &[(8, true), (6, false)] {
            let (mut qp, a_list, b) = synthetic(nu, 10, rate);
            let rep = qp.solve();
            assert_eq!(rep.status, QpStatus::Solved);
            let z = qp.primal().to_vec();
            let d = &qp.data;
            // dynamics, recomputed from the stage matrices (not from A)
            let mut x = State::from_fn(|i, _| if i >= 6 { 1.0 } else { 0.0 });
            for (k, a) in a_list.iter().enumerate() {
                let u = &z[d.u_index(k)..d.u_index(k) + nu];
                let bu = State::from_fn(|r, _| (0..nu).map(|c| b[r + NX * c] * u[c]).sum());
                let next = a * x + bu;
                let xv = State::from_column_slice(&z[d.x_index(k + 1)..d.x_index(k + 1) + NX]);
                assert!((next - xv).amax() < 1e-6, "dynamics stage {k}");
                for &ui in u {
                    assert!((-2.0 - 1e-6..=3.0 + 1e-6).contains(&ui));
                }
                x = xv;
            }
            // KKT stationarity P z + q + Aᵀ y = 0 with P symmetric from its upper triangle
            let mut g = d.q.clone();
            let mut pz = vec![0.0; z.len()];
            spmv(&d.p, &z, &mut pz, false);
            let mut pz_t = vec![0.0; z.len()];
            spmv(&d.p, &z, &mut pz_t, true);
            for c in 0..d.p.n {
                for idx in d.p.colptr[c]..d.p.colptr[c + 1] {
                    if d.p.rowval[idx] == c {
                        pz_t[c] -= d.p.nzval[idx] * z[c];
                    }
                }
            }
            let mut aty = vec![0.0; z.len()];
            spmv(&d.a, qp.dual(), &mut aty, true);
            let mut worst: f64 = 0.0;
            for i in 0..z.len() {
                g[i] += pz[i] + pz_t[i] + aty[i];
                worst = worst.max(g[i].abs());
            }
            assert!(worst < 1e-5, "stationarity residual {worst}");
        }
    }

    #[test]
    fn pattern_miss_is_reported() {
        let (mut qp, a_list, b) = synthetic(8, 5, true);
        let mut a = a_list[1];
        a[(11, 0)] = 0.3; // outside the structural pattern
        let misses = qp
            .data
            .set_stage(1, a.as_slice(), &b, &[0.0; NX], &[0.0; NX]);
        assert_eq!(misses, 1);
    }
}
