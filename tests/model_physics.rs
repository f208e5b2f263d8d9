//! Physics tests of the Fossen 6-DOF model: every assertion is against a law of mechanics (energy,
//! momentum, skew symmetry, dissipation), a closed-form solution, an independent implementation
//! (nalgebra's Euler-angle rotation, Newton–Euler about the CO, Fossen's explicit diagonal C_A) or a
//! numerical fact (RK4's order, finite differences). Random vectors come from a fixed seed.

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rovctl::config::vehicle;
use rovctl::model::{
    self, c_a, c_rb, current_body, d, rotation_zyx, state, t_zyx, Environment, Integrator,
    Matrix12, Matrix12x6, State, Vehicle, VehicleParams, COS_THETA_MIN,
};

const FRAC_PI_2: f64 = std::f64::consts::FRAC_PI_2;

fn set_a() -> VehicleParams {
    vehicle::load(None).unwrap()
}

fn set_b() -> VehicleParams {
    vehicle::load_builtin(vehicle::WU2018).unwrap()
}

fn rng() -> StdRng {
    StdRng::seed_from_u64(0x5eed_b10e)
}

fn vec6(rng: &mut StdRng, scale: f64) -> Vector6<f64> {
    Vector6::from_fn(|_, _| rng.random_range(-scale..scale))
}

/// A random symmetric positive definite 6×6 with entries of order `scale`: a full added-mass matrix.
fn spd6(rng: &mut StdRng, scale: f64) -> Matrix6<f64> {
    let a = Matrix6::from_fn(|_, _| rng.random_range(-1.0..1.0));
    (a * a.transpose() + Matrix6::identity()) * scale
}

/// Set A with a CG off the CO, a full symmetric inertia and a full symmetric M_A: every coupling on.
fn coupled(rng: &mut StdRng) -> VehicleParams {
    let mut p = set_a();
    p.r_g_m = Vector3::new(0.01, -0.015, 0.02);
    p.inertia_kg_m2 = Matrix3::new(0.26, 0.01, -0.02, 0.01, 0.23, 0.015, -0.02, 0.015, 0.37);
    p.added_mass = spd6(rng, 0.5) + Matrix6::from_diagonal(&p.added_mass.diagonal());
    p
}

fn simulate(
    v: &Vehicle,
    x0: &State,
    tau: &Vector6<f64>,
    env: &Environment,
    dt: f64,
    t_end: f64,
    method: Integrator,
) -> State {
    let n = (t_end / dt).round() as usize;
    let mut x = *x0;
    for _ in 0..n {
        x = v.step(&x, tau, env, dt, method);
    }
    x
}

// ---------------------------------------------------------------- mass and Coriolis matrices

#[test]
fn mass_matrix_is_symmetric_positive_definite() {
    let mut r = rng();
    for p in [set_a(), set_b(), coupled(&mut r)] {
        let v = Vehicle::new(p).unwrap();
        assert_eq!(v.m, v.m.transpose());
        let eig = v.m.symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "eigenvalues {eig}");
        assert!((v.m * v.m_inv - Matrix6::identity()).amax() < 1e-12);
    }
}

#[test]
fn m_rb_has_the_cg_offset_terms_of_the_general_form() {
    // Set B: CG 2 cm below the CO. The general M_RB (design note eq. 2, Fossen eq. 3.44) carries
    // ±m z_g in the surge–pitch and sway–roll couplings.
    let p = set_b();
    let mz = p.mass_kg * p.r_g_m.z;
    let m = Vehicle::new(p).unwrap().m_rb;
    assert_eq!(m[(0, 4)], mz);
    assert_eq!(m[(4, 0)], mz);
    assert_eq!(m[(1, 3)], -mz);
    assert_eq!(m[(3, 1)], -mz);
    assert_eq!(m[(0, 0)], 11.5);
    assert_eq!(m[(5, 5)], 0.16);
    assert_eq!(m[(0, 5)], 0.0);
}

