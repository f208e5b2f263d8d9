//! The Riccati interior-point backend against clarabel, the independent implementation, on the
//! MPC's own QPs: every cycle of closed-loop runs (the bench's circle, station keeping in a current,
//! a coupled step, a saturating demand, the other parameter set, the robustness grid's plant lags,
//! horizons 10 and 40, the wrench variant), and random feasible and infeasible perturbations of
//! them. Both solve each QP from scratch at tight tolerance; the inputs must agree to 1e-6 N, the
//! objectives to 1e-6 relative, the Riccati solution must satisfy the constraints, and both must call
//! the same QPs infeasible. Never compared with the Riccati backend's own earlier output.
//!
//! The thrusts of the far stages are ill-conditioned (clarabel's solutions at tolerances 1e-10 to
//! 1e-12 differ there by up to 1e-3 N while the objectives agree to ~1e-14 relative), so a
//! reference solve at tolerance 1e-12 is itself only accurate to ~1e-6 N
//! and on a few QPs clarabel stops at its reduced accuracy (`AlmostSolved`) or needs ~100
//! iterations and lands 1e-5..1e-3 N away from the optimum. Where clarabel's thrusts and the
//! Riccati backend's differ by more than the tolerance, or clarabel reports reduced accuracy, the
//! reference is clarabel's solution *polished*: the equality-constrained QP on clarabel's active set
//! (rows with z > s) solved by a dense LU of its KKT matrix, accepted only if it is primal feasible
//! and its multipliers are non-negative, i.e. it is the KKT point of the QP to round-off. The
//! Riccati backend never enters the reference.
// Index loops over parallel arrays.
#![allow(clippy::needless_range_loop)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::{DMatrix, DVector, Vector3, Vector6};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rovctl::actuation::{thruster_matrix, Matrix6x8, Vector8};
use rovctl::config;
use rovctl::control::mpc::{
    Backend, IpmSettings, Mpc, MpcSettings, QpStatus, QpView, RiccatiIpm, StageLayout, Variant,
};
use rovctl::control::RefPoint;
use rovctl::model::{self, Environment, Integrator, State, Vehicle};

/// Thrusts agree to 1e-6 relative: |Δu| ≤ 1e-6 (1 + |u|) N (absolute worst reported).
const U_TOL_N: f64 = 1e-6;
const OBJ_RTOL: f64 = 1e-6;

/// One QP as the MPC built it (copied out of the view).
#[derive(Clone)]
struct Qp {
    layout: StageLayout,
    p: CscMatrix<f64>,
    q: Vec<f64>,
    a: CscMatrix<f64>,
    b: Vec<f64>,
    n_eq: usize,
}

fn copy_qp(view: &QpView<'_>, layout: &StageLayout) -> Qp {
    Qp {
        layout: layout.clone(),
        p: view.p_upper.clone(),
        q: view.q.to_vec(),
        a: view.a.clone(),
        b: view.b.to_vec(),
        n_eq: view.n_eq,
    }
}

/// Tight settings for both solvers (the comparison is about the solution, not the real time).
fn tight_ipm() -> IpmSettings {
    IpmSettings {
        tol_feas: 1e-11,
        tol_gap_abs: 1e-11,
        tol_gap_rel: 0.0,
        max_iter: 200,
        time_budget_s: 1e3,
        ..IpmSettings::default()
    }
}

/// Clarabel's status, primal x, objective, duals z and slacks s.
type ClarabelSolution = (SolverStatus, Vec<f64>, f64, Vec<f64>, Vec<f64>);

fn clarabel_solve(qp: &Qp) -> ClarabelSolution {
    let settings = DefaultSettings::<f64> {
        verbose: false,
        presolve_enable: false,
        tol_gap_abs: 1e-12,
        tol_gap_rel: 1e-15,
        tol_feas: 1e-12,
        max_iter: 200,
        ..Default::default()
    };
    let cones = [
        SupportedConeT::ZeroConeT(qp.n_eq),
        SupportedConeT::NonnegativeConeT(qp.b.len() - qp.n_eq),
    ];
    let mut solver = DefaultSolver::new(&qp.p, &qp.q, &qp.a, &qp.b, &cones, settings)
        .expect("clarabel takes the QP");
    solver.solve();
    let sol = &solver.solution;
    (
        sol.status,
        sol.x.clone(),
        sol.obj_val,
        sol.z.clone(),
        sol.s.clone(),
    )
}

