//! A primal-dual interior-point QP solver for the MPC's own stage structure, whose Newton step is
//! one Riccati recursion (Rao, Wright & Rawlings, "Application of interior-point methods to model
//! predictive control", J. Optim. Theory Appl. 99(3), 1998; Frison & Jørgensen, "HPIPM: a
//! high-performance quadratic programming framework for model predictive control", IFAC 2020).
//!
//! **Problem.** The QP of module `qp`, read from its own (clarabel-form) data: minimise
//! ½ zᵀPz + qᵀz subject to A_eq z = b_eq (the dynamics x_{k+1} − A_k x_k − B_k u_k = c_k, x₀ data)
//! and A_in z + s = b_in, s ≥ 0 (input box and rate rows). The stage blocks are gathered from the
//! CSC matrices by the index maps of [`StageLayout`], so this solver sees exactly the numbers
//! clarabel sees; a pattern it cannot map (a cost or constraint coupling non-adjacent stages, a
//! state constraint) is refused at construction.
//!
//! **Δu coupling.** The R_Δ cost and the rate rows couple u_k with u_{k−1}, which breaks the form
//! x_{k+1} = A x + B u. On stages carrying such a coupling the stage state is augmented,
//! ξ_k = [x_k; u_{k−1}], with the copy equation ξ_k's tail = u_{k−1} (rows of B̂ = I): the cross
//! cost becomes S_k, a rate row becomes a general stage inequality D_k ξ_k + E_k u_k ≤ d_k
//! (HPIPM's form). Elsewhere ξ_k = x_k; ξ₀ is empty (x₀ is data, A₀x₀ sits in b).
//!
//! **Algorithm.** Mehrotra predictor-corrector on the residuals
//! r_d = Pz + q + A_eqᵀy + A_inᵀλ, r_e = A_eq z − b_eq, r_i = A_in z + s − b_in, s∘λ = σμ.
//! Eliminating Δs and Δλ leaves an equality-constrained QP in Δz with Hessian P + A_inᵀ(Λ/S)A_in,
//! whose barrier terms fall in the stage blocks [Q S ᵀ; S R] (diagonal for box rows). Its KKT
//! system is factorised by one backward Riccati recursion per iteration, classical (not square-root)
//! form, dense small blocks with the sparse columns of F_k = [Â_k B̂_k]:
//!
//! ```text
//! W̃_k = W_k + F_kᵀ P_{k+1} F_k = [Q̃ S̃ᵀ; S̃ R̃],  R̃ = LLᵀ,  K = L⁻¹S̃,  P_k = Q̃ − KᵀK
//! ```
//!
//! O(N (n_ξ + n_u)³) per iteration; the predictor and corrector reuse the factorisation (two
//! vector passes). The equality multipliers are the co-states y_k = −(P_{k+1}ξ_{k+1} + p_{k+1}),
//! so the solution (z, y, λ, s) is in clarabel's convention and checked by the same KKT tests.
//! The junction stage's input (module `stage`) has no effect on the prediction; R ≻ 0 keeps R̃
//! positive definite there, and a small regularisation of R̃'s diagonal (Newton matrix only, not
//! the problem: the residuals are always those of the exact data) guards the Cholesky.
//!
//! **Start and stop.** Cold start as in CVXOPT's `coneqp` (one Riccati solve with unit barrier
//! weights, slacks and duals shifted into the interior), or warm start from a primal guess (the
//! shifted previous plan): inputs taken from the guess, states rolled out through the dynamics,
//! slacks pushed at least `warm_slack_min` into the interior, duals centred on them (λ = μ₀/s); a
//! warm start whose gap has not fallen 10 % in `WARM_PATIENCE` iterations is replaced by the cold
//! start within the same solve (a badly centred start otherwise stalls: seen once on a
//! wrench-variant QP). In the MPC's closed loop the warm start takes 2 iterations (median) where
//! the cold start takes 4. Converged when the scaled primal and
//! dual residuals are below `tol_feas` and the gap sᵀλ below `tol_gap_abs` (or `tol_gap_rel`
//! relative to the objective), as clarabel's test. Infeasibility is decided before the iterations
//! by an exact interval propagation of the input constraints (states are free: the QP is feasible
//! iff its input rows are), for rows on one input component of one or two consecutive stages
//! (box, rate); QPs with other rows rely on the iteration cap. All workspace is allocated at
//! construction; `solve` does not allocate.
//!
//! **Accuracy.** Each Newton solve is followed by up to `refine_steps` steps of iterative
//! refinement on the *unreduced* Newton system (P Δz + A_eqᵀΔy + A_inᵀΔλ = −r_d, A_eqΔz = −r_e,
//! A_inΔz + Δs = −r_i, SΔλ + ΛΔs = −r_c): its residual is formed from the exact data block by block
//! and the correction solved with the same factorisation; a refinement step costs one residual and,
//! only when that is above round-off, one vector pass. The recursion itself is not regularised in
//! proportion to the barrier terms: the optional shift of R̃'s diagonal (`regularization`, off by
//! default since R ≻ 0) is relative to the cost's input block. An earlier version shifted R̃ by
//! 1e-12 of its largest diagonal entry, which near the solution is a barrier weight (10⁹..10¹⁶):
//! the shift then outgrew R itself, the Newton steps lost their accuracy (refinement could not
//! recover it) and the iteration stalled with a growing dual residual. Without it the classical
//! recursion stays accurate to the last iterations (on a QP that used to stall, the dual residual
//! stayed at 1e-16 with barrier weights up to 10¹⁶); if the dual residual still grows above the
//! tolerance and 10× above its best,
//! the solve stops: `AlmostSolved` if the iterate meets the tolerances relaxed 100×, else
//! `InsufficientProgress` (the MPC hands anything but `Solved` to clarabel).
// Stage-indexed loops over several arrays at once read like the recursion they implement.
#![allow(clippy::needless_range_loop, clippy::manual_memcpy)]

use std::time::Instant;

use clarabel::algebra::CscMatrix;

use super::qp::QpStatus;

/// Where the QP's variables and dynamics rows are (the layout of module `qp`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StageLayout {
    pub horizon: usize,
    pub nu: usize,
    /// Stage state sizes nx_k, k = 0..=N (x₀ is data).
    pub nx: Vec<usize>,
    /// Index of u_k in z, k = 0..N−1.
    pub u_index: Vec<usize>,
    /// Index of x_k in z, k = 1..=N (`x_index[0]` unused).
    pub x_index: Vec<usize>,
    /// First dynamics row of stage k (k = 0..=N; the last is the number of equality rows).
    pub eq_index: Vec<usize>,
}

/// Settings of the interior-point iteration (a plain struct, validated like `MpcSettings`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IpmSettings {
    pub tol_feas: f64,
    pub tol_gap_abs: f64,
    pub tol_gap_rel: f64,
    pub max_iter: u32,
    /// Fraction of the step to the boundary taken.
    pub max_step_fraction: f64,
    /// Added to R̃'s diagonal in the Newton matrix, relative to the largest diagonal entry of the
    /// cost's input block (not of R̃, whose barrier terms grow without bound). 0: none (R ≻ 0
    /// already keeps R̃ positive definite).
    pub regularization: f64,
    /// Start from the caller's primal guess (else the CVXOPT cold start).
    pub warm_start: bool,
    /// Smallest slack of a warm start (relative to the largest |b_in|).
    pub warm_slack_min: f64,
    /// Wall-clock budget of one solve (s), any positive value (the MPC's guard may be set as low
    /// as it likes, `Mpc::set_guards`); checked between iterations.
    pub time_budget_s: f64,
    /// Iterative-refinement steps per Newton solve at most (each stops early once the Newton
    /// system's residual is at round-off).
    pub refine_steps: u32,
}

impl Default for IpmSettings {
    fn default() -> Self {
        Self {
            tol_feas: 1e-5,
            tol_gap_abs: 1e-5,
            tol_gap_rel: 1e-5,
            max_iter: 50,
            max_step_fraction: 0.995,
            regularization: 0.0,
            warm_start: false,
            warm_slack_min: 1e-3,
            time_budget_s: 1.0,
            refine_steps: 2,
        }
    }
}

impl IpmSettings {
    /// Checks every value against its allowed range; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let rules: [(&str, f64, f64, f64); 7] = [
            ("tol_feas", self.tol_feas, 1e-14, 1e-2),
            ("tol_gap_abs", self.tol_gap_abs, 1e-14, 1e-2),
            ("tol_gap_rel", self.tol_gap_rel, 0.0, 1e-2),
            ("max_step_fraction", self.max_step_fraction, 0.5, 0.9999),
            ("regularization", self.regularization, 0.0, 1e-4),
            ("warm_slack_min", self.warm_slack_min, 1e-8, 1.0),
            ("time_budget_s", self.time_budget_s, f64::MIN_POSITIVE, 1e3),
        ];
        for (name, v, lo, hi) in rules {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(format!("{name}: {v} is outside [{lo}, {hi}]"));
            }
        }
        if self.max_iter == 0 || self.max_iter > 1000 {
            return Err(format!("max_iter: {} is outside [1, 1000]", self.max_iter));
        }
        Ok(())
    }
}