#[test]
fn coriolis_matrices_are_skew_symmetric_and_do_no_work() {
    let mut r = rng();
    let v = Vehicle::new(coupled(&mut r)).unwrap();
    let m_a_diag = Vehicle::new(set_a()).unwrap().m_a;
    for _ in 0..200 {
        let nu = vec6(&mut r, 2.0);
        for (c, mm) in [
            (c_rb(&v.m_rb, &nu), &v.m_rb),
            (c_a(&v.m_a, &nu), &v.m_a),
            (c_a(&m_a_diag, &nu), &m_a_diag),
        ] {
            assert_eq!(c + c.transpose(), Matrix6::zeros());
            let scale = nu.norm_squared() * mm.amax();
            assert!(nu.dot(&(c * nu)).abs() <= 1e-14 * scale);
        }
    }
}

#[test]
fn c_rb_matches_newton_euler_about_the_co() {
    // Newton–Euler about the CO with the CG at r_g (Fossen 2011, ch. 3): the velocity terms are
    // m (ω × v + ω × (ω × r_g)) and ω × I_b ω + m r_g × (ω × v).
    let mut r = rng();
    let p = coupled(&mut r);
    let v = Vehicle::new(p.clone()).unwrap();
    for _ in 0..50 {
        let nu = vec6(&mut r, 2.0);
        let (lin, ang) = (
            nu.fixed_rows::<3>(0).into_owned(),
            nu.fixed_rows::<3>(3).into_owned(),
        );
        let (m, rg, ib) = (p.mass_kg, p.r_g_m, v.params.inertia_kg_m2);
        let force = m * (ang.cross(&lin) + ang.cross(&ang.cross(&rg)));
        let moment = ang.cross(&(ib * ang)) + m * rg.cross(&ang.cross(&lin));
        let c_nu = c_rb(&v.m_rb, &nu) * nu;
        assert!((c_nu.fixed_rows::<3>(0) - force).norm() < 1e-12);
        assert!((c_nu.fixed_rows::<3>(3) - moment).norm() < 1e-12);
    }
}

#[test]
fn c_a_of_a_diagonal_added_mass_is_fossens_explicit_form() {
    // Fossen 2011, ch. 6, diagonal M_A = −diag(X_u̇, Y_v̇, Z_ẇ, K_ṗ, M_q̇, N_ṙ), written out.
    let p = set_a();
    let a = p.added_mass.diagonal();
    let (xu, yv, zw, kp, mq, nr) = (-a[0], -a[1], -a[2], -a[3], -a[4], -a[5]);
    let nu = Vector6::new(0.3, -0.4, 0.25, 0.6, -0.7, 0.8);
    let (u, v, w, pp, q, rr) = (nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]);
    #[rustfmt::skip]
    let expected = Matrix6::new(
        0.0, 0.0, 0.0, 0.0, -zw * w, yv * v,
        0.0, 0.0, 0.0, zw * w, 0.0, -xu * u,
        0.0, 0.0, 0.0, -yv * v, xu * u, 0.0,
        0.0, -zw * w, yv * v, 0.0, -nr * rr, mq * q,
        zw * w, 0.0, -xu * u, nr * rr, 0.0, -kp * pp,
        -yv * v, xu * u, 0.0, -mq * q, kp * pp, 0.0,
    );
    assert!((c_a(&p.added_mass, &nu) - expected).amax() < 1e-15);
}

#[test]
fn damping_is_dissipative() {
    let mut r = rng();
    for p in [set_a(), set_b()] {
        for _ in 0..200 {
            let nu = vec6(&mut r, 3.0);
            let power = nu.dot(&(d(&p.d_lin, &p.d_quad, &nu) * nu));
            // Every DOF of both sets has some damping, so the power is strictly positive.
            assert!(power > 0.0, "νᵀDν = {power}");
        }
    }
}

// ---------------------------------------------------------------- conservation laws

/// No damping, W = B and r_B = r_G: no force but the Coriolis terms, so nothing does work.
fn free_body(rng: &mut StdRng) -> Vehicle {
    let mut p = coupled(rng);
    p.d_lin = Vector6::zeros();
    p.d_quad = Vector6::zeros();
    p.buoyancy_n = p.weight_n;
    p.r_b_m = p.r_g_m;
    Vehicle::new(p).unwrap()
}

