//! Closed-loop and QP-level tests of the real-time-iteration MPC (not timed).
//!
//! The plant is the model itself (`Vehicle::step`, RK4 in 10 ms sub-steps) with the shipped vehicle
//! and thruster files; thrust limits come from the T200 tables at the stated voltage.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Vector3, Vector6};
use rovctl::actuation::{thruster_matrix, Matrix6x8, ThrustLimits, Vector8};
use rovctl::config;
use rovctl::control::mpc::{
    FailReason, Mpc, MpcCommand, MpcOutcome, MpcSettings, QpStatus, Variant,
};
use rovctl::control::reference::ReferenceGenerator;
use rovctl::control::{ControlOutput, RefPoint, Setpoint};
use rovctl::model::{self, Environment, Integrator, State, Vehicle};

struct Rig {
    vehicle: Vehicle,
    b: Matrix6x8,
    curves: rovctl::actuation::T200Curves,
}

fn rig() -> Rig {
    let vehicle =
        Vehicle::new(config::vehicle::load(None).expect("vehicle file")).expect("vehicle");
    let act = config::actuation::load(None).expect("thruster file");
    Rig {
        vehicle,
        b: thruster_matrix(&act.geometry),
        curves: act.curves,
    }
}

/// The shipped settings with a generous time budget: these tests are not timed, and a loaded
/// machine must not turn them into deadline tests (the deadline path has its own test).
fn settings() -> MpcSettings {
    let mut s = config::mpc::load(None).expect("shipped mpc.toml");
    s.time_budget_s = 1.0;
    s
}

/// A constant setpoint as N + 1 reference samples.
fn hold(n: usize, x_m: f64, y_m: f64, z_m: f64, yaw_rad: f64) -> Vec<RefPoint> {
    vec![
        RefPoint {
            eta: Vector6::new(x_m, y_m, z_m, 0.0, 0.0, yaw_rad),
            nu: Vector6::zeros(),
        };
        n + 1
    ]
}

/// The plant: a vehicle integrated with RK4 in 10 ms sub-steps, behind thrusters whose delivered
/// force follows the command with a first-order lag (the MPC's own figure unless a test says
/// otherwise; 0 = instantaneous).
struct Plant<'a> {
    vehicle: &'a Vehicle,
    b: Matrix6x8,
    lag_s: f64,
    x: State,
    delivered: Vector8,
}

impl<'a> Plant<'a> {
    fn new(vehicle: &'a Vehicle, b: Matrix6x8, lag_s: f64, x0: State) -> Self {
        Self {
            vehicle,
            b,
            lag_s,
            x: x0,
            delivered: Vector8::zeros(),
        }
    }

    /// One control period under the commanded `forces` (N).
    fn step(&mut self, forces: &Vector8, env: &Environment, dt_s: f64) {
        let h = dt_s / 5.0;
        for _ in 0..5 {
            if self.lag_s > 0.0 {
                self.delivered += (forces - self.delivered) * (1.0 - (-h / self.lag_s).exp());
            } else {
                self.delivered = *forces;
            }
            let tau = self.b * self.delivered;
            self.x = self.vehicle.step(&self.x, &tau, env, h, Integrator::Rk4);
        }
    }
}

/// Forces a controller output asks for (the wrench variant leaves allocation to the chain; the
/// minimum-norm allocation is exact inside its conservative box).
fn forces_of(rig: &Rig, out: &ControlOutput) -> Vector8 {
    out.forces_n.unwrap_or_else(|| {
        let bbt = rig.b * rig.b.transpose();
        rig.b.transpose() * bbt.try_inverse().expect("rank 6") * out.tau
    })
}

struct Run {
    x: State,
    forces: Vec<Vector8>,
    outcomes: Vec<MpcOutcome>,
}

fn closed_loop(
    rig: &Rig,
    mpc: &mut Mpc,
    x0: State,
    reference: &[RefPoint],
    limits: &ThrustLimits,
    env: &Environment,
    cycles: usize,
) -> Run {
    let dt = mpc.settings().dt_s;
    let mut plant = Plant::new(&rig.vehicle, rig.b, mpc.settings().thruster_lag_s, x0);
    let mut u = Vector8::zeros();
    let mut forces = Vec::with_capacity(cycles);
    let mut outcomes = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let mut x_hat = plant.x;
        x_hat[11] = model::wrap_pi(x_hat[11]);
        let o = mpc.step(&x_hat, reference, limits, &u);
        if let Some(out) = o.output() {
            u = forces_of(rig, out);
        }
        forces.push(u);
        outcomes.push(o);
        plant.step(&u, env, dt);
    }
    Run {
        x: plant.x,
        forces,
        outcomes,
    }
}

fn pos_err(x: &State, r: &RefPoint) -> f64 {
    (model::eta(x).fixed_rows::<3>(0) - r.eta.fixed_rows::<3>(0)).norm()
}