/// The symmetric P from its upper triangle, dense.
fn dense_p(qp: &Qp) -> DMatrix<f64> {
    let n = qp.p.n;
    let mut p = DMatrix::zeros(n, n);
    for c in 0..n {
        for idx in qp.p.colptr[c]..qp.p.colptr[c + 1] {
            let r = qp.p.rowval[idx];
            p[(r, c)] += qp.p.nzval[idx];
            if r != c {
                p[(c, r)] += qp.p.nzval[idx];
            }
        }
    }
    p
}

/// Clarabel's solution polished on its active set (see the module doc): the minimiser of the QP
/// with the equality rows and the rows where clarabel's dual exceeds its slack held as equalities,
/// by a dense LU of [P Aᵀ_E; A_E 0]. Where that point violates a row, the row joins the set; where
/// an active row's multiplier is negative, it leaves (a primal-dual active-set correction from
/// clarabel's guess, at most 20 rounds). `None` unless a set is found whose point is primal
/// feasible (1e-9) with non-negative multipliers (1e-9 of their largest): then it is the QP's KKT
/// point, to round-off. Returns (x, objective).
fn polished(qp: &Qp, z: &[f64], s: &[f64]) -> Option<(Vec<f64>, f64)> {
    let n = qp.a.n;
    let m = qp.b.len();
    let mut active: Vec<bool> = (0..m).map(|r| r < qp.n_eq || z[r] > s[r]).collect();
    let mut a = DMatrix::zeros(m, n);
    for c in 0..n {
        for idx in qp.a.colptr[c]..qp.a.colptr[c + 1] {
            a[(qp.a.rowval[idx], c)] += qp.a.nzval[idx];
        }
    }
    let p = dense_p(qp);
    let scale_b = 1.0 + qp.b.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for _ in 0..20 {
        let rows: Vec<usize> = (0..m).filter(|&r| active[r]).collect();
        let ne = rows.len();
        let mut k = DMatrix::zeros(n + ne, n + ne);
        k.view_mut((0, 0), (n, n)).copy_from(&p);
        let mut rhs = DVector::zeros(n + ne);
        for i in 0..n {
            rhs[i] = -qp.q[i];
        }
        for (j, &r) in rows.iter().enumerate() {
            for c in 0..n {
                k[(n + j, c)] = a[(r, c)];
                k[(c, n + j)] = a[(r, c)];
            }
            rhs[n + j] = qp.b[r];
        }
        let sol = k.lu().solve(&rhs)?;
        let xv = DVector::from_iterator(n, sol.rows(0, n).iter().copied());
        let ax = &a * &xv;
        let nu_max = sol.rows(n, ne).iter().fold(1.0_f64, |m, v| m.max(v.abs()));
        let mut changed = false;
        for r in qp.n_eq..m {
            if !active[r] && ax[r] > qp.b[r] + 1e-9 * scale_b {
                active[r] = true;
                changed = true;
            }
        }
        for (j, &r) in rows.iter().enumerate() {
            if r >= qp.n_eq && sol[n + j] < -1e-9 * nu_max {
                active[r] = false;
                changed = true;
            }
        }
        if !changed {
            let obj = 0.5 * xv.dot(&(&p * &xv))
                + qp.q.iter().zip(xv.iter()).map(|(a, b)| a * b).sum::<f64>();
            return Some((xv.iter().copied().collect(), obj));
        }
    }
    None
}

/// Largest thrust difference relative to 1 + |u| (as the test bounds it).
fn worst_u(qp: &Qp, z: &[f64], x_ref: &[f64]) -> f64 {
    let mut worst: f64 = 0.0;
    for k in 0..qp.layout.horizon {
        let ui = qp.layout.u_index[k];
        for i in 0..qp.layout.nu {
            let d = (z[ui + i] - x_ref[ui + i]).abs() / (1.0 + x_ref[ui + i].abs());
            worst = worst.max(d);
        }
    }
    worst
}