#[test]
fn free_tumbling_conserves_kinetic_energy_and_kirchhoff_integrals() {
    let mut r = rng();
    let v = free_body(&mut r);
    let nu0 = Vector6::new(0.3, -0.2, 0.1, 0.8, -0.5, 1.2);
    let mut x = state(&nu0, &Vector6::zeros());
    let (dt, n) = (0.01, 6000); // 60 s
    let env = Environment::default();
    let zero = Vector6::zeros();

    // Kirchhoff's equations M ν̇ = −C(ν)ν with p = Mν conserve ½νᵀMν, |p₁| and p₁·p₂ (the classical
    // integrals of a rigid body moving through ideal fluid): ṗ₁ = p₁ × ν₂ keeps |p₁|, and
    // d(p₁·p₂)/dt = (p₁ × ν₂)·p₂ − p₁·(ν₂ × p₂) = 0.
    let p0 = v.m * nu0;
    let (e0, p1_0, p12_0) = (
        v.kinetic_energy_j(&nu0),
        p0.fixed_rows::<3>(0).norm(),
        p0.fixed_rows::<3>(0).dot(&p0.fixed_rows::<3>(3)),
    );
    let mut max_rel = [0.0f64; 3];
    let mut max_omega_turn = 0.0f64;
    let omega0 = nu0.fixed_rows::<3>(3).into_owned();
    for _ in 0..n {
        x = v.step(&x, &zero, &env, dt, Integrator::Rk4);
        let nu = model::nu(&x);
        let p = v.m * nu;
        let rel = [
            (v.kinetic_energy_j(&nu) - e0).abs() / e0,
            (p.fixed_rows::<3>(0).norm() - p1_0).abs() / p1_0,
            (p.fixed_rows::<3>(0).dot(&p.fixed_rows::<3>(3)) - p12_0).abs() / p12_0.abs(),
        ];
        for (m, r) in max_rel.iter_mut().zip(rel) {
            *m = m.max(r);
        }
        max_omega_turn = max_omega_turn.max(omega0.angle(&nu.fixed_rows::<3>(3).into_owned()));
    }
    assert!(max_rel[0] < 1e-6, "kinetic energy drift {:.3e}", max_rel[0]);
    assert!(max_rel[1] < 1e-6, "|p1| drift {:.3e}", max_rel[1]);
    assert!(max_rel[2] < 1e-6, "p1·p2 drift {:.3e}", max_rel[2]);
    // And it really tumbled: the angular velocity swung far from where it started.
    assert!(max_omega_turn > 0.5, "ω turned only {max_omega_turn} rad");
}

#[test]
fn free_body_keeps_its_linear_impulse_fixed_in_ned() {
    // No external force: the linear impulse p₁ = (Mν)₁ is constant in NED, i.e. R(η) p₁ is constant.
    // This ties the dynamics to the kinematics (R and T integrated along the way).
    let mut r = rng();
    let v = free_body(&mut r);
    let nu0 = Vector6::new(0.2, 0.1, -0.1, 0.3, 0.2, 0.9);
    let mut x = state(&nu0, &Vector6::new(0.0, 0.0, 0.0, 0.1, -0.2, 0.3));
    let ned_impulse = |x: &State| {
        let e = model::eta(x);
        rotation_zyx(e[3], e[4], e[5]) * (v.m * model::nu(x)).fixed_rows::<3>(0)
    };
    let p_ned0 = ned_impulse(&x);
    let env = Environment::default();
    for _ in 0..2000 {
        x = v.step(&x, &Vector6::zeros(), &env, 0.01, Integrator::Rk4);
        assert!(
            model::eta(&x)[4].cos().abs() > 0.1,
            "stay clear of gimbal lock"
        );
        assert!((ned_impulse(&x) - p_ned0).norm() < 1e-7 * p_ned0.norm());
    }
}