#[test]
fn drives_the_model_to_a_coupled_setpoint() {
    // 2 m in x and z and a 90° turn at once; the model is exact, so the steady state is the setpoint.
    let rig = rig();
    let s = settings();
    let n = s.horizon;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(16.0);
    let r = hold(n, 2.0, 0.0, 2.0, FRAC_PI_2);
    let run = closed_loop(
        &rig,
        &mut mpc,
        State::zeros(),
        &r,
        &limits,
        &Environment::default(),
        400,
    );
    assert!(
        pos_err(&run.x, &r[0]) < 0.01,
        "position error {}",
        pos_err(&run.x, &r[0])
    );
    assert!(
        model::wrap_pi(run.x[11] - FRAC_PI_2).abs() < 0.01,
        "yaw {}",
        run.x[11]
    );
    assert!(
        run.x[9].abs() < 0.01 && run.x[10].abs() < 0.01,
        "roll/pitch not level"
    );
    assert!(
        model::nu(&run.x).norm() < 0.01,
        "still moving: {}",
        model::nu(&run.x)
    );
    // it got there within 10 s (200 cycles) to 5 cm
    let x_at_10s = {
        let mut m2 = Mpc::new(&rig.vehicle, &rig.b, settings()).expect("mpc");
        closed_loop(
            &rig,
            &mut m2,
            State::zeros(),
            &r,
            &limits,
            &Environment::default(),
            200,
        )
        .x
    };
    assert!(
        pos_err(&x_at_10s, &r[0]) < 0.05,
        "slow: {}",
        pos_err(&x_at_10s, &r[0])
    );
    assert_eq!(mpc.stats().fallbacks, 0);
    assert_eq!(
        mpc.stats().pattern_misses,
        0,
        "structural pattern missed an entry"
    );
}

#[test]
fn never_commands_beyond_the_thruster_limits() {
    // A demand far beyond the thrusters (10 m, half a turn) at a sagging 12 V battery.
    let rig = rig();
    let s = settings();
    let n = s.horizon;
    let rate = s.thrust_rate_limit_n_per_s.expect("rate limit on") * s.dt_s;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(12.0);
    let nominal = rig.curves.limits(16.0);
    assert!(
        limits.max_forward_n < nominal.max_forward_n - 5.0,
        "12 V must be weaker"
    );
    assert!(
        limits.max_forward_n + limits.max_reverse_n > 5.0,
        "T200 limits are asymmetric"
    );
    let r = hold(n, 10.0, -6.0, 4.0, PI);
    let run = closed_loop(
        &rig,
        &mut mpc,
        State::zeros(),
        &r,
        &limits,
        &Environment::default(),
        160,
    );
    let mut prev = Vector8::zeros();
    let (mut hit_fwd, mut hit_rev) = (false, false);
    for f in &run.forces {
        for i in 0..8 {
            assert!(f[i].is_finite());
            assert!(
                f[i] <= limits.max_forward_n,
                "{} > {}",
                f[i],
                limits.max_forward_n
            );
            assert!(
                f[i] >= limits.max_reverse_n,
                "{} < {}",
                f[i],
                limits.max_reverse_n
            );
            assert!(
                (f[i] - prev[i]).abs() <= rate + 1e-9,
                "slew {}",
                f[i] - prev[i]
            );
            hit_fwd |= f[i] > limits.max_forward_n - 0.5;
            hit_rev |= f[i] < limits.max_reverse_n + 0.5;
        }
        prev = *f;
    }
    assert!(
        hit_fwd && hit_rev,
        "the demand should saturate both the forward and the reverse limit"
    );
    assert_eq!(mpc.stats().fallbacks, 0);
}

/// ‖v‖∞
fn amax(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |m, x| m.max(x.abs()))
}

/// y += M x (or Mᵀ x) for a CSC matrix given by its arrays.
fn csc_mul(
    colptr: &[usize],
    rowval: &[usize],
    nzval: &[f64],
    x: &[f64],
    y: &mut [f64],
    transpose: bool,
) {
    for c in 0..colptr.len() - 1 {
        for idx in colptr[c]..colptr[c + 1] {
            let r = rowval[idx];
            if transpose {
                y[c] += nzval[idx] * x[r];
            } else {
                y[r] += nzval[idx] * x[c];
            }
        }
    }
}

/// KKT residuals of min ½xᵀPx + qᵀx s.t. Ax + s = b, s ∈ {0}^n_eq × R₊: (stationarity, primal,
/// complementarity, worst cone violation), each relative to the data's scale.
#[allow(clippy::too_many_arguments)]
fn kkt_residuals(
    p: (&[usize], &[usize], &[f64]),
    q: &[f64],
    a: (&[usize], &[usize], &[f64]),
    b: &[f64],
    n_eq: usize,
    x: &[f64],
    z: &[f64],
    s: &[f64],
) -> (f64, f64, f64, f64) {
    let n = q.len();
    // P is stored as its upper triangle: P x = U x + Uᵀ x − diag(U) x
    let mut px = vec![0.0; n];
    csc_mul(p.0, p.1, p.2, x, &mut px, false);
    csc_mul(p.0, p.1, p.2, x, &mut px, true);
    for c in 0..n {
        for idx in p.0[c]..p.0[c + 1] {
            if p.1[idx] == c {
                px[c] -= p.2[idx] * x[c];
            }
        }
    }
    let mut aty = vec![0.0; n];
    csc_mul(a.0, a.1, a.2, z, &mut aty, true);
    let stat: Vec<f64> = (0..n).map(|i| px[i] + q[i] + aty[i]).collect();
    let mut ax = vec![0.0; b.len()];
    csc_mul(a.0, a.1, a.2, x, &mut ax, false);
    let prim: Vec<f64> = (0..b.len()).map(|i| ax[i] + s[i] - b[i]).collect();
    let mut cone: f64 = 0.0;
    let mut comp: f64 = 0.0;
    for i in 0..b.len() {
        if i < n_eq {
            cone = cone.max(s[i].abs());
        } else {
            cone = cone.max((-s[i]).max(0.0)).max((-z[i]).max(0.0));
            comp = comp.max((s[i] * z[i]).abs());
        }
    }
    let scale_d = 1.0 + amax(q).max(amax(&px)).max(amax(&aty));
    let scale_p = 1.0 + amax(b).max(amax(&ax));
    (
        amax(&stat) / scale_d,
        amax(&prim) / scale_p,
        comp / scale_d,
        cone / scale_p,
    )
}