/// What a solve reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IpmReport {
    pub status: QpStatus,
    pub iterations: u32,
    pub obj_val: f64,
    pub solve_time_s: f64,
}

/// Why the solver cannot take a QP.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IpmBuildError {
    #[error("riccati backend: {0}")]
    Structure(String),
    #[error("riccati backend settings: {0}")]
    Settings(String),
}

/// A QP variable's place in the stage structure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Var {
    U(usize, usize),
    X(usize, usize),
}

/// Tolerance factor of `AlmostSolved` (clarabel's reduced-accuracy status is 100× too).
const ALMOST: f64 = 100.0;

/// Iterative refinement stops once every block of the Newton system's residual is below this,
/// relative to its right-hand side.
const REFINE_TOL: f64 = 1e-13;

/// Iterative refinement runs only once some barrier weight exceeds this (below it the first
/// solve is at round-off: on a QP traced while curing the stall its residual was ~1e-14 of the
/// right-hand side up to weights of 1e9), which spares the real-time solves at tolerance 1e-5
/// (weights up to ~1e4) the refinement's residual products.
const REFINE_SIGMA: f64 = 1e6;

/// Iterations a warm start may go without reducing the gap by 10 % before it is replaced by the
/// cold start.
const WARM_PATIENCE: u32 = 4;

/// Sentinel slot: an entry of F that is the augmentation's identity, not a QP number.
const IDENTITY: usize = usize::MAX;

/// One stage k = 0..N−1: the stage vector w_k = [ξ_k; u_k] and its transition to ξ_{k+1}.
#[derive(Debug, Clone)]
struct Stage {
    /// Size of ξ_k's state part (0 for k = 0), of ξ_k, of w_k, of ξ_{k+1}.
    nx_in: usize,
    nxi: usize,
    nw: usize,
    nxi_next: usize,
    /// F_k = [Â_k B̂_k] by sparse columns (nw columns, rows in ξ_{k+1}); values per solve.
    f_ptr: Vec<usize>,
    f_row: Vec<usize>,
    f_slot: Vec<usize>,
    f_val: Vec<f64>,
    /// QP index of each entry of w_k (the aug part holds u_{k−1}'s indices).
    vars: Vec<usize>,
    /// Cost Hessian (lower triangle, column-major nw×nw) from P; the working Newton block.
    base: Vec<f64>,
    w: Vec<f64>,
    /// Riccati: P_k (nxi², full), p_k, L (nu², lower, stored by rows), K = L⁻¹S̃ (nu×nxi,
    /// stored by rows), L⁻¹r̃.
    p_mat: Vec<f64>,
    p_vec: Vec<f64>,
    l: Vec<f64>,
    k_mat: Vec<f64>,
    kv: Vec<f64>,
    /// Per-pass data: stage gradient (nw), dynamics right-hand side ĉ_k (nxi_next), solution.
    grad: Vec<f64>,
    c_hat: Vec<f64>,
    xi: Vec<f64>,
    u: Vec<f64>,
}

/// Inequality row data: stage, positions in w_k, slots in A.nzval.
#[derive(Debug, Clone, Default)]
struct Rows {
    stage: Vec<usize>,
    ptr: Vec<usize>,
    pos: Vec<usize>,
    slot: Vec<usize>,
    /// QP column of each entry (for the products with A_in alone).
    col: Vec<usize>,
    /// Coefficients, read per solve.
    val: Vec<f64>,
    /// Row indices ordered by stage, and where each stage's run starts (N + 1 entries).
    by_stage: Vec<usize>,
    stage_ptr: Vec<usize>,
    /// For the feasibility pre-check: per row (component, coefficient on u_k, on u_{k−1}).
    simple: Option<Vec<(usize, f64, f64)>>,
}

/// The solver with all its workspace, for one fixed QP pattern.
#[derive(Debug, Clone)]
pub struct RiccatiIpm {
    settings: IpmSettings,
    layout: StageLayout,
    n_var: usize,
    n_eq: usize,
    n_in: usize,
    a_nnz: usize,
    p_nnz: usize,
    /// Per column of A, where its inequality rows start (see [`eq_in_split`]).
    a_split: Vec<usize>,
    stages: Vec<Stage>,
    /// Terminal: ξ_N = x_N; cost block (upper triangle), P_N, p_N, gradient, solution.
    term_n: usize,
    term_vars: Vec<usize>,
    term_base: Vec<f64>,
    term_p: Vec<f64>,
    term_pv: Vec<f64>,
    term_xi: Vec<f64>,
    /// P entries → (stage, i, j) (stage N = terminal), per slot of P.nzval.
    p_map: Vec<(usize, usize, usize)>,
    rows: Rows,
    /// Workspace X = P_{k+1} F_k and its transpose (2 × largest nxi_next × nw), a stage-sized vector.
    x_ws: Vec<f64>,
    t_ws: Vec<f64>,
    // iterate and residuals (QP order)
    z: Vec<f64>,
    y: Vec<f64>,
    lam: Vec<f64>,
    s: Vec<f64>,
    dz: Vec<f64>,
    dy: Vec<f64>,
    dlam: Vec<f64>,
    ds: Vec<f64>,
    dlam_aff: Vec<f64>,
    ds_aff: Vec<f64>,
    rd: Vec<f64>,
    re: Vec<f64>,
    ri: Vec<f64>,
    rc: Vec<f64>,
    hz: Vec<f64>,
    g_ws: Vec<f64>,
    /// The refinement's residuals (e₁, e₂, e₃, e₄ of `newton`).
    rho_z: Vec<f64>,
    rho_e: Vec<f64>,
    rho_i: Vec<f64>,
    rho_c: Vec<f64>,
    /// One Riccati solve's (Δz, Δy, Δs, Δλ) and S⁻¹e₄ − Σe₃.
    cz: Vec<f64>,
    cy: Vec<f64>,
    cs: Vec<f64>,
    cl: Vec<f64>,
    w_in: Vec<f64>,
    sig: Vec<f64>,
    /// Whether this iteration's Newton solves are refined (see `REFINE_SIGMA`).
    refine_now: bool,
    /// clarabel-convention duals [y; λ] and slacks [0; s] of the last solve.
    dual_out: Vec<f64>,
    slack_out: Vec<f64>,
    lo_ws: Vec<f64>,
    hi_ws: Vec<f64>,
}

fn structure_err(msg: String) -> IpmBuildError {
    IpmBuildError::Structure(msg)
}

/// The variable of every QP column.
fn variables(layout: &StageLayout, n_var: usize) -> Result<Vec<Var>, IpmBuildError> {
    let mut var = vec![None; n_var];
    for k in 0..layout.horizon {
        for i in 0..layout.nu {
            var[layout.u_index[k] + i] = Some(Var::U(k, i));
        }
        for j in 0..layout.nx[k + 1] {
            var[layout.x_index[k + 1] + j] = Some(Var::X(k + 1, j));
        }
    }
    var.into_iter()
        .enumerate()
        .map(|(c, v)| v.ok_or_else(|| structure_err(format!("column {c} is in no stage"))))
        .collect()
}

/// The stage of an inequality row: the latest stage among its variables.
fn row_stage(vars: &[Var]) -> usize {
    vars.iter()
        .map(|v| match *v {
            Var::U(k, _) | Var::X(k, _) => k,
        })
        .max()
        .unwrap_or(0)
}

impl RiccatiIpm {
    /// Maps the pattern of P (upper triangle) and A onto the stage structure and allocates all
    /// workspace. The numbers are read at each `solve`.
    pub fn new(
        layout: &StageLayout,
        p: &CscMatrix<f64>,
        a: &CscMatrix<f64>,
        settings: IpmSettings,
    ) -> Result<Self, IpmBuildError> {
        settings.validate().map_err(IpmBuildError::Settings)?;
        let n = layout.horizon;
        let nu = layout.nu;
        let n_var = a.n;
        let n_eq = layout.eq_index[n];
        if p.n != n_var || p.m != n_var || a.m < n_eq {
            return Err(structure_err("P and A do not match the layout".into()));
        }
        let var = variables(layout, n_var)?;

        // inequality rows by row: (column, slot)
        let n_in = a.m - n_eq;
        let mut row_entries: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n_in];
        for c in 0..a.n {
            for slot in a.colptr[c]..a.colptr[c + 1] {
                let r = a.rowval[slot];
                if r >= n_eq {
                    row_entries[r - n_eq].push((c, slot));
                }
            }
        }
        // which stages carry u_{k−1} in ξ_k
        let mut aug = vec![false; n];
        for entries in &row_entries {
            let vars: Vec<Var> = entries.iter().map(|&(c, _)| var[c]).collect();
            let k = row_stage(&vars);
            for v in &vars {
                match *v {
                    Var::U(j, _) if j + 1 == k => aug[k] = true,
                    Var::U(j, _) if j == k => {}
                    Var::X(j, _) if j == k && k < n => {}
                    _ => {
                        return Err(structure_err(format!(
                            "an inequality row of stage {k} involves {v:?}"
                        )))
                    }
                }
            }
        }
        for c in 0..p.n {
            for slot in p.colptr[c]..p.colptr[c + 1] {
                if let (Var::U(j, _), Var::U(k, _)) = (var[p.rowval[slot]], var[c]) {
                    if j.abs_diff(k) == 1 {
                        aug[j.max(k)] = true;
                    }
                }
            }
        }
        let nx_in = |k: usize| if k == 0 { 0 } else { layout.nx[k] };
        let nxi = |k: usize| {
            if k == n {
                layout.nx[n]
            } else {
                nx_in(k) + if aug[k] { nu } else { 0 }
            }
        };
        let mut stages = Vec::with_capacity(n);
        for k in 0..n {
            stages.push(Self::build_stage(
                layout,
                a,
                &var,
                k,
                nx_in(k),
                nxi(k),
                nxi(k + 1),
                aug[k],
            )?);
        }
        let term_n = layout.nx[n];
        let term_vars: Vec<usize> = (0..term_n).map(|j| layout.x_index[n] + j).collect();

