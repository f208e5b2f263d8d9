//! Allocation: exactness, use of B's null space, the constrained optimum against independent solvers
//! (brute-force KKT enumeration over all 3⁸ active sets, and clarabel), and the comparison with
//! pseudo-inverse + clip on concrete wrenches.

mod common;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use common::{shipped_curves, shipped_geometry as geometry};
use nalgebra::{DMatrix, DVector, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rovctl::actuation::{
    Allocation, Allocator, ConstrainedSettings, Matrix6x8, Strategy, ThrustLimits, Vector8,
};

fn allocator(strategy: Strategy) -> Allocator {
    Allocator::new(&geometry(), strategy).unwrap()
}

/// The 16 V limits, as published (SOURCE.md: +5.25 / −4.07 kgf).
fn limits_16v() -> ThrustLimits {
    ThrustLimits {
        max_forward_n: 5.25 * 9.80665,
        max_reverse_n: -4.07 * 9.80665,
    }
}

fn within(a: &Allocation, l: &ThrustLimits) {
    for f in a.forces_n.iter() {
        assert!(
            *f >= l.max_reverse_n && *f <= l.max_forward_n,
            "{f} outside {l:?}"
        );
    }
}

/// B⁺ by SVD (nalgebra's own pseudo-inverse), independent of the allocator's Bᵀ(BBᵀ)⁻¹.
fn pinv_svd(b: &Matrix6x8) -> nalgebra::SMatrix<f64, 8, 6> {
    b.pseudo_inverse(1e-12).unwrap()
}

fn pinv_clip(b: &Matrix6x8, tau: &Vector6<f64>, l: &ThrustLimits) -> Vector8 {
    (pinv_svd(b) * tau).map(|f| f.clamp(l.max_reverse_n, l.max_forward_n))
}

#[test]
fn feasible_wrenches_are_reproduced_exactly_by_both_strategies() {
    let mut rng = StdRng::seed_from_u64(7);
    let l = limits_16v();
    let mut checked = 0;
    for strategy in [Strategy::PseudoInverse, Strategy::Constrained] {
        let a = allocator(strategy);
        for _ in 0..500 {
            // Modest wrenches: forces up to 40 N, moments up to 4 N m.
            let tau = Vector6::from_fn(|i, _| {
                let scale = if i < 3 { 40.0 } else { 4.0 };
                rng.random_range(-scale..scale)
            });
            let f = pinv_svd(&a.b) * tau;
            if f.max() > l.max_forward_n || f.min() < l.max_reverse_n {
                continue;
            }
            let out = a.allocate(&tau, &l);
            assert!(!out.saturated);
            // Both: B⁺τ itself (within the limits it is the least-norm exact solution), to round-off.
            assert!((out.achieved_wrench - tau).amax() < 1e-9, "{tau}");
            assert!((out.forces_n - f).amax() < 1e-9, "{tau}");
            checked += 1;
        }
    }
    assert!(checked > 200, "only {checked} feasible samples");
}

#[test]
fn null_space_is_used_to_reproduce_a_wrench_pinv_cannot() {
    // Pure surge 120 N at 16 V. By symmetry B⁺τ puts ∓120/(4·cos45°) = ∓42.43 N on the horizontals,
    // beyond the −39.91 N reverse limit. n = (1, 1, 1, 1, 0, 0, 0, 0) is in B's null space (the four
    // vectored thrusters pushing "all positive" cancel in X, Y, N and, by symmetry, K and M), so
    // f = B⁺τ + c n with c = 42.43 − 39.91 reproduces τ exactly; it is also the least-norm exact
    // solution (c is the smallest shift that brings thrusters 1 and 2 to their limit).
    let tau = Vector6::new(120.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let l = limits_16v();
    let a = allocator(Strategy::Constrained);
    let n = Vector8::from_row_slice(&[1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    assert!((a.b * n).amax() < 1e-12, "n is in the null space");
    let f_pinv = pinv_svd(&a.b) * tau;
    let half = 120.0 / (4.0 * std::f64::consts::FRAC_1_SQRT_2);
    assert!((f_pinv[0] + half).abs() < 1e-9 && f_pinv[0] < l.max_reverse_n);
    let c = half + l.max_reverse_n;
    let expected = f_pinv + n * c;

    let out = a.allocate(&tau, &l);
    within(&out, &l);
    assert!(!out.saturated);
    // Exact: along B's null space from B⁺τ, to round-off.
    assert!(
        (out.achieved_wrench - tau).amax() < 1e-9,
        "{}",
        out.achieved_wrench
    );
    assert!(
        (out.forces_n - expected).amax() < 1e-9,
        "{} vs {expected}",
        out.forces_n
    );

    // Pseudo-inverse + clip cannot: it loses 2·0.7071·2.51 = 3.55 N of surge.
    let p = allocator(Strategy::PseudoInverse).allocate(&tau, &l);
    assert!(p.saturated);
    assert!(
        (p.achieved_wrench[0] - (120.0 - 2.0 * c * std::f64::consts::FRAC_1_SQRT_2)).abs() < 1e-9
    );
}

#[test]
fn beyond_the_limits_constrained_beats_pinv_clip_on_a_concrete_wrench() {
    // 100 N surge with 12 N m yaw at 16 V: B⁺τ asks −51.2 N of thruster 2 (limit −39.9 N). Clipping it
    // throws 8 N into sway and loses surge and yaw; the constrained optimum keeps sway and the moments
    // at zero and shares the shortfall between surge and yaw.
    let tau = Vector6::new(100.0, 0.0, 0.0, 0.0, 0.0, 12.0);
    let l = limits_16v();
    let p = allocator(Strategy::PseudoInverse).allocate(&tau, &l);
    let c = allocator(Strategy::Constrained).allocate(&tau, &l);
    within(&p, &l);
    within(&c, &l);
    assert!(p.saturated && c.saturated);

    // Pseudo-inverse + clip equals the independent SVD pseudo-inverse, clipped.
    let b = p_b();
    let f_ref = pinv_clip(&b, &tau, &l);
    assert!((p.forces_n - f_ref).amax() < 1e-9);
    // Only thruster 2 is clipped, so the wrench error is its cut times its column of B:
    // (51.25 − 39.91) N × ‖b₂‖ ≈ 11.57 N.
    let f_pinv = pinv_svd(&b) * tau;
    let clipped: Vec<usize> = (0..8).filter(|&k| f_ref[k] != f_pinv[k]).collect();
    assert_eq!(clipped, [1]);
    let e_pinv_expected = (f_pinv[1] - l.max_reverse_n).abs() * b.column(1).norm();
    let e_pinv = (p.achieved_wrench - tau).norm();
    assert!(
        (e_pinv - e_pinv_expected).abs() < 1e-9,
        "pinv+clip error {e_pinv}"
    );
    // The constrained error is the optimum's, found by the brute-force enumeration (≈ 4.05 N): less
    // than half of pseudo-inverse + clip's.
    let a = allocator(Strategy::Constrained);
    let f_bf = brute_force(&a, &tau, &l);
    let e_con = (c.achieved_wrench - tau).norm();
    assert!(
        (e_con - (a.b * f_bf - tau).norm()).abs() < 1e-6,
        "constrained error {e_con}"
    );
    assert!(e_con < 0.5 * e_pinv, "{e_con} vs {e_pinv}");
    assert!(
        (p.achieved_wrench[1] - tau[1]).abs() > 8.0,
        "clipping leaks into sway"
    );
    assert!(
        (c.achieved_wrench[1] - tau[1]).abs() < 1e-3,
        "constrained keeps sway"
    );

    // And it is the optimum: the brute-force enumeration finds the same wrench and objective.
    assert!((c.achieved_wrench - a.b * f_bf).amax() < 1e-6);
    assert!(a.objective(&c.forces_n, &tau) <= a.objective(&f_bf, &tau) * (1.0 + 1e-9));
}

fn p_b() -> Matrix6x8 {
    allocator(Strategy::PseudoInverse).b
}

#[test]
fn forces_always_within_limits_for_any_wrench_and_voltage_limits() {
    let mut rng = StdRng::seed_from_u64(11);
    let curves = shipped_curves();
    for strategy in [Strategy::PseudoInverse, Strategy::Constrained] {
        let a = allocator(strategy);
        for _ in 0..2000 {
            let scale = 10f64.powf(rng.random_range(-1.0..4.0));
            let tau = Vector6::from_fn(|_, _| rng.random_range(-scale..scale));
            let l = curves.limits(rng.random_range(9.0..21.0));
            let out = a.allocate(&tau, &l);
            within(&out, &l);
            assert!((out.achieved_wrench - a.b * out.forces_n).amax() < 1e-9);
            assert!(out.forces_n.iter().all(|f| f.is_finite()));
        }
    }
}

#[test]
fn constrained_never_worse_than_pinv_clip() {
    let mut rng = StdRng::seed_from_u64(3);
    let l = limits_16v();
    let c = allocator(Strategy::Constrained);
    let p = allocator(Strategy::PseudoInverse);
    for _ in 0..2000 {
        let tau = Vector6::from_fn(|i, _| {
            let s = if i < 3 { 200.0 } else { 20.0 };
            rng.random_range(-s..s)
        });
        let (fc, fp) = (c.allocate(&tau, &l), p.allocate(&tau, &l));
        // J includes the tiny force term; compare the full objective J it minimises.
        assert!(c.objective(&fc.forces_n, &tau) <= c.objective(&fp.forces_n, &tau) + 1e-9);
    }
}

/// Independent solve of min J(f) = ½fᵀHf + gᵀf, l ≤ f ≤ u by enumeration: for every one of the 3⁸
/// assignments (free / at lower / at upper) minimise over the free forces (the reduced system solved by
/// LU) and keep the answer if it is inside the box. The optimum is one of these candidates (at its own
/// active set), and every candidate is feasible, so the one with the least J is the optimum.
fn brute_force(a: &Allocator, tau: &Vector6<f64>, lim: &ThrustLimits) -> Vector8 {
    let q = DMatrix::from_diagonal(&DVector::from_column_slice(
        a.settings.wrench_weights.as_slice(),
    ));
    let b = DMatrix::from_column_slice(6, 8, a.b.as_slice());
    let h = b.transpose() * &q * &b + DMatrix::identity(8, 8) * a.settings.force_regularisation;
    let t = DVector::from_column_slice(tau.as_slice());
    let g = -(b.transpose() * &q * &t);
    let (lo, hi) = (lim.max_reverse_n, lim.max_forward_n);
    let objective = |x: &DVector<f64>| {
        let e = &b * x - &t;
        0.5 * e.dot(&(&q * &e)) + 0.5 * a.settings.force_regularisation * x.norm_squared()
    };
    let mut best: Option<(f64, DVector<f64>)> = None;
    for code in 0..3usize.pow(8) {
        let mut state = [0u8; 8];
        let mut c = code;
        for s in state.iter_mut() {
            *s = (c % 3) as u8;
            c /= 3;
        }
        let free: Vec<usize> = (0..8).filter(|&i| state[i] == 0).collect();
        let mut x = DVector::from_fn(8, |i, _| match state[i] {
            1 => lo,
            2 => hi,
            _ => 0.0,
        });
        if !free.is_empty() {
            let n = free.len();
            let hff = DMatrix::from_fn(n, n, |r, c| h[(free[r], free[c])]);
            let rhs_full = -&g - &h * &x;
            let rhs = DVector::from_fn(n, |r, _| rhs_full[free[r]]);
            let Some(xf) = hff.lu().solve(&rhs) else {
                continue;
            };
            for (r, &i) in free.iter().enumerate() {
                x[i] = xf[r];
            }
        }
        if x.iter().any(|v| *v < lo - 1e-9 || *v > hi + 1e-9) {
            continue;
        }
        let j = objective(&x);
        if best.as_ref().map_or(true, |(jb, _)| j < *jb) {
            best = Some((j, x));
        }
    }
    let (_, x) = best.expect("the box is non-empty, so some candidate is feasible");
    Vector8::from_column_slice(x.as_slice())
}

#[test]
fn constrained_solution_matches_brute_force_enumeration() {
    // With a well-conditioned λ the optimum is sharply defined and the forces must agree. With the
    // default λ = 1e-9 the objective is nearly flat along B's null space (curvature λ), so there the
    // comparison is on what is well defined: the objective and the achieved wrench.
    let mut rng = StdRng::seed_from_u64(5);
    let settings = [
        ConstrainedSettings {
            force_regularisation: 1e-3,
            ..ConstrainedSettings::default()
        },
        ConstrainedSettings {
            wrench_weights: Vector6::new(1.0, 1.0, 4.0, 25.0, 25.0, 10.0),
            force_regularisation: 1e-4,
            max_iterations: 64,
        },
        ConstrainedSettings::default(),
    ];
    let curves = shipped_curves();
    for s in settings {
        let a = Allocator::with_settings(&geometry(), Strategy::Constrained, s).unwrap();
        for _ in 0..25 {
            let tau = Vector6::from_fn(|i, _| {
                let s = if i < 3 { 250.0 } else { 25.0 };
                rng.random_range(-s..s)
            });
            let l = curves.limits(rng.random_range(10.0..20.0));
            let out = a.allocate(&tau, &l);
            if !out.saturated {
                // Within reach: the λ → 0⁺ answer, the least-norm exact forces (not J's minimiser
                // at this λ, which trades O(λ/σ²) of the wrench for smaller forces).
                exact_least_norm(&a, &out, &tau, &l);
                continue;
            }
            let f_bf = brute_force(&a, &tau, &l);
            let (j, j_bf) = (a.objective(&out.forces_n, &tau), a.objective(&f_bf, &tau));
            assert!(
                j <= j_bf * (1.0 + 1e-9) + 1e-12,
                "J {j} > brute force {j_bf}"
            );
            assert!(
                (out.achieved_wrench - a.b * f_bf).amax() < 1e-5,
                "wrench for τ {tau}"
            );
            if s.force_regularisation >= 1e-4 {
                assert!(
                    (out.forces_n - f_bf).amax() < 1e-6,
                    "τ {tau}: allocator {} vs brute force {f_bf}",
                    out.forces_n
                );
                kkt(&a, &out, &tau, &l);
            }
        }
    }
}

/// A wrench within reach: reproduced to 1e-9 N, and the forces are the least-norm ones that do it,
/// as clarabel finds them independently (min ½‖f‖² s.t. B f = τ, l ≤ f ≤ u).
fn exact_least_norm(a: &Allocator, out: &Allocation, tau: &Vector6<f64>, l: &ThrustLimits) {
    within(out, l);
    assert!((out.achieved_wrench - tau).amax() < 1e-9, "τ {tau}");
    let x = clarabel_least_norm(&a.b, tau, l);
    assert!(
        (out.forces_n - x).amax() < 1e-6,
        "τ {tau}: allocator {} vs clarabel {x}",
        out.forces_n
    );
}

/// KKT conditions of the allocator's own answer: primal feasible, ∇J = 0 on free forces, ≥ 0 at the
/// lower limit, ≤ 0 at the upper.
fn kkt(a: &Allocator, out: &Allocation, tau: &Vector6<f64>, l: &ThrustLimits) {
    within(out, l);
    let grad = a.gradient(&out.forces_n, tau);
    let tol = 1e-6 * (1.0 + tau.amax());
    for i in 0..8 {
        let f = out.forces_n[i];
        if (f - l.max_reverse_n).abs() < 1e-9 {
            assert!(grad[i] >= -tol, "lower-bound multiplier {i}: {}", grad[i]);
        } else if (f - l.max_forward_n).abs() < 1e-9 {
            assert!(grad[i] <= tol, "upper-bound multiplier {i}: {}", grad[i]);
        } else {
            assert!(grad[i].abs() < tol, "free gradient {i}: {}", grad[i]);
        }
    }
}

#[test]
fn constrained_objective_is_no_worse_than_clarabel() {
    // Interior-point cross-check: clarabel's answer is feasible, so the allocator's objective can be
    // no larger than clarabel's; with a λ large enough to make the problem well conditioned for an
    // interior-point method the two solutions agree too.
    let mut rng = StdRng::seed_from_u64(9);
    let l = limits_16v();
    for lambda in [1e-9, 1e-2] {
        let s = ConstrainedSettings {
            force_regularisation: lambda,
            ..ConstrainedSettings::default()
        };
        let a = Allocator::with_settings(&geometry(), Strategy::Constrained, s).unwrap();
        for _ in 0..40 {
            let tau = Vector6::from_fn(|i, _| {
                let s = if i < 3 { 250.0 } else { 25.0 };
                rng.random_range(-s..s)
            });
            let out = a.allocate(&tau, &l);
            let x = clarabel_solve(&a, &tau, &l);
            let (j_ours, j_cl) = (a.objective(&out.forces_n, &tau), a.objective(&x, &tau));
            assert!(
                j_ours <= j_cl + 1e-6 * (1.0 + j_cl.abs()),
                "J {j_ours} > clarabel {j_cl}"
            );
            if lambda >= 1e-2 {
                assert!((out.forces_n - x).amax() < 1e-4, "{} vs {x}", out.forces_n);
            }
        }
    }
}

fn clarabel_solve(a: &Allocator, tau: &Vector6<f64>, l: &ThrustLimits) -> Vector8 {
    let q = nalgebra::Matrix6::from_diagonal(&a.settings.wrench_weights);
    let h = a.b.transpose() * q * a.b
        + nalgebra::SMatrix::<f64, 8, 8>::identity() * a.settings.force_regularisation;
    let g = -(a.b.transpose() * q * tau);
    let rows: Vec<Vec<f64>> = (0..8)
        .map(|r| {
            (0..8)
                .map(|c| if c >= r { h[(r, c)] } else { 0.0 })
                .collect()
        })
        .collect();
    let p = CscMatrix::from(rows.iter().map(|r| r.iter()));
    // f ≤ u and −f ≤ −l.
    let a_rows: Vec<Vec<f64>> = (0..16)
        .map(|r| {
            (0..8)
                .map(|c| {
                    if r < 8 && c == r {
                        1.0
                    } else if r >= 8 && c == r - 8 {
                        -1.0
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect();
    let am = CscMatrix::from(a_rows.iter().map(|r| r.iter()));
    let mut bv = vec![l.max_forward_n; 8];
    bv.extend([-l.max_reverse_n; 8]);
    let x = clarabel_run(&p, g.as_slice(), &am, &bv, &[NonnegativeConeT(16)]);
    // Clip clarabel's interior point onto the box (it may sit 1e-12 outside).
    Vector8::from_fn(|i, _| x[i].clamp(l.max_reverse_n, l.max_forward_n))
}

/// min ½xᵀPx + qᵀx s.t. A x + s = b, s in `cones`, to 1e-12; the solution x.
fn clarabel_run(
    p: &CscMatrix<f64>,
    q: &[f64],
    a: &CscMatrix<f64>,
    b: &[f64],
    cones: &[SupportedConeT<f64>],
) -> Vec<f64> {
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .max_iter(200)
        .build()
        .unwrap();
    let mut solver = DefaultSolver::new(p, q, a, b, cones, settings).unwrap();
    solver.solve();
    assert!(
        matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ),
        "{:?}",
        solver.solution.status
    );
    solver.solution.x
}

/// min ½‖f‖² s.t. B f = τ (zero cone), f ≤ u, −f ≤ −l, by clarabel's interior point method.
fn clarabel_least_norm(b: &Matrix6x8, tau: &Vector6<f64>, l: &ThrustLimits) -> Vector8 {
    let identity: Vec<Vec<f64>> = (0..8)
        .map(|r| (0..8).map(|c| f64::from(u8::from(r == c))).collect())
        .collect();
    let p = CscMatrix::from(identity.iter().map(|r| r.iter()));
    let a_rows: Vec<Vec<f64>> = (0..6)
        .map(|r| (0..8).map(|c| b[(r, c)]).collect())
        .chain(identity.iter().cloned())
        .chain(identity.iter().map(|r| r.iter().map(|v| -v).collect()))
        .collect();
    let am = CscMatrix::from(a_rows.iter().map(|r| r.iter()));
    let mut bv: Vec<f64> = tau.iter().copied().collect();
    bv.extend([l.max_forward_n; 8]);
    bv.extend([-l.max_reverse_n; 8]);
    let x = clarabel_run(
        &p,
        &[0.0; 8],
        &am,
        &bv,
        &[ZeroConeT(6), NonnegativeConeT(16)],
    );
    Vector8::from_column_slice(&x)
}

#[test]
fn null_space_basis_is_exact_and_orthonormal() {
    let a = allocator(Strategy::Constrained);
    let n = a.null_space();
    for k in 0..2 {
        let bn = a.b * n.column(k);
        assert!(bn.amax() < 1e-12 * a.b.amax(), "B n{k} = {bn}");
    }
    let gram = n.transpose() * n;
    assert!(
        (gram - nalgebra::Matrix2::identity()).amax() < 1e-12,
        "{gram}"
    );
    // It contains the direction the Heavy's symmetry gives (the four horizontals all pushing alike,
    // checked against B in the test above).
    let horizontal = Vector8::from_row_slice(&[1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    let projected = n * (n.transpose() * horizontal);
    assert!((projected - horizontal).amax() < 1e-12, "{projected}");
}

#[test]
fn wrenches_within_reach_beyond_pinv_are_exact_and_least_norm() {
    // Wrenches whose B⁺τ leaves the limits but which B's null space brings back inside: the
    // allocator must reproduce them to 1e-9 N with the least-norm forces (clarabel, independently).
    let mut rng = StdRng::seed_from_u64(13);
    let l = limits_16v();
    let a = allocator(Strategy::Constrained);
    let mut checked = 0;
    for _ in 0..4000 {
        let tau = Vector6::from_fn(|i, _| {
            let s = if i < 3 { 120.0 } else { 12.0 };
            rng.random_range(-s..s)
        });
        let f_pinv = pinv_svd(&a.b) * tau;
        if f_pinv.max() <= l.max_forward_n && f_pinv.min() >= l.max_reverse_n {
            continue;
        }
        let out = a.allocate(&tau, &l);
        if out.saturated {
            continue;
        }
        exact_least_norm(&a, &out, &tau, &l);
        checked += 1;
    }
    assert!(
        checked >= 20,
        "only {checked} wrenches within reach beyond B⁺"
    );
}

#[test]
fn non_finite_wrench_gives_zero_forces_and_saturated() {
    let a = allocator(Strategy::Constrained);
    let out = a.allocate(
        &Vector6::new(0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0),
        &limits_16v(),
    );
    assert!(out.saturated);
    assert_eq!(out.forces_n, Vector8::zeros());
}

#[test]
fn weights_shift_the_shortfall_to_the_cheaper_axis() {
    // The 100 N + 12 N m case again: weighting yaw 100× more than surge must make the yaw error
    // smaller and the surge error larger than with equal weights.
    let tau = Vector6::new(100.0, 0.0, 0.0, 0.0, 0.0, 12.0);
    let l = limits_16v();
    let equal = allocator(Strategy::Constrained).allocate(&tau, &l);
    let s = ConstrainedSettings {
        wrench_weights: Vector6::new(1.0, 1.0, 1.0, 1.0, 1.0, 100.0),
        ..ConstrainedSettings::default()
    };
    let yaw_first = Allocator::with_settings(&geometry(), Strategy::Constrained, s)
        .unwrap()
        .allocate(&tau, &l);
    let err = |a: &Allocation, i: usize| (a.achieved_wrench[i] - tau[i]).abs();
    assert!(err(&yaw_first, 5) < 0.2 * err(&equal, 5));
    assert!(err(&yaw_first, 0) > err(&equal, 0));
}