#[test]
fn qp_solution_satisfies_its_constraints_and_kkt() {
    let rig = rig();
    let s = settings();
    let n = s.horizon;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(14.0);
    let r = hold(n, 6.0, 3.0, 2.0, -2.5);
    // a few cycles into the move, limits active
    let run = closed_loop(
        &rig,
        &mut mpc,
        State::zeros(),
        &r,
        &limits,
        &Environment::default(),
        8,
    );
    let last = run.outcomes.last().expect("ran");
    assert_eq!(last.report.status, QpStatus::Solved);
    let v = mpc.qp_view();
    let (stat, prim, comp, cone) = kkt_residuals(
        (&v.p_upper.colptr, &v.p_upper.rowval, &v.p_upper.nzval),
        v.q,
        (&v.a.colptr, &v.a.rowval, &v.a.nzval),
        v.b,
        v.n_eq,
        v.x,
        v.z,
        v.s,
    );
    assert!(stat < 1e-5, "stationarity {stat:e}");
    assert!(prim < 1e-5, "primal residual {prim:e}");
    assert!(comp < 1e-5, "complementarity {comp:e}");
    assert!(cone < 1e-9, "cone violation {cone:e}");
    // some inequality is active, within 0.01 N of its bound with a clearly positive multiplier
    // (else the test would not exercise the box)
    let active = (v.n_eq..v.b.len())
        .filter(|&i| v.s[i] < 1e-2 && v.z[i] > 1e-3)
        .count();
    assert!(active > 0, "no active constraint");
    // the forces of every stage are within the limits up to the solver's feasibility tolerance
    // (tol_feas relative to the data's scale); the applied forces are clipped exactly
    let tol = mpc.settings().solver.tol_feas * (1.0 + amax(v.b));
    let (lo, hi) = mpc.input_bounds();
    let u = mpc.predicted_inputs();
    for (k, uk) in u.chunks(8).enumerate() {
        for i in 0..8 {
            assert!(
                uk[i] <= hi[i] + tol && uk[i] >= lo[i] - tol,
                "stage {k} thruster {i}: {} not in [{}, {}] ± {tol:e}",
                uk[i],
                lo[i],
                hi[i]
            );
        }
    }
    // Once the plan has settled (30 s more), the nominal trajectory (the shifted plan rolled out through the
    // nonlinear model) and the QP's plan coincide, so the QP's x₁ must match the nonlinear model
    // under u₀ and d̂ to solver accuracy: this checks A_k, B_k and the affine residuals c_k.
    let run = closed_loop(
        &rig,
        &mut mpc,
        run.x,
        &r,
        &limits,
        &Environment::default(),
        600,
    );
    assert!(matches!(
        run.outcomes.last().map(|o| o.command),
        Some(MpcCommand::Fresh(_))
    ));
    let x_hat = mpc.predicted_states()[0];
    let u0 = Vector8::from_column_slice(&mpc.predicted_inputs()[..8]);
    let env = Environment {
        nu_c: Vector6::zeros(),
        tau_ext: *mpc.disturbance_estimate(),
    };
    let x1 = rig.vehicle.step(
        &x_hat,
        &(rig.b * u0),
        &env,
        mpc.settings().dt_s,
        mpc.settings().integrator,
    );
    let x1_qp = mpc.predicted_states()[1];
    assert!(
        (x1 - x1_qp).amax() < 1e-6,
        "x1 mismatch {:e}",
        (x1 - x1_qp).amax()
    );
}

#[test]
fn offset_free_under_a_constant_disturbance_only_with_the_observer() {
    // An unmodelled constant wrench (tether pull, buoyancy error): the plant's τ_ext.
    let rig = rig();
    let tau_ext = Vector6::new(12.0, -8.0, -6.0, 0.0, 0.0, 1.5);
    let env = Environment {
        nu_c: Vector6::zeros(),
        tau_ext,
    };
    let limits = rig.curves.limits(16.0);
    let mut offsets = Vec::new();
    for enabled in [true, false] {
        let mut s = settings();
        s.observer.enabled = enabled;
        let n = s.horizon;
        let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
        let r = hold(n, 1.0, 1.0, 1.0, 0.3);
        let run = closed_loop(&rig, &mut mpc, State::zeros(), &r, &limits, &env, 600);
        let e = pos_err(&run.x, &r[0]);
        let e_yaw = model::wrap_pi(run.x[11] - 0.3).abs();
        if enabled {
            assert!(e < 1e-3, "offset with the observer {e}");
            assert!(e_yaw < 1e-3, "yaw offset with the observer {e_yaw}");
            // with an exact model the estimate converges to the true disturbance
            let d = mpc.disturbance_estimate();
            assert!((d - tau_ext).amax() < 0.05, "d̂ = {d}, τ_ext = {tau_ext}");
        }
        offsets.push(e);
    }
    assert!(
        offsets[1] > 0.02,
        "a 12 N unmodelled force should leave an offset: {}",
        offsets[1]
    );
    assert!(offsets[1] > 50.0 * offsets[0]);
}