/// Worst differences found over a set of QPs.
#[derive(Debug, Default)]
struct Tally {
    qps: usize,
    infeasible: usize,
    worst_u_n: f64,
    worst_obj_rel: f64,
    worst_violation: f64,
    max_iter: u32,
    /// The most iterations of the warm-started solve.
    max_iter_warm: u32,
    /// QPs on which the reference is clarabel's polished solution.
    polished: usize,
}

/// The largest violation of A_in z ≤ b_in and the largest dynamics residual.
fn violation(qp: &Qp, z: &[f64]) -> f64 {
    let mut az = vec![0.0; qp.b.len()];
    for c in 0..qp.a.n {
        for idx in qp.a.colptr[c]..qp.a.colptr[c + 1] {
            az[qp.a.rowval[idx]] += qp.a.nzval[idx] * z[c];
        }
    }
    let mut worst: f64 = 0.0;
    for (r, (ax, b)) in az.iter().zip(&qp.b).enumerate() {
        let v = if r < qp.n_eq { (ax - b).abs() } else { ax - b };
        worst = worst.max(v);
    }
    worst
}

fn compare(qp: &Qp, tally: &mut Tally, what: &str) {
    let mut ipm = RiccatiIpm::new(&qp.layout, &qp.p, &qp.a, tight_ipm()).expect("structure");
    let rep = ipm.solve(&qp.p, &qp.q, &qp.a, &qp.b, None);
    let (status, x_cl, obj_cl, z_cl, s_cl) = clarabel_solve(qp);
    let x_shift = x_cl.clone();
    tally.qps += 1;
    let clarabel_infeasible = matches!(
        status,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible
    );
    if clarabel_infeasible {
        tally.infeasible += 1;
        assert_eq!(
            rep.status,
            QpStatus::Infeasible,
            "{what}: clarabel says infeasible"
        );
        return;
    }
    assert!(
        matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved),
        "{what}: clarabel {status:?}"
    );
    // at this tolerance the last digits are round-off: 100× the tolerance (AlmostSolved) is accepted
    assert!(
        matches!(rep.status, QpStatus::Solved | QpStatus::AlmostSolved),
        "{what}: riccati {rep:?}"
    );
    tally.max_iter = tally.max_iter.max(rep.iterations);
    let z = ipm.primal();
    let (x_ref, obj_ref) = if status != SolverStatus::Solved || worst_u(qp, z, &x_cl) > U_TOL_N {
        match polished(qp, &z_cl, &s_cl) {
            Some(p) => {
                tally.polished += 1;
                p
            }
            None => (x_cl, obj_cl),
        }
    } else {
        (x_cl, obj_cl)
    };
    for k in 0..qp.layout.horizon {
        let ui = qp.layout.u_index[k];
        for i in 0..qp.layout.nu {
            let d = (z[ui + i] - x_ref[ui + i]).abs();
            tally.worst_u_n = tally.worst_u_n.max(d);
            assert!(
                d <= U_TOL_N * (1.0 + x_ref[ui + i].abs()),
                "{what}: u[{k}][{i}] {} vs clarabel {}",
                z[ui + i],
                x_ref[ui + i]
            );
        }
    }
    let rel = (rep.obj_val - obj_ref).abs() / (1.0 + obj_ref.abs());
    tally.worst_obj_rel = tally.worst_obj_rel.max(rel);
    assert!(
        rel <= OBJ_RTOL,
        "{what}: objective {} vs {obj_ref}",
        rep.obj_val
    );
    let v = violation(qp, z);
    tally.worst_violation = tally.worst_violation.max(v);
    assert!(v <= 1e-7, "{what}: constraint violation {v}");

    // The warm start the MPC uses: inputs from a plan shifted by one stage (here clarabel's, the
    // last stage repeated), same tolerance, same reference.
    let (nu, n) = (qp.layout.nu, qp.layout.horizon);
    let mut guess = vec![0.0; qp.q.len()];
    for k in 0..n {
        let (dst, src) = (qp.layout.u_index[k], qp.layout.u_index[(k + 1).min(n - 1)]);
        guess[dst..dst + nu].copy_from_slice(&x_shift[src..src + nu]);
    }
    let warm_settings = IpmSettings {
        warm_start: true,
        ..tight_ipm()
    };
    let mut warm = RiccatiIpm::new(&qp.layout, &qp.p, &qp.a, warm_settings).expect("structure");
    let rep_w = warm.solve(&qp.p, &qp.q, &qp.a, &qp.b, Some(&guess));
    assert!(
        matches!(rep_w.status, QpStatus::Solved | QpStatus::AlmostSolved),
        "{what}: warm-started riccati {rep_w:?}"
    );
    tally.max_iter_warm = tally.max_iter_warm.max(rep_w.iterations);
    let d = worst_u(qp, warm.primal(), &x_ref);
    assert!(
        d <= U_TOL_N,
        "{what}: warm-started thrusts {d:e} (relative) from the reference"
    );
    let rel = (rep_w.obj_val - obj_ref).abs() / (1.0 + obj_ref.abs());
    assert!(
        rel <= OBJ_RTOL,
        "{what}: warm-started objective {rel:e} (relative)"
    );
}