        // P entries → stage blocks
        let pos_in_stage = |v: Var, k: usize| -> Option<usize> {
            match v {
                Var::U(j, i) if j == k && k < n => Some(nxi(k) + i),
                Var::U(j, i) if j + 1 == k && k < n && aug[k] => Some(nx_in(k) + i),
                Var::X(j, i) if j == k => Some(i),
                _ => None,
            }
        };
        let mut p_map = Vec::with_capacity(p.nzval.len());
        for c in 0..p.n {
            for slot in p.colptr[c]..p.colptr[c + 1] {
                let (vr, vc) = (var[p.rowval[slot]], var[c]);
                let k = row_stage(&[vr, vc]);
                match (pos_in_stage(vr, k), pos_in_stage(vc, k)) {
                    (Some(i), Some(j)) => p_map.push((k, i.min(j), i.max(j))),
                    _ => {
                        return Err(structure_err(format!(
                            "a cost term couples {vr:?} and {vc:?}"
                        )))
                    }
                }
            }
        }

        let rows = Self::build_rows(&row_entries, &var, a, &stages, nu)?;
        let ws = 2 * stages.iter().map(|s| s.nxi_next * s.nw).max().unwrap_or(0);
        let tws = stages
            .iter()
            .map(|s| s.nw.max(s.nxi_next))
            .max()
            .unwrap_or(0);
        let m = a.m;
        Ok(Self {
            settings,
            layout: layout.clone(),
            n_var,
            n_eq,
            n_in,
            a_nnz: a.nzval.len(),
            p_nnz: p.nzval.len(),
            a_split: eq_in_split(a, n_eq),
            stages,
            term_n,
            term_vars,
            term_base: vec![0.0; term_n * term_n],
            term_p: vec![0.0; term_n * term_n],
            term_pv: vec![0.0; term_n],
            term_xi: vec![0.0; term_n],
            p_map,
            rows,
            x_ws: vec![0.0; ws],
            t_ws: vec![0.0; tws],
            z: vec![0.0; n_var],
            y: vec![0.0; n_eq],
            lam: vec![0.0; n_in],
            s: vec![0.0; n_in],
            dz: vec![0.0; n_var],
            dy: vec![0.0; n_eq],
            dlam: vec![0.0; n_in],
            ds: vec![0.0; n_in],
            dlam_aff: vec![0.0; n_in],
            ds_aff: vec![0.0; n_in],
            rd: vec![0.0; n_var],
            re: vec![0.0; n_eq],
            ri: vec![0.0; n_in],
            rc: vec![0.0; n_in],
            hz: vec![0.0; n_var],
            g_ws: vec![0.0; n_var],
            rho_z: vec![0.0; n_var],
            rho_e: vec![0.0; n_eq],
            rho_i: vec![0.0; n_in],
            rho_c: vec![0.0; n_in],
            cz: vec![0.0; n_var],
            cy: vec![0.0; n_eq],
            cs: vec![0.0; n_in],
            cl: vec![0.0; n_in],
            w_in: vec![0.0; n_in],
            sig: vec![0.0; n_in],
            refine_now: false,
            dual_out: vec![0.0; m],
            slack_out: vec![0.0; m],
            lo_ws: vec![0.0; nu],
            hi_ws: vec![0.0; nu],
        })
    }

    /// F_k's sparse columns from the dynamics rows of stage k (and the augmentation's copy rows).
    #[allow(clippy::too_many_arguments)]
    fn build_stage(
        layout: &StageLayout,
        a: &CscMatrix<f64>,
        var: &[Var],
        k: usize,
        nx_in: usize,
        nxi: usize,
        nxi_next: usize,
        aug: bool,
    ) -> Result<Stage, IpmBuildError> {
        let nu = layout.nu;
        let nw = nxi + nu;
        let rows = layout.eq_index[k]..layout.eq_index[k + 1];
        let nx_next = layout.nx[k + 1];
        let mut vars = Vec::with_capacity(nw);
        vars.extend((0..nx_in).map(|j| layout.x_index[k] + j));
        if aug {
            vars.extend((0..nu).map(|i| layout.u_index[k - 1] + i));
        }
        vars.extend((0..nu).map(|i| layout.u_index[k] + i));
        let (mut f_ptr, mut f_row, mut f_slot) = (vec![0], Vec::new(), Vec::new());
        for (pos, &c) in vars.iter().enumerate() {
            let is_aug = pos >= nx_in && pos < nxi;
            if !is_aug {
                for slot in a.colptr[c]..a.colptr[c + 1] {
                    let r = a.rowval[slot];
                    if rows.contains(&r) {
                        f_row.push(r - rows.start);
                        f_slot.push(slot);
                    } else if r < layout.eq_index[layout.horizon]
                        && !Self::own_row(layout, var[c], r)
                    {
                        return Err(structure_err(format!(
                            "{:?} enters the dynamics of another stage (row {r})",
                            var[c]
                        )));
                    }
                }
            }
            if pos >= nxi && nxi_next > nx_next {
                // u_k is copied into ξ_{k+1}'s tail
                f_row.push(nx_next + (pos - nxi));
                f_slot.push(IDENTITY);
            }
            f_ptr.push(f_row.len());
        }
        let nnz = f_row.len();
        Ok(Stage {
            nx_in,
            nxi,
            nw,
            nxi_next,
            f_ptr,
            f_row,
            f_slot,
            f_val: vec![0.0; nnz],
            vars,
            base: vec![0.0; nw * nw],
            w: vec![0.0; nw * nw],
            p_mat: vec![0.0; nxi * nxi],
            p_vec: vec![0.0; nxi],
            l: vec![0.0; nu * nu],
            k_mat: vec![0.0; nu * nxi],
            kv: vec![0.0; nu],
            grad: vec![0.0; nw],
            c_hat: vec![0.0; nxi_next],
            xi: vec![0.0; nxi],
            u: vec![0.0; nu],
        })
    }

    /// Whether dynamics row r is where variable v appears with its identity (x_k in stage k−1).
    fn own_row(layout: &StageLayout, v: Var, r: usize) -> bool {
        match v {
            Var::X(k, _) => (layout.eq_index[k - 1]..layout.eq_index[k]).contains(&r),
            Var::U(..) => false,
        }
    }

    fn build_rows(
        row_entries: &[Vec<(usize, usize)>],
        var: &[Var],
        a: &CscMatrix<f64>,
        stages: &[Stage],
        nu: usize,
    ) -> Result<Rows, IpmBuildError> {
        let mut rows = Rows {
            ptr: vec![0],
            ..Rows::default()
        };
        let mut simple = Some(Vec::with_capacity(row_entries.len()));
        for entries in row_entries {
            let vars: Vec<Var> = entries.iter().map(|&(c, _)| var[c]).collect();
            let k = row_stage(&vars);
            let st = &stages[k.min(stages.len() - 1)];
            let (mut comp, mut cu, mut cp) = (None, 0.0, 0.0);
            let mut one_component = true;
            for (&(c, slot), v) in entries.iter().zip(&vars) {
                let pos = st.vars.iter().rposition(|&x| x == c).ok_or_else(|| {
                    structure_err(format!("an inequality row touches {v:?} outside stage {k}"))
                })?;
                rows.pos.push(pos);
                rows.slot.push(slot);
                rows.col.push(c);
                match *v {
                    Var::U(j, i) => {
                        one_component &= comp.map_or(true, |ci| ci == i);
                        comp = Some(i);
                        if j == k {
                            cu += a.nzval[slot];
                        } else {
                            cp += a.nzval[slot];
                        }
                    }
                    Var::X(..) => one_component = false,
                }
            }
            rows.stage.push(k);
            rows.ptr.push(rows.pos.len());
            // the pre-check needs single-component rows: a bound, or a difference a(u_k − u_{k−1})
            let difference = cp == 0.0 || (cu + cp).abs() <= 1e-12 * cu.abs();
            match (&mut simple, comp) {
                (Some(list), Some(i)) if one_component && difference && i < nu => {
                    list.push((i, cu, cp))
                }
                _ => simple = None,
            }
        }
        rows.simple = simple;
        rows.val = vec![0.0; rows.slot.len()];
        let n = stages.len();
        rows.stage_ptr.push(0);
        for k in 0..n {
            rows.by_stage
                .extend((0..rows.stage.len()).filter(|&r| rows.stage[r] == k));
            rows.stage_ptr.push(rows.by_stage.len());
        }
        Ok(rows)
    }

    /// Primal solution z of the last solve.
    pub fn primal(&self) -> &[f64] {
        &self.z
    }
    /// Duals in clarabel's convention: [y (dynamics rows); λ (inequality rows)].
    pub fn dual(&self) -> &[f64] {
        &self.dual_out
    }
    /// Slacks in clarabel's convention: [0; s].
    pub fn slack(&self) -> &[f64] {
        &self.slack_out
    }
    pub fn settings(&self) -> &IpmSettings {
        &self.settings
    }
    /// Replaces the settings (validated; nothing changes on error).
    pub fn set_settings(&mut self, settings: IpmSettings) -> Result<(), IpmBuildError> {
        settings.validate().map_err(IpmBuildError::Settings)?;
        self.settings = settings;
        Ok(())
    }

    /// Solves the QP with these numbers (the pattern of P and A must be the one given to `new`).
    /// `guess`: a primal guess (QP order, only the inputs are used) for the warm start.
    pub fn solve(
        &mut self,
        p: &CscMatrix<f64>,
        q: &[f64],
        a: &CscMatrix<f64>,
        b: &[f64],
        guess: Option<&[f64]>,
    ) -> IpmReport {
        let start = Instant::now();
        let report = |status, iterations, obj_val| IpmReport {
            status,
            iterations,
            obj_val,
            solve_time_s: start.elapsed().as_secs_f64(),
        };
        if p.nzval.len() != self.p_nnz
            || a.nzval.len() != self.a_nnz
            || q.len() != self.n_var
            || b.len() != self.n_eq + self.n_in
        {
            return report(QpStatus::NotRun, 0, f64::NAN);
        }
        if !self.load(p, a) {
            return report(QpStatus::NotRun, 0, f64::NAN);
        }
        if self.inputs_infeasible(b) {
            return report(QpStatus::Infeasible, 0, f64::NAN);
        }
        let mut warm = false;
        let started = match guess.filter(|g| self.settings.warm_start && g.len() == self.n_var) {
            Some(g) => {
                warm = true;
                self.warm_start(g, a, b)
            }
            None => self.cold_start(q, a, b),
        };
        if !started {
            return report(QpStatus::NumericalError, 0, f64::NAN);
        }
        // Near the end the barrier weights span many decades and the Newton steps lose digits:
        // a dual residual above the tolerance and 10× above its best marks the stall; the iterate then counts as
        // `AlmostSolved` if it meets the tolerances relaxed by `ALMOST`, else the failure stands.
        let mut best_dual = f64::INFINITY;
        let mut failure = QpStatus::MaxIterations;
        let mut it = 0;
        // A warm start can be badly centred: the affine steps then stall and the gap stops
        // falling (seen on a wrench-variant QP: gap fixed at 60 over 190 iterations while
        // feasible). Gap not below 0.9× its best for `WARM_PATIENCE` iterations: restart cold.
        let (mut best_gap, mut stuck) = (f64::INFINITY, 0);
        let obj = loop {
            let obj = self.residuals(p, q, a, b);
            let (prim, dual, gap) = self.measures(q, b);
            if warm {
                if gap < 0.9 * best_gap {
                    best_gap = gap;
                    stuck = 0;
                } else {
                    stuck += 1;
                }
                if stuck >= WARM_PATIENCE {
                    warm = false;
                    if !self.cold_start(q, a, b) {
                        return report(QpStatus::NumericalError, it, f64::NAN);
                    }
                    best_dual = f64::INFINITY;
                    continue;
                }
            }
            if self.meets(prim, dual, gap, obj, 1.0) {
                self.write_out();
                return report(QpStatus::Solved, it, obj);
            }
            best_dual = best_dual.min(dual);
            if dual > self.settings.tol_feas.max(10.0 * best_dual) && prim <= self.settings.tol_feas
            {
                failure = QpStatus::InsufficientProgress;
                break obj;
            }
            if it >= self.settings.max_iter {
                break obj;
            }
            if start.elapsed().as_secs_f64() > self.settings.time_budget_s {
                return report(QpStatus::MaxTime, it, obj);
            }
            if !self.iterate(p, a) {
                failure = QpStatus::NumericalError;
                break obj;
            }
            it += 1;
        };
        let (prim, dual, gap) = self.measures(q, b);
        if self.meets(prim, dual, gap, obj, ALMOST) {
            self.write_out();
            return report(QpStatus::AlmostSolved, it, obj);
        }
        report(failure, it, obj)
    }

    /// Copies this solve's numbers into the stage blocks. False if any is non-finite.
    fn load(&mut self, p: &CscMatrix<f64>, a: &CscMatrix<f64>) -> bool {
        let mut finite = true;
        for st in &mut self.stages {
            for (v, &slot) in st.f_val.iter_mut().zip(&st.f_slot) {
                *v = if slot == IDENTITY {
                    1.0
                } else {
                    -a.nzval[slot]
                };
                finite &= v.is_finite();
            }
            st.base.fill(0.0);
        }
        for (v, &slot) in self.rows.val.iter_mut().zip(&self.rows.slot) {
            *v = a.nzval[slot];
        }
        self.term_base.fill(0.0);
        let n = self.layout.horizon;
        for (&(k, i, j), &v) in self.p_map.iter().zip(&p.nzval) {
            finite &= v.is_finite();
            if k == n {
                self.term_base[i + self.term_n * j] += v;
            } else {
                let nw = self.stages[k].nw;
                self.stages[k].base[j + nw * i] += v;
            }
        }
        finite
    }

    /// Exact feasibility of the input rows (see the module doc): interval propagation along each
    /// input component. False when the rows are not of that form (no verdict).
    fn inputs_infeasible(&mut self, b: &[f64]) -> bool {
        let Some(simple) = self.rows.simple.as_ref() else {
            return false;
        };
        let nu = self.layout.nu;
        let n = self.layout.horizon;
        let scale = 1.0 + b[self.n_eq..].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let tol = 1e-9 * scale;
        // previous stage's interval per component
        let (prev_lo, prev_hi) = (&mut self.lo_ws, &mut self.hi_ws);
        prev_lo.fill(f64::NEG_INFINITY);
        prev_hi.fill(f64::INFINITY);
        for k in 0..n {
            // widen by the difference rows of stage k, intersect with its bounds
            let mut lo = [f64::NEG_INFINITY; 16];
            let mut hi = [f64::INFINITY; 16];
            let (mut dlo, mut dhi) = ([f64::NEG_INFINITY; 16], [f64::INFINITY; 16]);
            if nu > 16 {
                return false;
            }
            let mut has_diff = [false; 16];
            for &row in &self.rows.by_stage[self.rows.stage_ptr[k]..self.rows.stage_ptr[k + 1]] {
                let (i, cu, cp) = simple[row];
                let h = b[self.n_eq + row];
                if cp == 0.0 {
                    if cu > 0.0 {
                        hi[i] = hi[i].min(h / cu);
                    } else if cu < 0.0 {
                        lo[i] = lo[i].max(h / cu);
                    } else if h < -tol {
                        return true;
                    }
                } else {
                    has_diff[i] = true;
                    if cu > 0.0 {
                        dhi[i] = dhi[i].min(h / cu);
                    } else {
                        dlo[i] = dlo[i].max(h / cu);
                    }
                }
            }
            for i in 0..nu {
                let (mut l, mut h) = (lo[i], hi[i]);
                if has_diff[i] {
                    l = l.max(prev_lo[i] + dlo[i]);
                    h = h.min(prev_hi[i] + dhi[i]);
                }
                if l > h + tol {
                    return true;
                }
                prev_lo[i] = l;
                prev_hi[i] = h;
            }
        }
        false
    }
}