#[test]
fn failed_solves_use_the_shifted_solution_then_fall_back_never_non_finite() {
    let rig = rig();
    let s = settings();
    let n = s.horizon;
    let budget = s.time_budget_s;
    let max_iter = s.solver.max_iter;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(16.0);
    let r = hold(n, 2.0, 0.0, 1.0, 0.0);
    let env = Environment::default();
    let lag_s = mpc.settings().thruster_lag_s;
    let mut plant = Plant::new(&rig.vehicle, rig.b, lag_s, State::zeros());
    let mut u = Vector8::zeros();
    let step = |mpc: &mut Mpc, plant: &mut Plant, u: &mut Vector8| {
        let o = mpc.step(&plant.x, &r, &limits, u);
        if let Some(out) = o.output() {
            assert!(out.tau.iter().all(|v| v.is_finite()));
            *u = out.forces_n.expect("thruster variant");
            assert!(u.iter().all(|v| v.is_finite()));
        }
        plant.step(u, &env, 0.05);
        o
    };
    for _ in 0..5 {
        assert!(matches!(
            step(&mut mpc, &mut plant, &mut u).command,
            MpcCommand::Fresh(_)
        ));
    }
    assert!(mpc.set_guards(1, budget));
    let before = *mpc.stats();
    for age in 1..n {
        let o = step(&mut mpc, &mut plant, &mut u);
        match o.command {
            MpcCommand::Shifted { age: a, reason, .. } => {
                assert_eq!(a, age);
                assert_eq!(reason, FailReason::NotConverged(QpStatus::MaxIterations));
            }
            other => panic!("cycle {age}: expected the shifted solution, got {other:?}"),
        }
    }
    let o = step(&mut mpc, &mut plant, &mut u);
    assert!(matches!(
        o.command,
        MpcCommand::Fallback(FailReason::NotConverged(_))
    ));
    assert!(o.output().is_none());
    let st = mpc.stats();
    assert_eq!(st.shifted - before.shifted, (n - 1) as u64);
    assert_eq!(st.fallbacks - before.fallbacks, 1);
    assert_eq!(st.not_converged - before.not_converged, n as u64);

    // a late solve is a failed solve too
    assert!(mpc.set_guards(max_iter, budget));
    assert!(matches!(
        step(&mut mpc, &mut plant, &mut u).command,
        MpcCommand::Fresh(_)
    ));
    assert!(mpc.set_guards(max_iter, 1e-9));
    let o = step(&mut mpc, &mut plant, &mut u);
    assert!(
        matches!(
            o.command,
            MpcCommand::Shifted {
                reason: FailReason::Late,
                ..
            }
        ),
        "{o:?}"
    );
    assert!(mpc.set_guards(max_iter, budget));

    // non-finite input: fallback, no panic, and the next good cycle recovers
    let mut bad = plant.x;
    bad[3] = f64::NAN;
    let o = mpc.step(&bad, &r, &limits, &u);
    assert!(matches!(
        o.command,
        MpcCommand::Fallback(FailReason::BadInput)
    ));
    let short = &r[..n];
    let o = mpc.step(&plant.x, short, &limits, &u);
    assert!(matches!(
        o.command,
        MpcCommand::Fallback(FailReason::BadInput)
    ));
    assert!(matches!(
        step(&mut mpc, &mut plant, &mut u).command,
        MpcCommand::Fresh(_)
    ));
}

#[test]
fn yaw_takes_the_short_way_across_pi() {
    // from ψ = +175° to −175°: 10° through ±180°, not 350° through 0
    let rig = rig();
    let s = settings();
    let n = s.horizon;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(16.0);
    let target = (-175.0_f64).to_radians();
    let r = hold(n, 0.0, 0.0, 0.0, target);
    let mut x0 = State::zeros();
    x0[11] = 175.0_f64.to_radians();
    let dt = mpc.settings().dt_s;
    let mut plant = Plant::new(&rig.vehicle, rig.b, mpc.settings().thruster_lag_s, x0);
    let mut u = Vector8::zeros();
    for _ in 0..200 {
        let mut x_hat = plant.x;
        x_hat[11] = model::wrap_pi(x_hat[11]);
        let o = mpc.step(&x_hat, &r, &limits, &u);
        u = o.output().and_then(|o| o.forces_n).expect("fresh");
        plant.step(&u, &Environment::default(), dt);
        let x = plant.x;
        // unwrapped yaw stays between 175° and 185°(+small overshoot): never heads for 0
        assert!(
            x[11] > 170.0_f64.to_radians(),
            "turned the long way: {}",
            x[11].to_degrees()
        );
    }
    assert!(model::wrap_pi(plant.x[11] - target).abs() < 0.005);
}

#[test]
fn wrench_variant_holds_its_conservative_box_and_reaches_the_setpoint() {
    // also the lag-free stage model (12 states per stage) against an instantaneous plant
    let rig = rig();
    let mut s = settings();
    s.variant = Variant::Wrench;
    s.thruster_lag_s = 0.0;
    let n = s.horizon;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(16.0);
    let r = hold(n, 2.0, -1.0, 1.0, 1.0);
    let run = closed_loop(
        &rig,
        &mut mpc,
        State::zeros(),
        &r,
        &limits,
        &Environment::default(),
        500,
    );
    assert!(pos_err(&run.x, &r[0]) < 0.01, "{}", pos_err(&run.x, &r[0]));
    let (lo, hi) = mpc.input_bounds();
    for o in &run.outcomes {
        let out = o.output().expect("no fallback");
        assert!(
            out.forces_n.is_none(),
            "the wrench variant leaves allocation to the chain"
        );
        for i in 0..6 {
            assert!(out.tau[i] >= lo[i] && out.tau[i] <= hi[i]);
        }
    }
    // the box is an inner box: its minimum-norm allocation never exceeds the thrust limits
    for f in &run.forces {
        let f_sym = limits.max_forward_n.min(-limits.max_reverse_n);
        assert!(f.amax() <= f_sym + 1e-9, "{}", f.amax());
    }
}