// ---- closed-loop QPs ----

struct Rig {
    vehicle: Vehicle,
    b: Matrix6x8,
    limits: rovctl::actuation::ThrustLimits,
}

fn rig() -> Rig {
    let vehicle =
        Vehicle::new(config::vehicle::load(None).expect("vehicle file")).expect("vehicle");
    let act = config::actuation::load(None).expect("thruster file");
    Rig {
        vehicle,
        b: thruster_matrix(&act.geometry),
        limits: act.curves.limits(16.0),
    }
}

fn settings(horizon: usize) -> MpcSettings {
    let mut s = config::mpc::load(None).expect("shipped mpc.toml");
    s.time_budget_s = 1.0;
    s.horizon = horizon;
    s.rate_stages = s.rate_stages.min(horizon);
    s
}

/// How the reference moves.
#[derive(Clone, Copy)]
enum Motion {
    /// The bench's 3 m circle at 0.4 m/s with a ±0.5 m depth wave.
    Circle,
    /// A fixed setpoint (x, y, z, yaw).
    Hold(f64, f64, f64, f64),
}

fn reference(motion: Motion, t_s: f64, n: usize, dt: f64) -> Vec<RefPoint> {
    (0..=n)
        .map(|k| match motion {
            Motion::Circle => {
                let (r, v) = (3.0, 0.4);
                let w = v / r;
                let a = w * (t_s + k as f64 * dt);
                RefPoint {
                    eta: Vector6::new(
                        r * a.cos(),
                        r * a.sin(),
                        2.0 + 0.5 * (2.0 * a).sin(),
                        0.0,
                        0.0,
                        model::wrap_pi(a + std::f64::consts::FRAC_PI_2),
                    ),
                    nu: Vector6::new(v, 0.0, w * (2.0 * a).cos(), 0.0, 0.0, w),
                }
            }
            Motion::Hold(x, y, z, yaw) => RefPoint {
                eta: Vector6::new(x, y, z, 0.0, 0.0, yaw),
                nu: Vector6::zeros(),
            },
        })
        .collect()
}

/// A closed-loop run (plant with the given vehicle, thruster lag and NED current) that hands
/// every cycle's QP to `each`.
struct Run<'a> {
    plant: &'a Vehicle,
    plant_lag_s: f64,
    current_ned: Vector3<f64>,
    motion: Motion,
    cycles: usize,
}