#[test]
fn without_damping_kinetic_plus_potential_energy_is_conserved() {
    // g(η) is the gradient of V(η) = (B − W) z + e₃ᵀR(B r_B − W r_G) along η̇ = Jν: with D = 0,
    // ½νᵀMν + V is conserved. Set A's real hydrostatics (1 N heavy, CB 1 cm above CG), tilted.
    let mut r = rng();
    let mut p = coupled(&mut r);
    p.d_lin = Vector6::zeros();
    p.d_quad = Vector6::zeros();
    let v = Vehicle::new(p).unwrap();
    let nu0 = Vector6::new(0.2, -0.1, 0.05, 0.4, -0.3, 0.5);
    let mut x = state(&nu0, &Vector6::new(0.0, 0.0, 1.0, 0.5, -0.4, 0.2));
    let energy =
        |x: &State| v.kinetic_energy_j(&model::nu(x)) + v.potential_energy_j(&model::eta(x));
    let e0 = energy(&x);
    let scale = v.kinetic_energy_j(&nu0) + v.potential_energy_j(&model::eta(&x)).abs();
    let env = Environment::default();
    for _ in 0..3000 {
        x = v.step(&x, &Vector6::zeros(), &env, 0.01, Integrator::Rk4);
        assert!(
            (energy(&x) - e0).abs() < 1e-6 * scale,
            "ΔE = {}",
            energy(&x) - e0
        );
    }
}

// ---------------------------------------------------------------- hydrostatics

#[test]
fn trimmed_level_vehicle_at_rest_stays_at_rest() {
    for p in [set_a(), set_b()] {
        let v = Vehicle::new(p).unwrap();
        let x0 = state(
            &Vector6::zeros(),
            &Vector6::new(3.0, -2.0, 5.0, 0.0, 0.0, 0.7),
        );
        let tau = v.trim_wrench(&model::eta(&x0));
        let x = simulate(
            &v,
            &x0,
            &tau,
            &Environment::default(),
            0.05,
            100.0,
            Integrator::Rk4,
        );
        assert!((x - x0).amax() < 1e-12, "drifted by {}", (x - x0).amax());
    }
}

#[test]
fn untrimmed_vehicles_sink_or_rise_by_their_net_buoyancy() {
    // Set A is 1.0 N heavy in fresh water, set B 2 N buoyant: the first sinks (w > 0, z down), the
    // second rises.
    for (p, sinks) in [(set_a(), true), (set_b(), false)] {
        let v = Vehicle::new(p).unwrap();
        let x0 = state(&Vector6::zeros(), &Vector6::zeros());
        let x = simulate(
            &v,
            &x0,
            &Vector6::zeros(),
            &Environment::default(),
            0.05,
            5.0,
            Integrator::Rk4,
        );
        assert_eq!(x[2] > 0.0, sinks);
        assert_eq!(x[8] > 0.0, sinks);
    }
}

/// Peak |φ|, |θ| over the last `window_s` of a `t_end` s run from a tilted rest, with W = B.
fn tilt_after(mut p: VehicleParams, t_end: f64, window_s: f64) -> (f64, f64, bool) {
    p.buoyancy_n = p.weight_n;
    let v = Vehicle::new(p).unwrap();
    let mut x = state(
        &Vector6::zeros(),
        &Vector6::new(0.0, 0.0, 0.0, 0.4, -0.3, 0.0),
    );
    let energy =
        |x: &State| v.kinetic_energy_j(&model::nu(x)) + v.potential_energy_j(&model::eta(x));
    let (dt, env) = (0.01, Environment::default());
    let n = (t_end / dt) as usize;
    let (mut phi_max, mut theta_max, mut dissipative) = (0.0f64, 0.0f64, true);
    for k in 0..n {
        let e_before = energy(&x);
        x = v.step(&x, &Vector6::zeros(), &env, dt, Integrator::Rk4);
        dissipative &= energy(&x) <= e_before + 1e-12;
        if (k as f64) * dt >= t_end - window_s {
            phi_max = phi_max.max(x[9].abs());
            theta_max = theta_max.max(x[10].abs());
        }
    }
    (phi_max, theta_max, dissipative)
}