#[test]
fn terminal_weight_is_the_validated_dare_solution() {
    let rig = rig();
    let mpc = Mpc::new(&rig.vehicle, &rig.b, settings()).expect("mpc");
    let d = mpc.dare();
    assert!(d.relative_residual < 1e-8, "{}", d.relative_residual);
    assert!(d.closed_loop_radius < 1.0);
    assert!(d.p.clone().cholesky().is_some());
    assert!((&d.p - d.p.transpose()).amax() < 1e-9 * d.p.amax());
    // the terminal weight covers the 6 delivered-wrench states too when the lag state reaches the
    // terminal stage (lag modelled and carried over the whole horizon)
    let s = mpc.settings();
    let nx = if s.thruster_lag_s > 0.0 && s.thruster_lag_stages >= s.horizon {
        18
    } else {
        12
    };
    assert_eq!(d.p.shape(), (nx, nx));
}

#[test]
fn bad_settings_are_rejected_with_the_field() {
    let rig = rig();
    let mut s = settings();
    s.horizon = 1;
    let err = Mpc::new(&rig.vehicle, &rig.b, s).err().expect("horizon 1");
    assert!(err.to_string().contains("horizon"), "{err}");
    let mut s = settings();
    s.q_pose[5] = 0.0;
    let err = Mpc::new(&rig.vehicle, &rig.b, s)
        .err()
        .expect("no yaw weight");
    assert!(err.to_string().contains("weights.pose"), "{err}");
    let mut s = settings();
    s.thruster_lag_stages = 0;
    let err = Mpc::new(&rig.vehicle, &rig.b, s)
        .err()
        .expect("no lag stage");
    assert!(err.to_string().contains("actuator.lag_stages"), "{err}");
    assert!(err.to_string().contains("[1, 200]"), "{err}");
    let mut s = settings();
    s.integrator_stages = 0;
    let err = Mpc::new(&rig.vehicle, &rig.b, s)
        .err()
        .expect("no integrator stage");
    assert!(err.to_string().contains("integrator_stages"), "{err}");
}

#[test]
fn station_keeping_in_a_current() {
    // 0.3 m/s current the controller does not know: the disturbance estimate absorbs the drag.
    let rig = rig();
    let s = settings();
    let n = s.horizon;
    let dt = s.dt_s;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(16.0);
    let r = hold(n, 0.0, 0.0, 2.0, 0.7);
    let mut x0 = State::zeros();
    x0[8] = 2.0;
    x0[11] = 0.7;
    let mut plant = Plant::new(&rig.vehicle, rig.b, mpc.settings().thruster_lag_s, x0);
    let mut u = Vector8::zeros();
    let v_c = Vector3::new(0.3, 0.0, 0.0);
    for _ in 0..600 {
        let o = mpc.step(&plant.x, &r, &limits, &u);
        u = o.output().and_then(|o| o.forces_n).expect("fresh");
        let env = Environment {
            nu_c: model::current_body(&model::eta(&plant.x), &v_c),
            tau_ext: Vector6::zeros(),
        };
        plant.step(&u, &env, dt);
    }
    assert!(
        pos_err(&plant.x, &r[0]) < 0.005,
        "{}",
        pos_err(&plant.x, &r[0])
    );
}