fn closed_loop(rig: &Rig, s: MpcSettings, run: &Run<'_>, mut each: impl FnMut(&Qp, usize)) {
    let n = s.horizon;
    let dt = s.dt_s;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let layout = mpc.stage_layout();
    let mut x = State::zeros();
    x[6] = 2.0;
    x[8] = 1.0;
    let mut u = Vector8::zeros();
    let mut delivered = Vector8::zeros();
    for c in 0..run.cycles {
        let r = reference(run.motion, c as f64 * dt, n, dt);
        let mut x_hat = x;
        x_hat[11] = model::wrap_pi(x_hat[11]);
        let o = mpc.step(&x_hat, &r, &rig.limits, &u);
        if o.report.status != QpStatus::NotRun {
            each(&copy_qp(&mpc.qp_view(), &layout), c);
        }
        if let Some(out) = o.output() {
            u = out.forces_n.unwrap_or_else(|| {
                let bbt = rig.b * rig.b.transpose();
                rig.b.transpose() * bbt.try_inverse().expect("rank 6") * out.tau
            });
        }
        let h = dt / 5.0;
        for _ in 0..5 {
            let blend = if run.plant_lag_s > 0.0 {
                1.0 - (-h / run.plant_lag_s).exp()
            } else {
                1.0
            };
            delivered += (u - delivered) * blend;
            let env = Environment {
                nu_c: model::current_body(&model::eta(&x), &run.current_ned),
                tau_ext: Vector6::zeros(),
            };
            x = run
                .plant
                .step(&x, &(rig.b * delivered), &env, h, Integrator::Rk4);
        }
    }
}

fn check_run(s: MpcSettings, run_of: impl Fn(&Rig) -> (Motion, f64, Vector3<f64>, usize, bool)) {
    let rig = rig();
    let wu = Vehicle::new(config::vehicle::load_builtin("bluerov2-heavy-wu2018").expect("set B"))
        .expect("vehicle B");
    let (motion, lag, current, cycles, other_plant) = run_of(&rig);
    let run = Run {
        plant: if other_plant { &wu } else { &rig.vehicle },
        plant_lag_s: lag,
        current_ned: current,
        motion,
        cycles,
    };
    let mut tally = Tally::default();
    closed_loop(&rig, s, &run, |qp, c| {
        compare(qp, &mut tally, &format!("cycle {c}"))
    });
    eprintln!("{tally:?}");
    assert!(tally.qps >= cycles / 2, "{tally:?}");
    // the polished reference is for the few QPs clarabel solves less accurately, not the rule
    assert!(tally.polished * 20 <= tally.qps, "{tally:?}");
}

#[test]
fn closed_loop_circle_qps_match_clarabel() {
    check_run(settings(20), |_| {
        (
            Motion::Circle,
            0.15,
            Vector3::new(0.2, 0.0, 0.0),
            300,
            false,
        )
    });
}

#[test]
fn closed_loop_station_keeping_in_a_current_matches_clarabel() {
    check_run(settings(20), |_| {
        (
            Motion::Hold(2.0, 0.0, 1.0, 0.0),
            0.15,
            Vector3::new(0.3, 0.1, 0.0),
            200,
            false,
        )
    });
}

#[test]
fn closed_loop_coupled_step_on_the_other_plant_matches_clarabel() {
    // the robustness grid's corners: faster thrusters than modelled, the Wu 2018 parameter set
    check_run(settings(20), |_| {
        (
            Motion::Hold(4.0, 2.0, 3.0, 1.6),
            0.0,
            Vector3::zeros(),
            250,
            true,
        )
    });
}

#[test]
fn closed_loop_saturating_demand_matches_clarabel() {
    // a setpoint far beyond the leash with a slow plant: thrust and slew limits active
    check_run(settings(20), |_| {
        (
            Motion::Hold(30.0, -20.0, 10.0, -2.5),
            0.3,
            Vector3::new(0.5, 0.0, 0.0),
            200,
            false,
        )
    });
}

#[test]
fn closed_loop_short_and_long_horizons_match_clarabel() {
    check_run(settings(10), |_| {
        (Motion::Circle, 0.15, Vector3::zeros(), 150, false)
    });
    check_run(settings(40), |_| {
        (
            Motion::Hold(3.0, 0.0, 2.0, 3.0),
            0.15,
            Vector3::zeros(),
            80,
            false,
        )
    });
}

#[test]
fn wrench_variant_and_clarabel_backend_qps_match() {
    let mut s = settings(20);
    s.variant = Variant::Wrench;
    check_run(s, |_| {
        (
            Motion::Hold(2.0, 1.0, 2.0, 1.0),
            0.15,
            Vector3::zeros(),
            120,
            false,
        )
    });
    // the same QPs whichever backend drives the loop
    let mut s = settings(20);
    s.solver.backend = Backend::Clarabel;
    check_run(s, |_| (Motion::Circle, 0.15, Vector3::zeros(), 100, false));
}