// ---- sparse products on the QP's own CSC data ----

impl Rows {
    /// out += α·A_in x (row-wise, over the inequality entries alone).
    fn mul(&self, x: &[f64], alpha: f64, out: &mut [f64]) {
        for (o, e) in out.iter_mut().zip(self.ptr.windows(2)) {
            let mut acc = 0.0;
            for (v, &c) in self.val[e[0]..e[1]].iter().zip(&self.col[e[0]..e[1]]) {
                acc += v * x[c];
            }
            *o += alpha * acc;
        }
    }

    /// out += α·A_inᵀ v.
    fn mul_t(&self, v: &[f64], alpha: f64, out: &mut [f64]) {
        for (&vr, e) in v.iter().zip(self.ptr.windows(2)) {
            let w = alpha * vr;
            for (val, &c) in self.val[e[0]..e[1]].iter().zip(&self.col[e[0]..e[1]]) {
                out[c] += val * w;
            }
        }
    }
}

/// Per column of A, where its inequality rows start, if every column lists its equality rows
/// first (empty otherwise: the products then test each row).
fn eq_in_split(a: &CscMatrix<f64>, n_eq: usize) -> Vec<usize> {
    let mut split = Vec::with_capacity(a.n);
    for c in 0..a.n {
        let rows = &a.rowval[a.colptr[c]..a.colptr[c + 1]];
        let mid = rows.iter().position(|&r| r >= n_eq).unwrap_or(rows.len());
        if rows[mid..].iter().any(|&r| r < n_eq) {
            return Vec::new();
        }
        split.push(a.colptr[c] + mid);
    }
    split
}