/// The MPC's force weights follow the model's inertia (mpc.toml `inertia_reference_kg`): on a vehicle
/// twice as heavy in everything (mass, inertia, added mass, damping, weight and buoyancy, so
/// ν̇ = M⁻¹(τ − C ν − D ν − g) is the same for twice the thrust) the same coupled step is flown with
/// exactly twice the forces, the same loop in accelerations. Without the scaling the heavier vehicle's
/// forces are not twice (the same force weights buy a slower loop).
#[test]
fn force_weights_follow_the_model_inertia_so_a_heavier_twin_flies_the_same_loop() {
    let rig = rig();
    let mut p2 = rig.vehicle.params.clone();
    p2.mass_kg *= 2.0;
    p2.inertia_kg_m2 *= 2.0;
    p2.added_mass *= 2.0;
    p2.d_lin *= 2.0;
    p2.d_quad *= 2.0;
    p2.weight_n *= 2.0;
    p2.buoyancy_n *= 2.0;
    let heavy = Vehicle::new(p2).expect("twin");
    let limits = rig.curves.limits(16.0);
    let limits2 = ThrustLimits {
        max_forward_n: 2.0 * limits.max_forward_n,
        max_reverse_n: 2.0 * limits.max_reverse_n,
    };
    let fly = |vehicle: &Vehicle, s: MpcSettings, limits: &ThrustLimits| {
        let n = s.horizon;
        let dt = s.dt_s;
        let mut mpc = Mpc::new(vehicle, &rig.b, s).expect("mpc");
        let r = hold(n, 0.5, -0.3, 2.4, 0.4);
        let mut x0 = State::zeros();
        x0[8] = 2.0;
        let mut plant = Plant::new(vehicle, rig.b, mpc.settings().thruster_lag_s, x0);
        let mut u = Vector8::zeros();
        let mut forces = Vec::new();
        for _ in 0..40 {
            let o = mpc.step(&plant.x, &r, limits, &u);
            u = o.output().and_then(|o| o.forces_n).expect("fresh");
            plant.step(&u, &Environment::default(), dt);
            forces.push(u);
        }
        forces
    };
    let base = settings();
    assert!(
        base.inertia_reference_kg.iter().all(|m| *m > 0.0),
        "shipped: scaled"
    );
    let mut twin = base.clone();
    twin.thrust_rate_limit_n_per_s = base.thrust_rate_limit_n_per_s.map(|r| 2.0 * r);
    twin.observer.max_wrench = base.observer.max_wrench * 2.0;
    let f1 = fly(&rig.vehicle, base.clone(), &limits);
    let f2 = fly(&heavy, twin.clone(), &limits2);
    let peak = f1.iter().map(|f| f.amax()).fold(0.0, f64::max);
    assert!(peak > 5.0, "the step asks for thrust: {peak} N");
    let worst = f1
        .iter()
        .zip(&f2)
        .map(|(a, b)| (b - 2.0 * a).amax())
        .fold(0.0, f64::max);
    assert!(worst < 1e-3 * peak, "twice the forces: off by {worst} N");
    let mut unscaled = twin;
    unscaled.inertia_reference_kg = Vector3::zeros();
    let mut base_unscaled = base;
    base_unscaled.inertia_reference_kg = Vector3::zeros();
    let g1 = fly(&rig.vehicle, base_unscaled, &limits);
    let g2 = fly(&heavy, unscaled, &limits2);
    let off = g1
        .iter()
        .zip(&g2)
        .map(|(a, b)| (b - 2.0 * a).amax())
        .fold(0.0, f64::max);
    assert!(
        off > 0.05 * peak,
        "without the scaling: off by {off} N only"
    );
}

#[test]
fn reaches_the_setpoint_on_a_plant_with_the_other_parameter_set() {
    // Controller designed on set A (von Benzon 2022), plant integrating set B (Wu 2018): mass,
    // damping (8× in surge), buoyancy and r_G all differ. The disturbance estimate absorbs the
    // mismatch at the steady state, so the offset must vanish.
    let rig = rig();
    let set_b =
        Vehicle::new(config::vehicle::load_builtin("bluerov2-heavy-wu2018").expect("set B"))
            .expect("set B vehicle");
    let s = settings();
    let n = s.horizon;
    let dt = s.dt_s;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
    let limits = rig.curves.limits(16.0);
    let r = hold(n, 2.0, 0.0, 2.0, FRAC_PI_2);
    let mut plant = Plant::new(&set_b, rig.b, mpc.settings().thruster_lag_s, State::zeros());
    let mut u = Vector8::zeros();
    for _ in 0..600 {
        let o = mpc.step(&plant.x, &r, &limits, &u);
        u = o.output().and_then(|o| o.forces_n).expect("fresh");
        plant.step(&u, &Environment::default(), dt);
    }
    let x = plant.x;
    assert!(pos_err(&x, &r[0]) < 0.005, "offset {}", pos_err(&x, &r[0]));
    assert!(model::wrap_pi(x[11] - FRAC_PI_2).abs() < 0.005);
}

/// Mean |Δu| per cycle over the last `tail` cycles (N, summed over thrusters).
fn chatter(forces: &[Vector8], tail: usize) -> f64 {
    let f = &forces[forces.len() - tail..];
    f.windows(2).map(|w| (w[1] - w[0]).abs().sum()).sum::<f64>() / (tail - 1) as f64
}

#[test]
fn modelling_the_thrust_lag_removes_the_sampling_rate_chatter() {
    // Plant thrusters lag their command by T = 0.15 s (three periods). An MPC that believes thrust
    // is instantaneous keeps over-correcting and its commands alternate period to period; with the
    // lag in its model the commands settle. The thrust-rate weight R_Δ is what tolerates a lag the
    // model does not have: with the earlier weights (attitude 1000, R_Δ 0.1) the unmodelled lag
    // chatters, with the shipped ones (300, 0.2) it chatters far less and still reaches the setpoint.
    let rig = rig();
    let limits = rig.curves.limits(16.0);
    let run = |mpc_lag: f64, earlier_weights: bool| {
        let mut s = settings();
        s.thruster_lag_s = mpc_lag;
        if earlier_weights {
            for i in 3..6 {
                s.q_pose[i] = 1000.0;
            }
            s.r_thrust_rate = 0.1;
            s.r_acceleration = Vector6::zeros();
        }
        let n = s.horizon;
        let dt = s.dt_s;
        let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
        let r = hold(n, 1.0, 0.5, 1.0, 0.5);
        let mut plant = Plant::new(&rig.vehicle, rig.b, 0.15, State::zeros());
        let mut u = Vector8::zeros();
        let mut forces = Vec::new();
        for _ in 0..400 {
            let o = mpc.step(&plant.x, &r, &limits, &u);
            if let Some(out) = o.output() {
                u = out.forces_n.expect("thrusters");
            }
            forces.push(u);
            plant.step(&u, &Environment::default(), dt);
        }
        (chatter(&forces, 100), pos_err(&plant.x, &r[0]))
    };
    let earlier = run(0.0, true);
    let unmodelled = run(0.0, false);
    let modelled = run(0.15, false);
    assert!(
        earlier.0 > 10.0,
        "expected chatter without the lag model (earlier weights): {earlier:?}"
    );
    assert!(
        unmodelled.0 < 0.5 * earlier.0 && unmodelled.1 < 0.005,
        "R_Δ should tolerate the unmodelled lag: {unmodelled:?} against {earlier:?}"
    );
    assert!(
        modelled.0 < 0.1,
        "commands should settle with the lag model: {modelled:?}"
    );
    assert!(modelled.1 < 0.005, "and reach the setpoint: {modelled:?}");
}