// ---- random perturbations ----

/// QPs of a short closed loop, kept for perturbation.
fn base_qps(count: usize) -> Vec<Qp> {
    let rig = rig();
    let run = Run {
        plant: &rig.vehicle,
        plant_lag_s: 0.15,
        current_ned: Vector3::new(0.2, 0.0, 0.0),
        motion: Motion::Circle,
        cycles: count * 5,
    };
    let mut out = Vec::new();
    closed_loop(&rig, settings(20), &run, |qp, c| {
        if c % 5 == 0 {
            out.push(qp.clone());
        }
    });
    out
}

/// Random references (linear cost), initial state and nominal residuals (dynamics right-hand
/// side), box and slew limits; with `infeasible`, one component made infeasible on purpose: u_prev
/// three slew steps beyond the box, or an empty box on some stage. Rows as laid out by module `qp`:
/// box rows (u ≤ hi, −u ≤ −lo) per stage, then rate rows (±(u_k − u_{k−1}) ≤ Δ, u₋₁ = u_prev in b).
fn perturb(base: &Qp, rng: &mut SmallRng, infeasible: bool) -> Qp {
    let mut qp = base.clone();
    for v in qp.q.iter_mut() {
        *v = *v * rng.random_range(0.5..1.5) + rng.random_range(-1.0..1.0);
    }
    for v in qp.b[..qp.n_eq].iter_mut() {
        *v += rng.random_range(-0.05..0.05);
    }
    let nu = qp.layout.nu;
    let n = qp.layout.horizon;
    let hi: Vec<f64> = (0..nu).map(|_| rng.random_range(5.0..50.0)).collect();
    let lo: Vec<f64> = (0..nu).map(|_| rng.random_range(-40.0..-5.0)).collect();
    let du = rng.random_range(2.0..30.0);
    let mut u_prev: Vec<f64> = (0..nu).map(|i| rng.random_range(lo[i]..hi[i])).collect();
    let bad = rng.random_range(0..nu);
    let bad_stage = rng.random_range(0..n);
    let empty_box = rng.random_range(0..2) == 1;
    if infeasible && !empty_box {
        u_prev[bad] = hi[bad] + 3.0 * du;
    }
    let box0 = qp.n_eq;
    let rate0 = box0 + 2 * nu * n;
    let rate_stages = (qp.b.len() - rate0) / (2 * nu);
    for k in 0..n {
        for i in 0..nu {
            let lo_ki = if infeasible && empty_box && k == bad_stage && i == bad {
                hi[i] + 1.0
            } else {
                lo[i]
            };
            qp.b[box0 + 2 * nu * k + i] = hi[i];
            qp.b[box0 + 2 * nu * k + nu + i] = -lo_ki;
        }
    }
    for k in 0..rate_stages {
        for i in 0..nu {
            let prev = if k == 0 { u_prev[i] } else { 0.0 };
            qp.b[rate0 + 2 * nu * k + i] = du + prev;
            qp.b[rate0 + 2 * nu * k + nu + i] = du - prev;
        }
    }
    qp
}

#[test]
fn random_feasible_and_infeasible_qps_agree_with_clarabel() {
    let bases = base_qps(40);
    let mut rng = SmallRng::seed_from_u64(0x1bad_5eed);
    let mut tally = Tally::default();
    for (i, base) in bases.iter().enumerate() {
        for rep in 0..6 {
            let infeasible = rep % 3 == 2;
            let qp = perturb(base, &mut rng, infeasible);
            compare(&qp, &mut tally, &format!("base {i} perturbation {rep}"));
        }
    }
    eprintln!("{tally:?}");
    assert!(tally.infeasible >= 40, "{tally:?}");
    assert!(tally.polished * 20 <= tally.qps, "{tally:?}");
    assert!(tally.qps - tally.infeasible >= 120, "{tally:?}");
}