#[test]
fn tilted_vehicle_with_cb_above_cg_rights_itself() {
    for p in [set_a(), set_b()] {
        let (phi, theta, dissipative) = tilt_after(p, 120.0, 10.0);
        assert!(
            phi < 0.02 && theta < 0.02,
            "still tilted: φ {phi}, θ {theta}"
        );
        assert!(dissipative, "mechanical energy rose in a step");
    }
}

#[test]
fn tilted_vehicle_with_cb_below_cg_capsizes() {
    // The same vehicle with its CB moved below the CG is top-heavy: the upright pose is unstable.
    let mut p = set_a();
    p.r_b_m = -p.r_b_m;
    let (phi, theta, _) = tilt_after(p, 30.0, 10.0);
    assert!(phi.max(theta) > 1.0, "did not capsize: φ {phi}, θ {theta}");
}

// ---------------------------------------------------------------- kinematics

#[test]
fn rotation_is_orthonormal_and_matches_an_independent_zyx_composition() {
    let mut r = rng();
    for _ in 0..100 {
        let (phi, theta, psi) = (
            r.random_range(-3.1..3.1),
            r.random_range(-1.5..1.5),
            r.random_range(-3.1..3.1),
        );
        let rot = rotation_zyx(phi, theta, psi);
        assert!((rot.transpose() * rot - Matrix3::identity()).amax() < 1e-14);
        assert!((rot.determinant() - 1.0).abs() < 1e-14);
        // nalgebra applies roll, then pitch, then yaw: Rz(ψ) Ry(θ) Rx(φ).
        let independent = Rotation3::from_euler_angles(phi, theta, psi);
        assert!((rot - independent.matrix()).amax() < 1e-14);
    }
}

#[test]
fn rotation_points_body_axes_the_right_way_in_ned() {
    // Heading 90°: the nose (body x) points east.
    let east = rotation_zyx(0.0, 0.0, FRAC_PI_2) * Vector3::x();
    assert!((east - Vector3::y()).norm() < 1e-15);
    // Pitch +90° is nose up: body x points to −z (up).
    let up = rotation_zyx(0.0, FRAC_PI_2, 0.0) * Vector3::x();
    assert!((up + Vector3::z()).norm() < 1e-15);
    // Roll +90° puts the starboard side (body y) down.
    let down = rotation_zyx(FRAC_PI_2, 0.0, 0.0) * Vector3::y();
    assert!((down - Vector3::z()).norm() < 1e-15);
}

#[test]
fn euler_rates_reproduce_the_angular_velocity() {
    // ω = Rx(φ)ᵀ [φ̇, 0, 0] + (Ry(θ)Rx(φ))ᵀ [0, θ̇, 0] + Rᵀ [0, 0, ψ̇] (the zyx sequence): so T(φ, θ)
    // applied to that ω gives back the Euler rates.
    let (phi, theta, psi) = (0.3, -0.6, 1.1);
    let rates = Vector3::new(0.2, -0.5, 0.7);
    let rx = Rotation3::from_euler_angles(phi, 0.0, 0.0);
    let ryx = Rotation3::from_euler_angles(phi, theta, 0.0);
    let rzyx = Rotation3::from_euler_angles(phi, theta, psi);
    let omega = rx.inverse() * Vector3::new(rates.x, 0.0, 0.0)
        + ryx.inverse() * Vector3::new(0.0, rates.y, 0.0)
        + rzyx.inverse() * Vector3::new(0.0, 0.0, rates.z);
    assert!((t_zyx(phi, theta) * omega - rates).norm() < 1e-14);
}