/// out_eq += α·A_eq x, out_in += α·A_in x; `split` from [`eq_in_split`].
#[allow(clippy::too_many_arguments)]
fn a_mul(
    a: &CscMatrix<f64>,
    split: &[usize],
    x: &[f64],
    n_eq: usize,
    alpha: f64,
    out_eq: &mut [f64],
    out_in: &mut [f64],
) {
    for (c, &xc) in x.iter().enumerate().take(a.n) {
        if xc == 0.0 {
            continue;
        }
        let span = a.colptr[c]..a.colptr[c + 1];
        if let Some(&mid) = split.get(c) {
            // an empty `out_eq` skips the equality rows
            if !out_eq.is_empty() {
                let eq = span.start..mid;
                for (&r, &nz) in a.rowval[eq.clone()].iter().zip(&a.nzval[eq]) {
                    out_eq[r] += alpha * nz * xc;
                }
            }
            let ineq = mid..span.end;
            for (&r, &nz) in a.rowval[ineq.clone()].iter().zip(&a.nzval[ineq]) {
                out_in[r - n_eq] += alpha * nz * xc;
            }
            continue;
        }
        for (&r, &nz) in a.rowval[span.clone()].iter().zip(&a.nzval[span]) {
            let v = alpha * nz * xc;
            if r < n_eq {
                if let Some(o) = out_eq.get_mut(r) {
                    *o += v;
                }
            } else {
                out_in[r - n_eq] += v;
            }
        }
    }
}

/// out += α·(A_eqᵀ v_eq + A_inᵀ v_in); `v_eq` may be empty (then the equality rows are skipped);
/// `split` from [`eq_in_split`].
fn a_t_mul(
    a: &CscMatrix<f64>,
    split: &[usize],
    v_eq: &[f64],
    v_in: &[f64],
    n_eq: usize,
    alpha: f64,
    out: &mut [f64],
) {
    for (c, o) in out.iter_mut().enumerate().take(a.n) {
        let mut acc = 0.0;
        let span = a.colptr[c]..a.colptr[c + 1];
        if let Some(&mid) = split.get(c) {
            if !v_eq.is_empty() {
                let eq = span.start..mid;
                for (&r, &nz) in a.rowval[eq.clone()].iter().zip(&a.nzval[eq]) {
                    acc += nz * v_eq[r];
                }
            }
            let ineq = mid..span.end;
            for (&r, &nz) in a.rowval[ineq.clone()].iter().zip(&a.nzval[ineq]) {
                acc += nz * v_in[r - n_eq];
            }
        } else {
            for (&r, &nz) in a.rowval[span.clone()].iter().zip(&a.nzval[span]) {
                if r < n_eq {
                    if let Some(v) = v_eq.get(r) {
                        acc += nz * v;
                    }
                } else {
                    acc += nz * v_in[r - n_eq];
                }
            }
        }
        *o += alpha * acc;
    }
}

/// out = P x with P given by its upper triangle.
fn p_mul(p: &CscMatrix<f64>, x: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for c in 0..p.n {
        let span = p.colptr[c]..p.colptr[c + 1];
        for (&r, &v) in p.rowval[span.clone()].iter().zip(&p.nzval[span]) {
            out[r] += v * x[c];
            if r != c {
                out[c] += v * x[r];
            }
        }
    }
}

fn amax(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |m, x| m.max(x.abs()))
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Largest α ≤ 1 with v + α dv ≥ 0.
fn step_to_boundary(v: &[f64], dv: &[f64]) -> f64 {
    v.iter()
        .zip(dv)
        .filter(|(_, d)| **d < 0.0)
        .map(|(x, d)| -x / d)
        .fold(1.0, f64::min)
}

// ---- the Riccati recursion ----

/// X = P' F (P' full nxi_next², F sparse columns), W (lower) += Fᵀ X.
///
/// Both products are sums of scaled contiguous vectors: X column by column (a column of P' per
/// entry of F), then, with X transposed into rows, column i of W's lower triangle
/// (W[i.., i] = Σ_r F[r, i] X[r, i..]).
fn add_ftpf(st: &mut Stage, p_next: &[f64], ws: &mut [f64]) {
    let (m, nw) = (st.nxi_next, st.nw);
    let (x, xt) = ws[..2 * m * nw].split_at_mut(m * nw);
    for (c, col) in x.chunks_exact_mut(m).enumerate() {
        col.fill(0.0);
        let e = st.f_ptr[c]..st.f_ptr[c + 1];
        add_scaled(col, p_next, m, 0, &st.f_row[e.clone()], &st.f_val[e]);
    }
    for (r, row) in xt.chunks_exact_mut(nw).enumerate() {
        assert!(r < m);
        for (t, col) in row.iter_mut().zip(x.chunks_exact(m)) {
            *t = col[r];
        }
    }
    for (i, wi) in st.w.chunks_exact_mut(nw).enumerate() {
        let e = st.f_ptr[i]..st.f_ptr[i + 1];
        add_scaled(&mut wi[i..], xt, nw, i, &st.f_row[e.clone()], &st.f_val[e]);
    }
}

/// dst += Σ_e vals[e] · src[ld·rows[e] + off ..][..dst.len()], the terms added in order.
#[inline]
fn add_scaled(dst: &mut [f64], src: &[f64], ld: usize, off: usize, rows: &[usize], vals: &[f64]) {
    let n = dst.len();
    let col = |r: usize| &src[ld * r + off..ld * r + off + n];
    let (rc, vc) = (rows.chunks_exact(4), vals.chunks_exact(4));
    let (rr, vr) = (rc.remainder(), vc.remainder());
    for (r, v) in rc.zip(vc) {
        axpy_n(
            dst,
            [v[0], v[1], v[2], v[3]],
            [col(r[0]), col(r[1]), col(r[2]), col(r[3])],
        );
    }
    match (rr, vr) {
        ([r0, r1, r2], [v0, v1, v2]) => {
            axpy_n(dst, [*v0, *v1, *v2], [col(*r0), col(*r1), col(*r2)])
        }
        ([r0, r1], [v0, v1]) => axpy_n(dst, [*v0, *v1], [col(*r0), col(*r1)]),
        ([r0], [v0]) => axpy_n(dst, [*v0], [col(*r0)]),
        _ => {}
    }
}

/// dst += Σ_c coef[c] · src[ld·c ..][..dst.len()] (consecutive columns), the terms in order.
#[inline]
fn add_cols(dst: &mut [f64], src: &[f64], ld: usize, coef: &[f64]) {
    let n = dst.len();
    let col = |c: usize| &src[ld * c..ld * c + n];
    let mut c = 0;
    while c + 4 <= coef.len() {
        let a = [coef[c], coef[c + 1], coef[c + 2], coef[c + 3]];
        axpy_n(dst, a, [col(c), col(c + 1), col(c + 2), col(c + 3)]);
        c += 4;
    }
    while c < coef.len() {
        axpy_n(dst, [coef[c]], [col(c)]);
        c += 1;
    }
}

/// dst[i] ← (…((dst[i] + a₀s₀[i]) + a₁s₁[i]) …) + a_{K−1}s_{K−1}[i]: K axpys in one pass.
#[inline]
fn axpy_n<const K: usize>(dst: &mut [f64], a: [f64; K], s: [&[f64]; K]) {
    let n = dst.len();
    let s = s.map(|v| &v[..n]);
    for i in 0..n {
        let mut v = dst[i];
        for k in 0..K {
            v += a[k] * s[k][i];
        }
        dst[i] = v;
    }
}