#[test]
fn the_leash_keeps_attitude_when_the_setpoint_is_far_away() {
    // A 12 m diagonal jump with the heading held: with the raw error in the cost the quadratic
    // position term dwarfs the attitude terms, and the plan yaws and tilts the vehicle to vector
    // more thrust along the move; with the reference leashed to 1 m of the prediction it does not.
    let rig = rig();
    let limits = rig.curves.limits(16.0);
    let mut worst = Vec::new();
    for leash in [0.0, 1.0] {
        let mut s = settings();
        s.reference_leash_m = leash;
        s.reference_leash_yaw_rad = if leash > 0.0 { 0.5 } else { 0.0 };
        let n = s.horizon;
        let dt = s.dt_s;
        let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
        let r = hold(n, 10.0, 6.0, 3.0, 0.0);
        let mut plant = Plant::new(
            &rig.vehicle,
            rig.b,
            mpc.settings().thruster_lag_s,
            State::zeros(),
        );
        let mut u = Vector8::zeros();
        let (mut yaw, mut tilt): (f64, f64) = (0.0, 0.0);
        for _ in 0..400 {
            let o = mpc.step(&plant.x, &r, &limits, &u);
            if let Some(out) = o.output() {
                u = out.forces_n.expect("thrusters");
            }
            plant.step(&u, &Environment::default(), dt);
            yaw = yaw.max(model::wrap_pi(plant.x[11]).abs());
            tilt = tilt.max(plant.x[9].abs().max(plant.x[10].abs()));
        }
        eprintln!(
            "leash {leash}: max yaw {:.1}°, max tilt {:.1}°, final error {:.3} m",
            yaw.to_degrees(),
            tilt.to_degrees(),
            pos_err(&plant.x, &r[0])
        );
        worst.push((yaw, tilt, pos_err(&plant.x, &r[0])));
    }
}

/// Over the first `steps` stages, the largest position (m) and attitude (rad) distance between the
/// last plan's predicted states and the plant run from the same state under the planned forces.
fn plan_vs_plant(rig: &Rig, mpc: &Mpc, plant: &Plant, steps: usize) -> (f64, f64) {
    let dt = mpc.settings().dt_s;
    let nu = 8;
    // the prediction model has no current: its external wrench is the disturbance estimate
    let env = Environment {
        nu_c: Vector6::zeros(),
        tau_ext: *mpc.disturbance_estimate(),
    };
    let mut truth = Plant {
        vehicle: plant.vehicle,
        b: rig.b,
        lag_s: plant.lag_s,
        x: plant.x,
        delivered: plant.delivered,
    };
    let (plan_x, plan_u) = (mpc.predicted_states(), mpc.predicted_inputs());
    let (mut pos, mut att): (f64, f64) = (0.0, 0.0);
    for k in 0..steps {
        let u = Vector8::from_column_slice(&plan_u[k * nu..(k + 1) * nu]);
        truth.step(&u, &env, dt);
        let p = &plan_x[k + 1];
        pos = pos.max(
            (model::eta(&truth.x) - model::eta(p))
                .fixed_rows::<3>(0)
                .norm(),
        );
        for i in 9..12 {
            att = att.max(model::wrap_pi(truth.x[i] - p[i]).abs());
        }
    }
    (pos, att)
}