#[test]
fn t_zyx_guard_is_finite_at_vertical() {
    let v = Vehicle::new(set_a()).unwrap();
    for theta in [FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2 - 1e-9, FRAC_PI_2 + 1e-9] {
        let t = t_zyx(0.3, theta);
        assert!(t.iter().all(|x| x.is_finite()));
        assert!(t.amax() <= 1.0 / COS_THETA_MIN + 1.0);
        let x = state(
            &Vector6::new(0.1, 0.0, 0.0, 0.2, 0.3, 0.4),
            &Vector6::new(0.0, 0.0, 0.0, 0.3, theta, 0.0),
        );
        let env = Environment::default();
        assert!(v
            .xdot(&x, &Vector6::zeros(), &env)
            .iter()
            .all(|x| x.is_finite()));
        let (a, b) = v.discrete_jacobians(&x, &Vector6::zeros(), &env, 0.05, Integrator::Rk4);
        assert!(a.iter().chain(b.iter()).all(|x| x.is_finite()));
    }
}

#[test]
fn current_in_ned_seen_from_a_vehicle_heading_east() {
    // Heading east, a northerly current (towards north) comes from the vehicle's left: body −y.
    let eta = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, FRAC_PI_2);
    let nu_c = current_body(&eta, &Vector3::new(1.0, 0.0, 0.0));
    assert!((nu_c - Vector6::new(0.0, -1.0, 0.0, 0.0, 0.0, 0.0)).norm() < 1e-15);
}

#[test]
fn vehicle_drifting_with_the_water_stays_at_rest_relative_to_it_while_turning() {
    // Neutral set A, moving exactly with a NED current and yawing: relative to the water it is a body
    // spinning about a principal axis in still fluid, so ν_r₁ stays zero and it is carried along at
    // the current's velocity. This needs the current's body-frame rate ν̇_c = ν_c1 × ω: without it the
    // relative velocity reaches 0.05 m/s here. What remains (≈4e-4 m/s) is first order in dt, from ν_c
    // being held over each step.
    let mut p = set_a();
    p.buoyancy_n = p.weight_n;
    let v = Vehicle::new(p).unwrap();
    let v_c = Vector3::new(0.4, -0.3, 0.0);
    let eta0 = Vector6::zeros();
    let nu_c0 = current_body(&eta0, &v_c);
    let mut x = state(&(nu_c0 + Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.8)), &eta0);
    let (dt, n) = (0.01, 2000);
    let mut worst = 0.0f64;
    for _ in 0..n {
        let env = Environment {
            nu_c: current_body(&model::eta(&x), &v_c),
            ..Default::default()
        };
        x = v.step(&x, &Vector6::zeros(), &env, dt, Integrator::Rk4);
        let nu_c = current_body(&model::eta(&x), &v_c);
        worst = worst.max((model::nu(&x) - nu_c).fixed_rows::<3>(0).norm());
    }
    let t = dt * n as f64;
    assert!(model::eta(&x)[5] > 1.0, "it did turn");
    assert!(worst < 1e-3, "relative velocity grew to {worst} m/s");
    let carried = Vector3::new(x[6], x[7], x[8]) - v_c * t;
    assert!(carried.norm() < 1e-2, "off the water's path by {carried}");
}

// ---------------------------------------------------------------- steady states

#[test]
fn surge_force_reaches_the_quadratic_terminal_speed() {
    // Steady surge: X_u u + X_u|u| u² = F, so u = (−X_u + √(X_u² + 4 X_u|u| F)) / (2 X_u|u|).
    //
    // Set A is symmetric (r_G = 0), so a surge force excites nothing else. Set B's CG sits 2 cm below
    // the CO, so accelerating in surge seeds a pitch oscillation; above about 0.5 m/s the Munk moment
    // (Z_ẇ − X_u̇) u w then beats its 2.3 N m/rad of righting moment and, with no controller, it
    // pitches over. Below that speed the pitch dies out and the steady state is pure surge again.
    for (p, force_n) in [(set_a(), 40.0), (set_b(), 3.0)] {
        let (xu, xuu) = (p.d_lin[0], p.d_quad[0]);
        let v = Vehicle::new(p).unwrap();
        let u_terminal = (-xu + (xu * xu + 4.0 * xuu * force_n).sqrt()) / (2.0 * xuu);
        let x0 = state(&Vector6::zeros(), &Vector6::zeros());
        let tau = Vector6::new(force_n, 0.0, 0.0, 0.0, 0.0, 0.0) + v.trim_wrench(&model::eta(&x0));
        let x = simulate(
            &v,
            &x0,
            &tau,
            &Environment::default(),
            0.01,
            200.0,
            Integrator::Rk4,
        );
        assert!(
            (x[0] - u_terminal).abs() < 1e-9 * u_terminal,
            "u {} vs {u_terminal}",
            x[0]
        );
        assert!(model::nu(&x).fixed_rows::<5>(1).amax() < 1e-9);
    }
}