/// aᵀb with four independent partial sums (which the compiler can keep in vector registers);
/// the two slices have the same length.
#[inline]
fn dot4(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ar, br) = (ac.remainder(), bc.remainder());
    let mut s = [0.0; 4];
    for (x, y) in ac.zip(bc) {
        let (x, y): (&[f64; 4], &[f64; 4]) = (x.try_into().unwrap(), y.try_into().unwrap());
        for l in 0..4 {
            s[l] += x[l] * y[l];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ar.iter().zip(br) {
        tail += x * y;
    }
    (s[0] + s[2]) + (s[1] + s[3]) + tail
}

/// Cholesky of R̃ (the bottom-right block of W, upper storage) into L; K = L⁻¹S̃; P = Q̃ − KᵀK.
fn schur(st: &mut Stage, nu: usize, reg: f64) -> bool {
    let (nxi, nw) = (st.nxi, st.nw);
    let w = &st.w;
    // relative to the cost's own input block, never to the barrier terms: those grow without
    // bound near the solution, and a shift in proportion to them spoils the Newton step
    let dmax = (0..nu)
        .map(|i| st.base[(nxi + i) + nw * (nxi + i)])
        .fold(0.0_f64, f64::max);
    let eps = reg * dmax;
    // L by rows (row j of L at l[nu·j..]: the substitutions read rows contiguously)
    let l = &mut st.l;
    for j in 0..nu {
        let (done, rest) = l.split_at_mut(nu * j);
        let lj = &mut rest[..nu];
        // R̃[i, j] (i ≤ j) = W[nxi + j, nxi + i]
        let rt = |i: usize| w[(nxi + j) + nw * (nxi + i)];
        for i in 0..j {
            let li = &done[nu * i..nu * i + i];
            let mut v = rt(i);
            for (a, b) in li.iter().zip(&lj[..i]) {
                v -= a * b;
            }
            lj[i] = v / done[nu * i + i];
        }
        let mut d = rt(j) + eps;
        for v in &lj[..j] {
            d -= v * v;
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        lj[j] = d.sqrt();
    }
    // K = L⁻¹S̃ row by row: K[a, :] = (S̃[a, :] − Σ_{p<a} L[a, p] K[p, :]) / L[a, a], with
    // S̃[a, b] = W[nxi + a, b]
    let k_mat = &mut st.k_mat;
    for a in (0..nu).filter(|_| nxi > 0) {
        let (done, rest) = k_mat.split_at_mut(nxi * a);
        let ka = &mut rest[..nxi];
        assert!(nxi + a < nw);
        for (v, wb) in ka.iter_mut().zip(w.chunks_exact(nw)) {
            *v = wb[nxi + a];
        }
        let la = &l[nu * a..nu * a + a];
        let (lc, kc) = (la.chunks_exact(4), done.chunks_exact(4 * nxi));
        let (lr, kr) = (lc.remainder(), kc.remainder());
        for (lp, kp) in lc.zip(kc) {
            let (k0, k1) = kp.split_at(2 * nxi);
            axpy_n(
                ka,
                [-lp[0], -lp[1], -lp[2], -lp[3]],
                [&k0[..nxi], &k0[nxi..], &k1[..nxi], &k1[nxi..]],
            );
        }
        for (lp, kp) in lr.iter().zip(kr.chunks_exact(nxi)) {
            axpy_n(ka, [-lp], [kp]);
        }
        let d = l[nu * a + a];
        ka.iter_mut().for_each(|v| *v /= d);
    }
    // P = Q̃ − KᵀK: column j's lower part P[j.., j] = Q̃[j.., j] − Σ_a K[a, j] K[a, j..], then
    // mirrored
    let k_mat = &st.k_mat;
    for j in 0..nxi {
        let pj = &mut st.p_mat[nxi * j + j..nxi * (j + 1)];
        let qj = &w[nw * j + j..nw * j + nxi];
        match nu {
            // one pass for the usual input sizes (thrusters, wrench)
            8 => sub_ktk::<8>(pj, qj, k_mat, nxi, j),
            6 => sub_ktk::<6>(pj, qj, k_mat, nxi, j),
            _ => {
                pj.copy_from_slice(qj);
                let coef = |a: usize| -k_mat[nxi * a + j];
                let row = |a: usize| &k_mat[nxi * a + j..nxi * (a + 1)];
                let mut a = 0;
                while a + 4 <= nu {
                    axpy_n(
                        pj,
                        [coef(a), coef(a + 1), coef(a + 2), coef(a + 3)],
                        [row(a), row(a + 1), row(a + 2), row(a + 3)],
                    );
                    a += 4;
                }
                while a < nu {
                    axpy_n(pj, [coef(a)], [row(a)]);
                    a += 1;
                }
            }
        }
    }
    for j in 0..nxi {
        let (left, right) = st.p_mat.split_at_mut(nxi * (j + 1));
        for (v, pi) in left[nxi * j + j + 1..]
            .iter()
            .zip(right.chunks_exact_mut(nxi))
        {
            pi[j] = *v;
        }
    }
    true
}

/// dst[i] = q[i] − Σ_a K[a, j] K[a, j + i] (a = 0..NU in order) for K by rows (NU × nxi).
#[inline]
fn sub_ktk<const NU: usize>(dst: &mut [f64], q: &[f64], k: &[f64], nxi: usize, j: usize) {
    let n = dst.len();
    let q = &q[..n];
    let c: [f64; NU] = std::array::from_fn(|a| -k[nxi * a + j]);
    let r: [&[f64]; NU] = std::array::from_fn(|a| &k[nxi * a + j..nxi * a + j + n]);
    for i in 0..n {
        let mut v = q[i];
        for a in 0..NU {
            v += c[a] * r[a][i];
        }
        dst[i] = v;
    }
}

/// y = L⁻¹ y in place (L lower, nu×nu, by rows).
fn forward_sub(l: &[f64], nu: usize, y: &mut [f64]) {
    for a in 0..nu {
        let mut v = y[a];
        for (x, yp) in l[nu * a..nu * a + a].iter().zip(&y[..a]) {
            v -= x * yp;
        }
        y[a] = v / l[nu * a + a];
    }
}

/// y = L⁻ᵀ y in place (L by rows).
fn backward_sub(l: &[f64], nu: usize, y: &mut [f64]) {
    for a in (0..nu).rev() {
        let mut v = y[a];
        for p in a + 1..nu {
            v -= l[nu * p + a] * y[p];
        }
        y[a] = v / l[nu * a + a];
    }
}

impl RiccatiIpm {
    /// Backward matrix recursion with barrier weights `sig` on the inequality rows.
    fn factor(&mut self) -> bool {
        let tn = self.term_n;
        for j in 0..tn {
            for i in 0..=j {
                let v = self.term_base[i + tn * j];
                self.term_p[i + tn * j] = v;
                self.term_p[j + tn * i] = v;
            }
        }
        let nu = self.layout.nu;
        let reg = self.settings.regularization;
        let n = self.stages.len();
        for k in (0..n).rev() {
            let (head, tail) = self.stages.split_at_mut(k + 1);
            let st = &mut head[k];
            st.w.copy_from_slice(&st.base);
            let rows = &self.rows;
            for &r in &rows.by_stage[rows.stage_ptr[k]..rows.stage_ptr[k + 1]] {
                let sg = self.sig[r];
                let range = rows.ptr[r]..rows.ptr[r + 1];
                for ea in range.clone() {
                    for eb in range.clone().filter(|&e| e >= ea) {
                        let (pa, pb) = (rows.pos[ea], rows.pos[eb]);
                        let v = sg * rows.val[ea] * rows.val[eb];
                        st.w[pa.max(pb) + st.nw * pa.min(pb)] += v;
                    }
                }
            }
            let p_next: &[f64] = match tail.first() {
                Some(next) => &next.p_mat,
                None => &self.term_p,
            };
            add_ftpf(st, p_next, &mut self.x_ws);
            if !schur(st, nu, reg) {
                return false;
            }
        }
        true
    }

    /// Stage gradients from `g_ws` (QP order) and dynamics right-hand sides ĉ_k = α·d_k.
    fn rhs_into_stages(&mut self, d: &[f64], alpha: f64) {
        let layout = &self.layout;
        for (k, st) in self.stages.iter_mut().enumerate() {
            for (pos, g) in st.grad.iter_mut().enumerate() {
                let is_aug = pos >= st.nx_in && pos < st.nxi;
                *g = if is_aug { 0.0 } else { self.g_ws[st.vars[pos]] };
            }
            let r0 = layout.eq_index[k];
            let nx_next = layout.nx[k + 1];
            for (r, c) in st.c_hat.iter_mut().enumerate() {
                *c = if r < nx_next { alpha * d[r0 + r] } else { 0.0 };
            }
        }
        for (pv, &c) in self.term_pv.iter_mut().zip(&self.term_vars) {
            *pv = self.g_ws[c];
        }
    }

    /// Backward vector pass and forward rollout: the stage solutions ξ_k, u_k.
    fn riccati_solve(&mut self) {
        let nu = self.layout.nu;
        let n = self.stages.len();
        for k in (0..n).rev() {
            let (head, tail) = self.stages.split_at_mut(k + 1);
            let st = &mut head[k];
            let (p_next, pv_next): (&[f64], &[f64]) = match tail.first() {
                Some(next) => (&next.p_mat, &next.p_vec),
                None => (&self.term_p, &self.term_pv),
            };
            let m = st.nxi_next;
            let t = &mut self.t_ws[..m];
            t.copy_from_slice(pv_next);
            add_cols(t, p_next, m, &st.c_hat);
            let wt = &mut self.x_ws[..st.nw];
            for ((wc, g), e) in wt.iter_mut().zip(&st.grad).zip(st.f_ptr.windows(2)) {
                let mut acc = 0.0;
                for (&r, f) in st.f_row[e[0]..e[1]].iter().zip(&st.f_val[e[0]..e[1]]) {
                    acc += f * t[r];
                }
                *wc = g + acc;
            }
            st.kv.copy_from_slice(&wt[st.nxi..]);
            forward_sub(&st.l, nu, &mut st.kv);
            // p = q̃ − Kᵀ(L⁻¹r̃)
            st.p_vec.copy_from_slice(&wt[..st.nxi]);
            let neg_kv = &mut self.t_ws[..nu];
            for (n, v) in neg_kv.iter_mut().zip(&st.kv) {
                *n = -v;
            }
            add_cols(&mut st.p_vec, &st.k_mat, st.nxi, neg_kv);
        }
        for k in 0..n {
            let (head, tail) = self.stages.split_at_mut(k + 1);
            let st = &mut head[k];
            // u = kv + K ξ
            if st.nxi == 0 {
                st.u.copy_from_slice(&st.kv);
            } else {
                for ((u, ka), kv) in
                    st.u.iter_mut()
                        .zip(st.k_mat.chunks_exact(st.nxi))
                        .zip(&st.kv)
                {
                    *u = kv + dot4(ka, &st.xi);
                }
            }
            backward_sub(&st.l, nu, &mut st.u);
            st.u.iter_mut().for_each(|v| *v = -*v);
            let next: &mut [f64] = match tail.first_mut() {
                Some(next) => &mut next.xi,
                None => &mut self.term_xi,
            };
            next.copy_from_slice(&st.c_hat);
            for c in 0..st.nw {
                let wc = if c < st.nxi {
                    st.xi[c]
                } else {
                    st.u[c - st.nxi]
                };
                if wc != 0.0 {
                    let e = st.f_ptr[c]..st.f_ptr[c + 1];
                    for (&r, f) in st.f_row[e.clone()].iter().zip(&st.f_val[e]) {
                        next[r] += f * wc;
                    }
                }
            }
        }
    }

    /// The stage solutions into `cz` and the co-states into `cy` (QP order).
    fn collect(&mut self) {
        let layout = &self.layout;
        let n = self.stages.len();
        for k in 0..n {
            let st = &self.stages[k];
            let ui = layout.u_index[k];
            self.cz[ui..ui + layout.nu].copy_from_slice(&st.u);
            if k >= 1 {
                let xi = layout.x_index[k];
                self.cz[xi..xi + st.nx_in].copy_from_slice(&st.xi[..st.nx_in]);
            }
            // y_k = −(P_{k+1} ξ_{k+1} + p_{k+1}), state rows only
            let (pm, pv, xn, m): (&[f64], &[f64], &[f64], usize) = match self.stages.get(k + 1) {
                Some(nx) => (&nx.p_mat, &nx.p_vec, &nx.xi, nx.nxi),
                None => (&self.term_p, &self.term_pv, &self.term_xi, self.term_n),
            };
            let (r0, nx) = (layout.eq_index[k], layout.nx[k + 1]);
            let acc = &mut self.t_ws[..nx];
            acc.copy_from_slice(&pv[..nx]);
            add_cols(acc, pm, m, xn);
            for (y, a) in self.cy[r0..r0 + nx].iter_mut().zip(acc.iter()) {
                *y = -a;
            }
        }
        let xi = layout.x_index[n];
        self.cz[xi..xi + self.term_n].copy_from_slice(&self.term_xi);
    }
}

// ---- the interior-point iteration ----

impl RiccatiIpm {
    /// CVXOPT's start: the Newton system with unit barrier weights for (z, y), then ŝ = b_in − A_in z
    /// and λ̂ = −ŝ, each shifted into the interior.
    fn cold_start(&mut self, q: &[f64], a: &CscMatrix<f64>, b: &[f64]) -> bool {
        self.sig.fill(1.0);
        if !self.factor() {
            return false;
        }
        // gradient q − A_inᵀ b_in, equality right-hand side b_eq
        self.g_ws.copy_from_slice(q);
        a_t_mul(
            a,
            &self.a_split,
            &[],
            &b[self.n_eq..],
            self.n_eq,
            -1.0,
            &mut self.g_ws,
        );
        self.rhs_into_stages(&b[..self.n_eq], 1.0);
        self.riccati_solve();
        self.collect();
        self.z.copy_from_slice(&self.cz);
        self.y.copy_from_slice(&self.cy);
        self.s.copy_from_slice(&b[self.n_eq..]);
        let mut dummy: [f64; 0] = [];
        a_mul(
            a,
            &self.a_split,
            &self.z,
            self.n_eq,
            -1.0,
            &mut dummy,
            &mut self.s,
        );
        for (l, s) in self.lam.iter_mut().zip(&self.s) {
            *l = -s;
        }
        shift_interior(&mut self.s);
        shift_interior(&mut self.lam);
        true
    }

    /// Inputs from the guess, states rolled out through the dynamics, slacks at least
    /// `warm_slack_min` (relative) inside, duals λ = μ₀/s with μ₀ the mean slack times the dual scale.
    fn warm_start(&mut self, guess: &[f64], a: &CscMatrix<f64>, b: &[f64]) -> bool {
        let layout = &self.layout;
        let nu = layout.nu;
        self.z.fill(0.0);
        for k in 0..layout.horizon {
            let ui = layout.u_index[k];
            self.z[ui..ui + nu].copy_from_slice(&guess[ui..ui + nu]);
        }
        for (k, st) in self.stages.iter().enumerate() {
            let r0 = layout.eq_index[k];
            let x_next = if k < layout.horizon {
                layout.x_index[k + 1]
            } else {
                0
            };
            for r in 0..layout.nx[k + 1] {
                self.z[x_next + r] = b[r0 + r];
            }
            for (pos, &c) in st.vars.iter().enumerate() {
                if pos >= st.nx_in && pos < st.nxi {
                    continue;
                }
                let v = self.z[c];
                for e in st.f_ptr[pos]..st.f_ptr[pos + 1] {
                    if st.f_slot[e] != IDENTITY && st.f_row[e] < layout.nx[k + 1] {
                        self.z[x_next + st.f_row[e]] += st.f_val[e] * v;
                    }
                }
            }
        }
        self.y.fill(0.0);
        let floor = self.settings.warm_slack_min * (1.0 + amax(&b[self.n_eq..]));
        self.s.copy_from_slice(&b[self.n_eq..]);
        let mut dummy: [f64; 0] = [];
        a_mul(
            a,
            &self.a_split,
            &self.z,
            self.n_eq,
            -1.0,
            &mut dummy,
            &mut self.s,
        );
        self.s.iter_mut().for_each(|s| *s = s.max(floor));
        let mu0 = floor;
        for (l, s) in self.lam.iter_mut().zip(&self.s) {
            *l = mu0 / s;
        }
        self.z.iter().all(|v| v.is_finite())
    }

    /// r_d, r_e, r_i at the current iterate; returns the objective.
    fn residuals(&mut self, p: &CscMatrix<f64>, q: &[f64], a: &CscMatrix<f64>, b: &[f64]) -> f64 {
        p_mul(p, &self.z, &mut self.hz);
        let obj = 0.5 * dot(&self.z, &self.hz) + dot(q, &self.z);
        for ((r, h), qi) in self.rd.iter_mut().zip(&self.hz).zip(q) {
            *r = h + qi;
        }
        a_t_mul(
            a,
            &self.a_split,
            &self.y,
            &self.lam,
            self.n_eq,
            1.0,
            &mut self.rd,
        );
        for (r, bi) in self.re.iter_mut().zip(&b[..self.n_eq]) {
            *r = -bi;
        }
        for ((r, bi), s) in self.ri.iter_mut().zip(&b[self.n_eq..]).zip(&self.s) {
            *r = s - bi;
        }
        a_mul(
            a,
            &self.a_split,
            &self.z,
            self.n_eq,
            1.0,
            &mut self.re,
            &mut self.ri,
        );
        obj
    }

    /// Scaled primal and dual residuals (max-norm) and the gap sᵀλ.
    fn measures(&self, q: &[f64], b: &[f64]) -> (f64, f64, f64) {
        let prim = amax(&self.re).max(amax(&self.ri)) / (1.0 + amax(b));
        let dual = amax(&self.rd) / (1.0 + amax(q).max(amax(&self.hz)));
        (prim, dual, dot(&self.s, &self.lam))
    }

    /// The termination test with the tolerances scaled by `relax`.
    fn meets(&self, prim: f64, dual: f64, gap: f64, obj: f64, relax: f64) -> bool {
        let t = &self.settings;
        prim <= relax * t.tol_feas
            && dual <= relax * t.tol_feas
            && (gap <= relax * t.tol_gap_abs || gap <= relax * t.tol_gap_rel * obj.abs())
            && obj.is_finite()
    }

    /// One Mehrotra predictor-corrector iteration. False on a numerical failure.
    fn iterate(&mut self, p: &CscMatrix<f64>, a: &CscMatrix<f64>) -> bool {
        let m = self.n_in.max(1) as f64;
        let mut sig_max: f64 = 0.0;
        for ((sg, l), s) in self.sig.iter_mut().zip(&self.lam).zip(&self.s) {
            *sg = l / s;
            sig_max = sig_max.max(*sg);
        }
        self.refine_now = sig_max > REFINE_SIGMA;
        if !self.factor() {
            return false;
        }
        let mu = dot(&self.s, &self.lam) / m;
        // predictor: r_c = s∘λ
        for ((rc, s), l) in self.rc.iter_mut().zip(&self.s).zip(&self.lam) {
            *rc = s * l;
        }
        self.newton(p, a);
        let alpha_aff =
            step_to_boundary(&self.s, &self.ds).min(step_to_boundary(&self.lam, &self.dlam));
        let mu_aff = self
            .s
            .iter()
            .zip(&self.ds)
            .zip(self.lam.iter().zip(&self.dlam))
            .map(|((s, ds), (l, dl))| (s + alpha_aff * ds) * (l + alpha_aff * dl))
            .sum::<f64>()
            / m;
        let sigma = if mu > 0.0 {
            (mu_aff / mu).clamp(0.0, 1.0).powi(3)
        } else {
            0.0
        };
        self.ds_aff.copy_from_slice(&self.ds);
        self.dlam_aff.copy_from_slice(&self.dlam);
        // corrector: r_c = s∘λ + Δs_aff∘Δλ_aff − σμ
        for i in 0..self.n_in {
            self.rc[i] = self.s[i] * self.lam[i] + self.ds_aff[i] * self.dlam_aff[i] - sigma * mu;
        }
        self.newton(p, a);
        let alpha_max =
            step_to_boundary(&self.s, &self.ds).min(step_to_boundary(&self.lam, &self.dlam));
        let alpha = (self.settings.max_step_fraction * alpha_max).min(1.0);
        let finite = self
            .dz
            .iter()
            .chain(&self.dy)
            .chain(&self.dlam)
            .all(|v| v.is_finite());
        if !finite {
            return false;
        }
        for (v, d) in self.z.iter_mut().zip(&self.dz) {
            *v += alpha * d;
        }
        for (v, d) in self.y.iter_mut().zip(&self.dy) {
            *v += alpha * d;
        }
        for (v, d) in self.lam.iter_mut().zip(&self.dlam) {
            *v += alpha * d;
        }
        for (v, d) in self.s.iter_mut().zip(&self.ds) {
            *v += alpha * d;
        }
        true
    }

    /// The Newton direction for the complementarity right-hand side `rc` (factorisation done):
    /// the full system
    ///
    /// ```text
    /// P Δz + A_eqᵀΔy + A_inᵀΔλ = −r_d,  A_eqΔz = −r_e,  A_inΔz + Δs = −r_i,  S Δλ + Λ Δs = −r_c
    /// ```
    ///
    /// solved through the reduced (Riccati) system, then refined on this unreduced system: its
    /// residual is computed from the exact data, each block in its own scale, and the correction
    /// is solved with the same factorisation. Refining the reduced system instead would measure
    /// the residual through Σ = Λ/S, whose entries grow without bound on the active rows, and
    /// would leave the dual residual of the step at ε·max Σ.
    fn newton(&mut self, p: &CscMatrix<f64>, a: &CscMatrix<f64>) {
        for (r, v) in self.rho_z.iter_mut().zip(&self.rd) {
            *r = -v;
        }
        for (r, v) in self.rho_e.iter_mut().zip(&self.re) {
            *r = -v;
        }
        for (r, v) in self.rho_i.iter_mut().zip(&self.ri) {
            *r = -v;
        }
        for (r, v) in self.rho_c.iter_mut().zip(&self.rc) {
            *r = -v;
        }
        self.kkt_solve(false);
        let tol = REFINE_TOL;
        let scale_d = 1.0 + amax(&self.rd);
        let scale_e = 1.0 + amax(&self.re);
        let scale_i = 1.0 + amax(&self.ri);
        let scale_c = 1.0 + amax(&self.rc);
        let steps = if self.refine_now {
            self.settings.refine_steps
        } else {
            0
        };
        for _ in 0..steps {
            // e₁ = −r_d − (PΔz + A_eqᵀΔy + A_inᵀΔλ)
            p_mul(p, &self.dz, &mut self.rho_z);
            a_t_mul(
                a,
                &self.a_split,
                &self.dy,
                &self.dlam,
                self.n_eq,
                1.0,
                &mut self.rho_z,
            );
            for (r, v) in self.rho_z.iter_mut().zip(&self.rd) {
                *r = -v - *r;
            }
            // e₂ = −r_e − A_eqΔz, e₃ = −r_i − A_inΔz − Δs
            for (r, v) in self.rho_e.iter_mut().zip(&self.re) {
                *r = -v;
            }
            for ((r, v), d) in self.rho_i.iter_mut().zip(&self.ri).zip(&self.ds) {
                *r = -v - d;
            }
            a_mul(
                a,
                &self.a_split,
                &self.dz,
                self.n_eq,
                -1.0,
                &mut self.rho_e,
                &mut self.rho_i,
            );
            // e₄ = −r_c − SΔλ − ΛΔs
            for i in 0..self.n_in {
                self.rho_c[i] = -self.rc[i] - self.s[i] * self.dlam[i] - self.lam[i] * self.ds[i];
            }
            if amax(&self.rho_z) <= tol * scale_d
                && amax(&self.rho_e) <= tol * scale_e
                && amax(&self.rho_i) <= tol * scale_i
                && amax(&self.rho_c) <= tol * scale_c
            {
                break;
            }
            self.kkt_solve(true);
        }
    }

    /// One solve of the Newton system for the right-hand side (e₁, e₂, e₃, e₄) in
    /// (`rho_z`, `rho_e`, `rho_i`, `rho_c`) with the present factorisation: Δλ = S⁻¹e₄ − ΣΔs,
    /// Δs = e₃ − A_inΔz leave (P + A_inᵀΣA_in)Δz + A_eqᵀΔy = e₁ − A_inᵀ(S⁻¹e₄ − Σe₃),
    /// A_eqΔz = e₂, one Riccati pass. Writes the solution into (Δz, Δy, Δs, Δλ), or adds it.
    fn kkt_solve(&mut self, add: bool) {
        // w = S⁻¹e₄ − Σe₃ (kept in `w_in`)
        for i in 0..self.n_in {
            self.w_in[i] = (self.rho_c[i] - self.lam[i] * self.rho_i[i]) / self.s[i];
        }
        // the Riccati pass solves H̃Δz + A_eqᵀΔy = −g: g = A_inᵀw − e₁
        for (g, e) in self.g_ws.iter_mut().zip(&self.rho_z) {
            *g = -e;
        }
        self.rows.mul_t(&self.w_in, 1.0, &mut self.g_ws);
        let rho_e = std::mem::take(&mut self.rho_e);
        self.rhs_into_stages(&rho_e, 1.0);
        self.rho_e = rho_e;
        self.riccati_solve();
        self.collect();
        // Δs = e₃ − A_inΔz, Δλ = w + Σ A_inΔz = (e₄ − ΛΔs)/S
        self.cs.copy_from_slice(&self.rho_i);
        self.rows.mul(&self.cz, -1.0, &mut self.cs);
        for i in 0..self.n_in {
            self.cl[i] = (self.rho_c[i] - self.lam[i] * self.cs[i]) / self.s[i];
        }
        let put = |dst: &mut [f64], src: &[f64]| {
            if add {
                dst.iter_mut().zip(src).for_each(|(d, s)| *d += s);
            } else {
                dst.copy_from_slice(src);
            }
        };
        put(&mut self.dz, &self.cz);
        put(&mut self.dy, &self.cy);
        put(&mut self.ds, &self.cs);
        put(&mut self.dlam, &self.cl);
    }

    /// The solution in clarabel's convention.
    fn write_out(&mut self) {
        let n_eq = self.n_eq;
        self.dual_out[..n_eq].copy_from_slice(&self.y);
        self.dual_out[n_eq..].copy_from_slice(&self.lam);
        self.slack_out[..n_eq].fill(0.0);
        self.slack_out[n_eq..].copy_from_slice(&self.s);
    }
}

/// v ← v + (1 + max(0, −min v)) when min v ≤ 0 (CVXOPT's shift into the cone's interior).
fn shift_interior(v: &mut [f64]) {
    let alpha = -v.iter().copied().fold(f64::INFINITY, f64::min);
    if alpha >= -1e-8 {
        let add = 1.0 + alpha.max(0.0);
        v.iter_mut().for_each(|x| *x += add);
    }
}