#[test]
fn lag_truncated_prediction_matches_the_lagging_plant_over_the_lag_stages() {
    // The QP carries the thrusters' lag only over the first L stages (instantaneous thrust after).
    // Over those stages the plan, made in a transient where the lag matters (a 1.2 m, 17° step,
    // thrust still building up), must predict what the lagging plant does under the planned
    // forces about as well as the full model (lag over the whole horizon, RK4 throughout) does.
    // The truncation alone (RK4 throughout) may add at most the full model's error again plus
    // 1 mm; with Euler beyond `integrator_stages` as well (the shipped settings), the error
    // must stay below 1 cm and 3° over the 0.4 s of a ~0.5 m/s move (the attitude part is the
    // linearisation error of one real-time iteration along the shifted nominal, the same for all
    // three models).
    let rig = rig();
    let limits = rig.curves.limits(16.0);
    // The plant integrates the rig's vehicle: the MPC models the same one (the shipped design
    // model's halved translational damping is a deliberate mismatch, not what is checked here).
    let base = MpcSettings {
        damping_scale: Vector6::repeat(1.0),
        ..settings()
    };
    let n = base.horizon;
    let l = base.thruster_lag_stages;
    assert!(
        l < n,
        "the shipped settings truncate the lag ({l} of {n} stages)"
    );
    let r = hold(n, 1.0, 0.5, 0.5, 0.3);
    let mut errors = Vec::new();
    for (lag_stages, integrator_stages) in [(l, base.integrator_stages), (l, n), (n, n)] {
        let mut s = base.clone();
        s.thruster_lag_stages = lag_stages;
        s.integrator_stages = integrator_stages;
        let dt = s.dt_s;
        let mut mpc = Mpc::new(&rig.vehicle, &rig.b, s).expect("mpc");
        let mut plant = Plant::new(
            &rig.vehicle,
            rig.b,
            mpc.settings().thruster_lag_s,
            State::zeros(),
        );
        let mut u = Vector8::zeros();
        for _ in 0..8 {
            let o = mpc.step(&plant.x, &r, &limits, &u);
            u = o.output().and_then(|o| o.forces_n).expect("fresh");
            plant.step(&u, &Environment::default(), dt);
        }
        let o = mpc.step(&plant.x, &r, &limits, &u);
        assert!(matches!(o.command, MpcCommand::Fresh(_)));
        errors.push(plan_vs_plant(&rig, &mpc, &plant, l));
    }
    let (shipped, truncated, full) = (errors[0], errors[1], errors[2]);
    println!("plan vs plant over {l} stages: shipped {shipped:?}, lag truncated {truncated:?}, full {full:?}");
    assert!(
        shipped.0 < 0.01 && shipped.1 < 3_f64.to_radians(),
        "{shipped:?}"
    );
    assert!(
        truncated.0 <= 1.5 * full.0 + 1e-3,
        "{truncated:?} vs {full:?}"
    );
    assert!(
        truncated.1 <= 1.5 * full.1 + 1e-3,
        "{truncated:?} vs {full:?}"
    );
}

/// Flies the reference generator's move from the origin at 2 m depth to `goal` on the design model
/// itself (no noise, the modelled thruster lag): the largest and the RMS position error (m) over the
/// move and 2 s after it.
fn track_a_move(settings: MpcSettings, goal: &Setpoint) -> (f64, f64) {
    let rig = rig();
    let dt = settings.dt_s;
    let n = settings.horizon;
    let mut mpc = Mpc::new(&rig.vehicle, &rig.b, settings).expect("mpc");
    let limits = rig.curves.limits(16.0);
    let cfg = config::control::load(None).expect("shipped control.toml");
    let start = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 0.0);
    let mut reference = ReferenceGenerator::new(cfg.reference, &start, 0.0);
    reference
        .goto(goal, 0.0)
        .expect("goal within the generator's limits");
    let x0 = model::state(&Vector6::zeros(), &start);
    let mut plant = Plant::new(&rig.vehicle, rig.b, mpc.settings().thruster_lag_s, x0);
    let mut horizon = vec![RefPoint::default(); n + 1];
    let mut u = mpc.step(
        &plant.x,
        &hold(n, 0.0, 0.0, 2.0, 0.0),
        &limits,
        &Vector8::zeros(),
    );
    let mut forces = u.output().and_then(|o| o.forces_n).expect("fresh");
    let cycles = ((reference.end_time_s() + 2.0) / dt) as usize;
    let (mut max_m, mut sum2) = (0.0_f64, 0.0);
    for k in 0..cycles {
        let t = k as f64 * dt;
        reference.sample_horizon(t, dt, &mut horizon);
        let e = pos_err(&plant.x, &horizon[0]);
        max_m = max_m.max(e);
        sum2 += e * e;
        u = mpc.step(&plant.x, &horizon, &limits, &forces);
        forces = u.output().and_then(|o| o.forces_n).expect("fresh");
        plant.step(&forces, &Environment::default(), dt);
    }
    (max_m, (sum2 / cycles as f64).sqrt())
}

/// A reference the generator made feasible is a trajectory of the model, so on that model the MPC
/// should fly it with next to no error: its plan's feed-forward (the holding inputs) must be the
/// thrust the move takes. Three parts of it are checked by comparison: the drag of the vehicle
/// file's water along the reference although the prediction's damping is halved (`[model]
/// reference_damping_scale`), the thrust-rate cost on the change beyond the reference's own, and a
/// command that leads the modelled thruster lag. Before them the MPC trailed this 2 m move by up to
/// 0.17 m (0.094 m RMS; measured on the code of 2026-12-24 evening), a plan trading position error
/// against the thrust changes and the drag the reference needs, and the disturbance estimate
/// catching the drag up afterwards; with the halved drag alone 0.14 m (0.076 m RMS).
#[test]
fn follows_a_feasible_moving_reference_on_its_own_model() {
    let goal = Setpoint {
        x_m: 2.0,
        y_m: 0.0,
        z_m: 2.0,
        yaw_rad: 0.0,
    };
    let (max_m, rms_m) = track_a_move(settings(), &goal);
    // The largest error is at the start, where the reference's acceleration steps up against the
    // 0.15 s thruster lag (1.2-1.5 cm at 0.5-1 s); in the cruise and the stop it is within 5 mm.
    assert!(
        max_m < 0.02 && rms_m < 0.008,
        "max {max_m} m, rms {rms_m} m"
    );
    // The same plan expecting only the prediction's halved drag along the reference.
    let mut halved = settings();
    halved.reference_damping_scale = halved.damping_scale;
    let (max_halved_m, rms_halved_m) = track_a_move(halved, &goal);
    assert!(
        rms_halved_m > 4.0 * rms_m && max_halved_m > 4.0 * max_m,
        "halved drag: max {max_halved_m} m, rms {rms_halved_m} m (shipped {max_m}, {rms_m})"
    );
}