#[test]
fn vehicle_at_rest_in_a_current_is_carried_at_the_current_speed() {
    let v = Vehicle::new(set_a()).unwrap();
    let x0 = state(&Vector6::zeros(), &Vector6::zeros());
    let tau = v.trim_wrench(&model::eta(&x0));
    let env = Environment {
        nu_c: current_body(&model::eta(&x0), &Vector3::new(0.5, 0.0, 0.0)),
        ..Default::default()
    };
    let x = simulate(&v, &x0, &tau, &env, 0.01, 200.0, Integrator::Rk4);
    assert!((x[0] - 0.5).abs() < 1e-6, "u = {}", x[0]);
}

#[test]
fn inverse_dynamics_inverts_the_acceleration() {
    let mut r = rng();
    let v = Vehicle::new(coupled(&mut r)).unwrap();
    for _ in 0..20 {
        let x = state(&vec6(&mut r, 1.0), &vec6(&mut r, 1.0));
        let env = Environment {
            nu_c: vec6(&mut r, 0.5),
            tau_ext: vec6(&mut r, 5.0),
        };
        let accel = vec6(&mut r, 1.0);
        let tau = v.inverse_dynamics(&x, &accel, &env);
        assert!((v.nu_dot(&model::nu(&x), &model::eta(&x), &tau, &env) - accel).norm() < 1e-10);
    }
}

// ---------------------------------------------------------------- integration and Jacobians

/// A busy trajectory: thrust in every DOF, a current, an external wrench, starting away from rest.
fn busy_case(rng: &mut StdRng) -> (Vehicle, State, Vector6<f64>, Environment) {
    let v = Vehicle::new(coupled(rng)).unwrap();
    let x0 = state(
        &Vector6::new(0.3, -0.2, 0.1, 0.2, -0.1, 0.3),
        &Vector6::new(1.0, 2.0, 3.0, 0.2, -0.1, 0.5),
    );
    let tau = Vector6::new(20.0, -10.0, 8.0, 1.0, -0.5, 2.0);
    let env = Environment {
        nu_c: Vector6::new(-0.2, 0.1, 0.0, 0.0, 0.0, 0.0),
        tau_ext: Vector6::new(1.0, 0.5, -0.5, 0.05, 0.0, -0.1),
    };
    (v, x0, tau, env)
}

/// Error ratios err(4h)/err(2h) and err(2h)/err(h) against a 1e-4 s reference on the busy case.
///
/// Quadratic damping is switched off here: |ν_r| ν_r is only once differentiable where a component of
/// ν_r crosses zero, and a crossing inside a step costs RK4 its fourth order locally (with it on, the
/// measured ratios scatter between 10 and 19). Every other term, couplings included, is smooth.
fn convergence_ratios(method: Integrator, h: f64) -> (f64, f64) {
    let mut r = rng();
    let (mut v, x0, tau, env) = busy_case(&mut r);
    v.params.d_quad = Vector6::zeros();
    let v = Vehicle::new(v.params).unwrap();
    let t_end = 2.0;
    let reference = simulate(&v, &x0, &tau, &env, 1e-4, t_end, method);
    let err = |dt| (simulate(&v, &x0, &tau, &env, dt, t_end, method) - reference).norm();
    let (e1, e2, e3) = (err(4.0 * h), err(2.0 * h), err(h));
    (e1 / e2, e2 / e3)
}

#[test]
fn rk4_converges_at_fourth_order() {
    let (r1, r2) = convergence_ratios(Integrator::Rk4, 0.01);
    for ratio in [r1, r2] {
        assert!(
            (13.0..19.0).contains(&ratio),
            "halving dt cut the error {ratio}×, expected ≈16×"
        );
    }
}

#[test]
fn euler_converges_at_first_order() {
    let (r1, r2) = convergence_ratios(Integrator::Euler, 0.001);
    for ratio in [r1, r2] {
        assert!(
            (1.8..2.2).contains(&ratio),
            "halving dt cut the error {ratio}×, expected ≈2×"
        );
    }
}

/// Central differences of `f` (12 → 12) and of `f` in τ (6 → 12).
fn finite_differences(
    f: impl Fn(&State, &Vector6<f64>) -> State,
    x: &State,
    tau: &Vector6<f64>,
) -> (Matrix12, Matrix12x6) {
    let mut a = Matrix12::zeros();
    for i in 0..12 {
        let h = 1e-6 * (1.0 + x[i].abs());
        let (mut xp, mut xm) = (*x, *x);
        xp[i] += h;
        xm[i] -= h;
        a.set_column(i, &((f(&xp, tau) - f(&xm, tau)) / (2.0 * h)));
    }
    let mut b = Matrix12x6::zeros();
    for i in 0..6 {
        let h = 1e-6 * (1.0 + tau[i].abs());
        let (mut tp, mut tm) = (*tau, *tau);
        tp[i] += h;
        tm[i] -= h;
        b.set_column(i, &((f(x, &tp) - f(x, &tm)) / (2.0 * h)));
    }
    (a, b)
}

fn assert_close<const C: usize>(
    analytic: &nalgebra::SMatrix<f64, 12, C>,
    numeric: &nalgebra::SMatrix<f64, 12, C>,
    what: &str,
) {
    let scale = numeric.amax().max(1.0);
    let err = (analytic - numeric).amax();
    assert!(
        err < 1e-6 * scale,
        "{what}: max error {err:.3e} (scale {scale:.3e})"
    );
}

#[test]
fn analytic_jacobians_match_finite_differences() {
    let mut r = rng();
    for case in 0..30 {
        let p = if case % 2 == 0 {
            coupled(&mut r)
        } else {
            set_b()
        };
        let v = Vehicle::new(p).unwrap();
        let mut eta = vec6(&mut r, 2.0);
        eta[4] = r.random_range(-1.3..1.3);
        let x = state(&vec6(&mut r, 1.5), &eta);
        let tau = vec6(&mut r, 30.0);
        let env = Environment {
            nu_c: Vector6::new(
                r.random_range(-0.5..0.5),
                r.random_range(-0.5..0.5),
                0.1,
                0.0,
                0.0,
                0.0,
            ),
            tau_ext: vec6(&mut r, 3.0),
        };
        let (a, b) = v.jacobians(&x, &tau, &env);
        let (a_fd, b_fd) = finite_differences(|x, t| v.xdot(x, t, &env), &x, &tau);
        assert_close(&a, &a_fd, "∂f/∂x");
        assert_close(&b, &b_fd, "∂f/∂τ");
    }
}

#[test]
fn discrete_jacobians_match_finite_differences_of_the_step() {
    let mut r = rng();
    for case in 0..10 {
        let (v, x, tau, env) = busy_case(&mut r);
        let x = x + State::from_fn(|_, _| r.random_range(-0.2..0.2));
        for method in [Integrator::Euler, Integrator::Rk4] {
            let dt = if case % 2 == 0 { 0.05 } else { 0.1 };
            let (x_next, a, b) = v.step_with_jacobians(&x, &tau, &env, dt, method);
            assert_eq!(x_next, v.step(&x, &tau, &env, dt, method));
            assert_eq!((a, b), v.discrete_jacobians(&x, &tau, &env, dt, method));
            let (a_fd, b_fd) = finite_differences(|x, t| v.step(x, t, &env, dt, method), &x, &tau);
            assert_close(&a, &a_fd, "∂x⁺/∂x");
            assert_close(&b, &b_fd, "∂x⁺/∂τ");
        }
    }
}
