//! Controller tests against the vehicle model: pole placement checked on the model's own Jacobian, the
//! NED → body rotation of the position error, yaw across ±π, and closed loops to a setpoint.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Complex, DMatrix, Matrix6, Vector3, Vector6};
use rovctl::config;
use rovctl::control::gains::{
    closed_loop_poles, dof_plants, munk_stiffness, pole_placement, DofPlant, PidGains,
};
use rovctl::control::pid::{AntiWindup, Pid, PidObserver, PidSettings, PresetName, Tuning};
use rovctl::control::reference::{ReferenceGenerator, ReferenceSettings};
use rovctl::control::{RefPoint, Setpoint};
use rovctl::model::{self, Environment, Integrator, Vehicle};

fn set_a() -> Vehicle {
    config::vehicle::load_vehicle(None).unwrap()
}

/// The requested poles of one DOF: −ζω ± jω√(1−ζ²) and −αω (ζ < 1 in the shipped config).
fn requested(omega: f64, zeta: f64, alpha: f64) -> Vec<Complex<f64>> {
    let wd = omega * (1.0 - zeta * zeta).sqrt();
    let mut p = vec![
        Complex::new(-zeta * omega, wd),
        Complex::new(-zeta * omega, -wd),
    ];
    if alpha > 0.0 {
        p.push(Complex::new(-alpha * omega, 0.0));
    }
    p
}

/// Greedy nearest matching of `want` in `got` (with multiplicity); returns the worst distance.
fn worst_match(want: &[Complex<f64>], got: &[Complex<f64>]) -> f64 {
    let mut pool: Vec<Complex<f64>> = got.to_vec();
    let mut worst: f64 = 0.0;
    for w in want {
        let (i, d) = pool
            .iter()
            .enumerate()
            .map(|(i, g)| (i, (g - w).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        worst = worst.max(d);
        pool.remove(i);
    }
    worst
}

fn placed_spec() -> rovctl::control::gains::PolePlacement {
    let cfg = config::control::load(None).unwrap();
    match cfg.pid.pole_placement.tuning {
        Tuning::PolePlacement(s) => s,
        Tuning::Fixed(_) => panic!("the default preset is pole placement"),
    }
}

#[test]
fn pole_placement_roots_of_the_characteristic_polynomial() {
    let v = set_a();
    let spec = placed_spec();
    let plants = dof_plants(
        &v,
        &spec.linearisation_speed,
        spec.munk_flow_speed_m_s,
        true,
    );
    let g = pole_placement(&plants, &spec).unwrap();
    for (i, plant) in plants.iter().enumerate() {
        let got = closed_loop_poles(plant, g.kp[i], g.ki[i], g.kd[i]);
        let want = requested(
            spec.natural_frequency_rad_s[i],
            spec.damping_ratio[i],
            spec.integral_pole_fraction[i],
        );
        let shown: Vec<_> = got
            .iter()
            .copied()
            .filter(|z| g.ki[i] > 0.0 || z.norm() > 1e-12)
            .collect();
        assert!(
            worst_match(&want, &shown) < 1e-9,
            "dof {i}: {got:?} vs {want:?}"
        );
    }
}

/// A vehicle the water brakes hard while turning (ArduSub SITL's yaw as `rovctl identify` found it:
/// 0.257 kg m², linear 0.063 N m s/rad, quadratic 7.38 N m s²/rad², so 2 d₂ v* = 1.48 at 0.1 rad/s against
/// the 1.03 the shipped yaw loop asks) is placed with a positive K_d, and its loop at rest, where only the
/// linear damping acts, keeps the damping ratio control.toml asks there (`rest_damping_ratio`, set on the
/// dominant pair's coefficient; all three roots of the characteristic polynomial within 0.05 of it, the
/// integral pole shifting the pair a little): crediting the whole tangent would need K_d = −0.45.
#[test]
fn quadratic_drag_is_credited_only_in_part_so_the_hold_at_rest_stays_damped() {
    let spec = placed_spec();
    let (omega, zeta, alpha) = (
        spec.natural_frequency_rad_s[5],
        spec.damping_ratio[5],
        spec.integral_pole_fraction[5],
    );
    let (m, d_lin, d_quad, v) = (0.257, 0.063, 7.38, spec.linearisation_speed[5]);
    let tangent = DofPlant {
        m,
        d: d_lin + 2.0 * d_quad * v,
        k: 0.0,
        d_rest: d_lin,
    };
    let asked = m * (2.0 * zeta * omega + alpha * omega);
    assert!(tangent.d > asked, "the case: {} vs {asked}", tangent.d);
    let mut plants = [tangent; 6];
    plants[0..5].copy_from_slice(&dof_plants(&set_a(), &spec.linearisation_speed, 0.0, true)[0..5]);
    let g = pole_placement(&plants, &spec).unwrap();
    assert!(g.kd[5] > 0.0, "K_d {}", g.kd[5]);
    let at_rest = DofPlant {
        d: d_lin,
        ..tangent
    };
    for s in closed_loop_poles(&at_rest, g.kp[5], g.ki[5], g.kd[5]) {
        let zeta_s = -s.re / s.norm();
        assert!(
            zeta_s >= spec.rest_damping_ratio - 0.05,
            "pole {s} at rest: ζ {zeta_s:.3}"
        );
    }
}

/// The closed loop of the full linearised model (the model's own analytic Jacobian at hover, all 12
/// states, six integrators) under the PID as state feedback has exactly the requested poles: the
/// per-DOF design is valid for this vehicle (set A is decoupled at hover, r_G = 0, M diagonal).
#[test]
fn pole_placement_on_the_full_model_jacobian() {
    let v = set_a();
    let mut spec = placed_spec();
    // At hover the Jacobian's damping is D_L, and still water has no Munk moment: design there too.
    spec.linearisation_speed = Vector6::zeros();
    spec.munk_flow_speed_m_s = 0.0;
    let plants = dof_plants(
        &v,
        &spec.linearisation_speed,
        spec.munk_flow_speed_m_s,
        true,
    );
    let g = pole_placement(&plants, &spec).unwrap();

    let eta0 = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 0.0);
    let x0 = model::state(&Vector6::zeros(), &eta0);
    let tau0 = v.g(&eta0);
    let (a, b) = v.jacobians(&x0, &tau0, &Environment::default());
    // ∂g/∂η by central differences (g is trigonometric: h = 1e-6 is accurate to ~1e-10).
    let mut g_eta = Matrix6::zeros();
    for j in 0..6 {
        let mut e = Vector6::zeros();
        e[j] = 1e-6;
        let col = (v.g(&(eta0 + e)) - v.g(&(eta0 - e))) / 2e-6;
        g_eta.set_column(j, &col);
    }
    // States [ν; η − η0; ξ], ξ̇ = e = −(η − η0); τ = −K_p (η − η0) + K_i ξ − K_d ν + g(η).
    let kp = Matrix6::from_diagonal(&g.kp);
    let ki = Matrix6::from_diagonal(&g.ki);
    let kd = Matrix6::from_diagonal(&g.kd);
    let b_nu = b.fixed_view::<6, 6>(0, 0).into_owned();
    let mut acl = DMatrix::<f64>::zeros(18, 18);
    let a_nn = a.fixed_view::<6, 6>(0, 0) - b_nu * kd;
    let a_ne = a.fixed_view::<6, 6>(0, 6) + b_nu * (g_eta - kp);
    acl.view_mut((0, 0), (6, 6)).copy_from(&a_nn);
    acl.view_mut((0, 6), (6, 6)).copy_from(&a_ne);
    acl.view_mut((0, 12), (6, 6)).copy_from(&(b_nu * ki));
    acl.view_mut((6, 0), (6, 6))
        .copy_from(&a.fixed_view::<6, 6>(6, 0));
    acl.view_mut((6, 6), (6, 6))
        .copy_from(&a.fixed_view::<6, 6>(6, 6));
    acl.view_mut((12, 6), (6, 6))
        .copy_from(&(-Matrix6::<f64>::identity()));
    let mut want = Vec::new();
    for i in 0..6 {
        want.extend(requested(
            spec.natural_frequency_rad_s[i],
            spec.damping_ratio[i],
            spec.integral_pole_fraction[i],
        ));
        if spec.integral_pole_fraction[i] == 0.0 {
            // no integral action (shipped surge and sway): the state ξ_i feeds nothing, a pole at 0
            want.push(Complex::new(0.0, 0.0));
        }
    }
    assert_eq!(want.len(), 18);
    // Distinct requested poles with their multiplicity (the translational DOFs share ω_n and ζ).
    let mut distinct: Vec<(Complex<f64>, usize)> = Vec::new();
    for w in &want {
        match distinct.iter_mut().find(|(d, _)| (d - w).norm() < 1e-9) {
            Some((_, k)) => *k += 1,
            None => distinct.push((*w, 1)),
        }
    }
    // λ is an eigenvalue of A_cl with k independent eigenvectors iff p I − A_cl has exactly k zero
    // singular values. Multiplicities summing to 18 then pin the whole spectrum to the requested poles.
    // (Singular values, not an eigen-solver: robust for repeated eigenvalues.)
    let a_c = acl.map(|v| Complex::new(v, 0.0));
    let mut total = 0;
    for (pole, k) in &distinct {
        let m = DMatrix::<Complex<f64>>::identity(18, 18) * *pole - &a_c;
        let mut sv: Vec<f64> = m.singular_values().iter().copied().collect();
        sv.sort_by(f64::total_cmp);
        assert!(sv[k - 1] < 1e-9, "pole {pole}: σ = {:?}", &sv[..k + 1]);
        assert!(
            sv[*k] > 1e-4,
            "pole {pole} has more than {k} eigenvectors: {:?}",
            &sv[..k + 1]
        );
        total += k;
    }
    assert_eq!(total, 18);
}

/// P-only gains 1 on every DOF, nothing else: τ = e.
fn unit_p() -> PidSettings {
    PidSettings {
        gains: PidGains {
            kp: Vector6::repeat(1.0),
            ki: Vector6::zeros(),
            kd: Vector6::zeros(),
        },
        output_limit: Vector6::repeat(1e3),
        integral_limit: Vector6::repeat(1e3),
        restoring_feedforward: false,
        damping_feedforward: false,
        coriolis_feedforward: false,
        inertia_feedforward: false,
        anti_windup: AntiWindup::Conditional,
        integral_while_moving: 1.0,
        feedforward_accel_limit_m_s2: 0.0,
        feedforward_yaw_accel_limit_rad_s2: 0.0,
        position_error_filter_hz: 0.0,
        velocity_filter_hz: 0.0,
        effectiveness: false,
        observer: PidObserver::off(),
    }
}

fn hold_at(x: f64, y: f64, z: f64, yaw: f64) -> RefPoint {
    RefPoint {
        eta: Vector6::new(x, y, z, 0.0, 0.0, yaw),
        nu: Vector6::zeros(),
    }
}

#[test]
fn north_error_becomes_a_body_force_by_heading() {
    let v = set_a();
    let mut pid = Pid::new(&v, unit_p());
    // Target 1 m north of the vehicle. Facing east (ψ = 90°) north is on the port side, −y; facing west
    // (ψ = −90°) it is starboard, +y; facing south it is astern, −x; facing north it is ahead, +x.
    for (psi, want) in [
        (FRAC_PI_2, Vector3::new(0.0, -1.0, 0.0)),
        (-FRAC_PI_2, Vector3::new(0.0, 1.0, 0.0)),
        (PI, Vector3::new(-1.0, 0.0, 0.0)),
        (0.0, Vector3::new(1.0, 0.0, 0.0)),
    ] {
        let x = model::state(
            &Vector6::zeros(),
            &Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, psi),
        );
        let tau = pid.output(&x, &hold_at(1.0, 0.0, 2.0, psi)).tau;
        let f = tau.fixed_rows::<3>(0).into_owned();
        assert!((f - want).norm() < 1e-12, "ψ = {psi}: {f:?}");
    }
}

/// The horizontal position-error filter is the first-order low-pass it says: white noise of σ on the
/// north fix, P-only unit gains, gives a surge force whose sample-to-sample change has the standard
/// deviation (1 − a)/√(1 + a) of the unfiltered one, a = e^{−2π f Δt} (0.377 at 2 Hz and 20 Hz:
/// y_k = a y_{k−1} + (1 − a) x_k has Var(Δy) = 2 (1 − a)² σ² / (1 + a)); depth noise passes unfiltered.
#[test]
fn the_position_error_filter_cuts_the_noise_reaching_the_thrust_as_a_first_order_low_pass() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let v = set_a();
    let act = config::actuation::load(None).unwrap().build().unwrap();
    let limits = act.curves.limits(16.0);
    let (f_hz, dt) = (2.0, 0.05);
    let run = |filter_hz: f64| {
        let mut settings = unit_p();
        settings.position_error_filter_hz = filter_hz;
        let mut pid = Pid::new(&v, settings);
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.02).unwrap();
        let (mut surge, mut heave) = (Vec::new(), Vec::new());
        for _ in 0..20_000 {
            let eta = Vector6::new(
                noise.sample(&mut rng),
                0.0,
                2.0 + noise.sample(&mut rng),
                0.0,
                0.0,
                0.0,
            );
            let x = model::state(&Vector6::zeros(), &eta);
            let out = pid.output(&x, &hold_at(0.0, 0.0, 2.0, 0.0));
            pid.advance(&act.allocator.allocate(&out.tau, &limits), dt);
            surge.push(out.tau[0]);
            heave.push(out.tau[2]);
        }
        let step_std = |v: &[f64]| {
            let d: Vec<f64> = v.windows(2).skip(100).map(|w| w[1] - w[0]).collect();
            let m = d.iter().sum::<f64>() / d.len() as f64;
            (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64).sqrt()
        };
        (step_std(&surge), step_std(&heave))
    };
    let (raw_surge, raw_heave) = run(0.0);
    let (surge, heave) = run(f_hz);
    let a = (-2.0 * PI * f_hz * dt).exp();
    let want = (1.0 - a) / (1.0 + a).sqrt();
    let got = surge / raw_surge;
    assert!(
        (got - want).abs() < 0.03 * want,
        "ratio {got:.4}, first order {want:.4}"
    );
    assert!((heave / raw_heave - 1.0).abs() < 1e-9, "depth unfiltered");
}

#[test]
fn yaw_error_takes_the_short_way_across_pi() {
    let v = set_a();
    let mut pid = Pid::new(&v, unit_p());
    // At 179° wanting −179°: turning on through 180° is the 2° way, so the error is +2° (not −358°).
    let x = model::state(
        &Vector6::zeros(),
        &Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 179f64.to_radians()),
    );
    let tau = pid
        .output(&x, &hold_at(0.0, 0.0, 2.0, (-179f64).to_radians()))
        .tau;
    assert!((tau[5] - 2f64.to_radians()).abs() < 1e-12, "{}", tau[5]);
    // A reference yaw unwrapped past π (3.3 rad ≡ −2.98 rad) is the same heading.
    let x = model::state(
        &Vector6::zeros(),
        &Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, -2.98),
    );
    let tau = pid.output(&x, &hold_at(0.0, 0.0, 2.0, 3.3)).tau;
    assert!((tau[5] - model::wrap_pi(3.3 + 2.98)).abs() < 1e-12);
    assert!(tau[5].abs() < 0.01);
}

#[test]
fn yaw_reference_crosses_pi_the_short_way_without_a_jump() {
    let settings = ReferenceSettings::default();
    let start = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 170f64.to_radians());
    let mut g = ReferenceGenerator::new(settings, &start, 0.0);
    g.goto(
        &Setpoint {
            x_m: 0.0,
            y_m: 0.0,
            z_m: 2.0,
            yaw_rad: (-170f64).to_radians(),
        },
        0.0,
    )
    .unwrap();
    let dt = 0.01;
    let mut prev = g.sample(0.0).eta[5];
    let mut t = 0.0;
    while t < g.end_time_s() + 1.0 {
        t += dt;
        let psi = g.sample(t).eta[5];
        // Continuous: no step larger than the rate limit allows.
        assert!((psi - prev).abs() <= settings.yaw_rate_rad_s * dt + 1e-9);
        // The short way: always within the 20° arc from 170° up through 180° to 190° (= −170°).
        let progress = model::wrap_pi(psi - 170f64.to_radians()).to_degrees();
        assert!(
            (-1e-9..=20.0 + 1e-9).contains(&progress),
            "{progress}° at {t}"
        );
        prev = psi;
    }
    let end = g.sample(t).eta[5];
    assert!((model::wrap_pi(end) - (-170f64).to_radians()).abs() < 1e-9);
    // 20° at ≤ 0.5 rad/s and 0.5 rad/s²: the short way takes ~1.2 s, the long way (340°) ~13 s.
    assert!(g.end_time_s() < 2.0, "{}", g.end_time_s());
}

#[test]
fn pid_drives_the_model_to_a_setpoint_in_a_current() {
    let v = set_a();
    let act = config::actuation::load(None).unwrap().build().unwrap();
    let limits = act.curves.limits(16.0);
    let cfg = config::control::load(None).unwrap();
    let mut pid = Pid::new(&v, cfg.pid.settings(PresetName::PolePlacement, &v).unwrap());
    let start = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 170f64.to_radians());
    let mut reference = ReferenceGenerator::new(cfg.reference, &start, 0.0);
    let goal = Setpoint {
        x_m: 3.0,
        y_m: -2.0,
        z_m: 3.0,
        yaw_rad: (-150f64).to_radians(),
    };
    reference.goto(&goal, 0.0).unwrap();
    let mut x = model::state(&Vector6::zeros(), &start);
    let v_c = Vector3::new(0.2, -0.1, 0.0);
    let dt = 0.05;
    for k in 0..(90.0 / dt) as usize {
        let out = pid.output(&x, &reference.sample(k as f64 * dt));
        // The real chain: allocation within the T200 limits, τ = B f.
        let alloc = act.allocator.allocate(&out.tau, &limits);
        pid.advance(&alloc, dt);
        let tau = act.allocator.b * alloc.forces_n;
        for _ in 0..10 {
            let env = Environment {
                nu_c: model::current_body(&model::eta(&x), &v_c),
                tau_ext: Vector6::zeros(),
            };
            x = v.step(&x, &tau, &env, dt / 10.0, Integrator::Rk4);
        }
    }
    let eta = model::eta(&x);
    let p_err = (eta.fixed_rows::<3>(0) - Vector3::new(goal.x_m, goal.y_m, goal.z_m)).norm();
    // Integral action removes the offset the current would leave (P alone: drag / K_p ≈ 0.3 m).
    assert!(p_err < 0.02, "position error {p_err} m");
    assert!(model::wrap_pi(eta[5] - goal.yaw_rad).abs() < 1f64.to_radians());
    assert!(eta[3].abs() < 0.02 && eta[4].abs() < 0.02, "level: {eta:?}");
}

/// A current the thrusters cannot hold against: the vehicle is swept away and the position error grows
/// without bound. Returns the PID's horizontal integral force ‖τ_I,xy‖ at 30 s and at 60 s.
fn swept_away(anti_windup: AntiWindup) -> (f64, f64) {
    let v = set_a();
    let act = config::actuation::load(None).unwrap().build().unwrap();
    let limits = act.curves.limits(16.0);
    let cfg = config::control::load(None).unwrap();
    let mut settings = cfg.pid.settings(PresetName::PolePlacement, &v).unwrap();
    // Only the anti-windup may bound the integrator here.
    settings.integral_limit = Vector6::repeat(1e9);
    settings.anti_windup = anti_windup;
    let mut pid = Pid::new(&v, settings);
    let eta0 = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 0.0);
    let hold = RefPoint {
        eta: eta0,
        nu: Vector6::zeros(),
    };
    let mut x = model::state(&Vector6::zeros(), &eta0);
    // 1.5 m/s from ahead: surge drag 13.7·1.5 + 141·1.5² ≈ 338 N against ≈ 129 N of surge thrust.
    let v_c = Vector3::new(-1.5, 0.0, 0.0);
    let dt = 0.05;
    let mut at_30 = 0.0;
    for k in 0..(60.0 / dt) as usize {
        let out = pid.output(&x, &hold);
        let alloc = act.allocator.allocate(&out.tau, &limits);
        pid.advance(&alloc, dt);
        let tau = act.allocator.b * alloc.forces_n;
        for _ in 0..10 {
            let env = Environment {
                nu_c: model::current_body(&model::eta(&x), &v_c),
                tau_ext: Vector6::zeros(),
            };
            x = v.step(&x, &tau, &env, dt / 10.0, Integrator::Rk4);
        }
        if k + 1 == (30.0 / dt) as usize {
            at_30 = pid.integral_wrench().fixed_rows::<2>(0).norm();
        }
    }
    assert!(model::eta(&x)[0] < -20.0, "the current must win: {x:?}");
    (at_30, pid.integral_wrench().fixed_rows::<2>(0).norm())
}

#[test]
fn integrator_stays_bounded_when_the_thrusters_saturate() {
    // All four horizontal T200s at full forward thrust (16 V) give at most 4 × 51.5 N in any horizontal
    // direction: an integral term beyond that asks for thrust that does not exist.
    let act = config::actuation::load(None).unwrap().build().unwrap();
    let horizontal_max_n = 4.0 * act.curves.limits(16.0).max_forward_n;
    let (i30, i60) = swept_away(AntiWindup::Conditional);
    assert!(i60 <= horizontal_max_n, "{i60} N > {horizontal_max_n} N");
    // And it has (nearly) stopped growing although the error keeps growing. Not exactly: the swept
    // vehicle is unstable in pitch (the Munk moment of a 1.5 m/s flow exceeds the saturated thrusters),
    // and while it pitches the allocation is briefly unsaturated in surge, so the integral may creep.
    assert!(
        i60 <= i30 + 0.1 * horizontal_max_n,
        "still winding: {i30} → {i60} N"
    );
    // Without anti-windup the same run winds far beyond what the thrusters could ever deliver. How far is
    // chaotic (the body-frame integral rotates as the swept vehicle yaws: a 1e-9 change in the forces
    // moves the 60 s value between ≈ 1100 and 2100 N), so the bound is a factor that every run clears.
    let (_, wound) = swept_away(AntiWindup::None);
    assert!(wound > 4.0 * horizontal_max_n, "{wound} N");
}

#[test]
fn reference_velocity_is_seen_from_the_vehicle_body() {
    // The reference moves north at 0.5 m/s facing north (ν_ref = [0.5, 0, 0]); a vehicle facing east
    // sees that motion to its port side: [0, −0.5, 0]. A reference yaw rate is the same yaw rate.
    let reference = RefPoint {
        eta: Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 0.0),
        nu: Vector6::new(0.5, 0.0, 0.0, 0.0, 0.0, 0.2),
    };
    let eta = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, FRAC_PI_2);
    let v = rovctl::control::pid::reference_velocity_body(&eta, &reference);
    assert!(
        (v - Vector6::new(0.0, -0.5, 0.0, 0.0, 0.0, 0.2)).norm() < 1e-12,
        "{v:?}"
    );
}

/// `integral_while_moving`: a DOF whose reference moves integrates that fraction of its error; at rest
/// all of it. With K_i = 1 and τ delivered exactly, one 0.1 s cycle at a 0.5 m surge error adds
/// K_i · e · Δt = 0.05 N to the surge integral at rest, and nothing while the surge reference moves
/// (a heave error, its reference at rest, keeps integrating meanwhile).
#[test]
fn the_integrators_learn_at_rest_not_while_the_reference_moves() {
    use rovctl::actuation::Allocation;
    let settings = PidSettings {
        gains: PidGains {
            kp: Vector6::zeros(),
            ki: Vector6::repeat(1.0),
            kd: Vector6::zeros(),
        },
        integral_while_moving: 0.0,
        ..unit_p()
    };
    let mut pid = Pid::new(&set_a(), settings);
    let x = model::State::zeros();
    let delivered = |tau: Vector6<f64>| Allocation {
        forces_n: nalgebra::SVector::<f64, 8>::zeros(),
        achieved_wrench: tau,
        saturated: false,
    };
    // Surge moving at 0.2 m/s, 0.5 m ahead; heave 0.3 m below, at rest.
    let moving = RefPoint {
        eta: Vector6::new(0.5, 0.0, 0.3, 0.0, 0.0, 0.0),
        nu: Vector6::new(0.2, 0.0, 0.0, 0.0, 0.0, 0.0),
    };
    let out = pid.output(&x, &moving);
    pid.advance(&delivered(out.tau), 0.1);
    let i = pid.integral_wrench();
    assert!(i[0].abs() < 1e-12, "surge integrated while moving: {i}");
    assert!((i[2] - 0.03).abs() < 1e-12, "heave at rest: {i}");
    // The same surge error with the reference at rest.
    let out = pid.output(&x, &hold_at(0.5, 0.0, 0.3, 0.0));
    pid.advance(&delivered(out.tau), 0.1);
    let i = pid.integral_wrench();
    assert!((i[0] - 0.05).abs() < 1e-12, "surge at rest: {i}");
    assert!((i[2] - 0.06).abs() < 1e-12, "heave: {i}");
}

/// The yaw stiffness the placement adds back is the model's own Munk moment: a vehicle at rest in a
/// current U, turned by ±δ, feels N(δ) from its full dynamics (C_A(ν_r) ν_r, damping, everything); the
/// most destabilising ∂N/∂ψ over the flow's directions is |a_y − a_x| U² (Wu 2018: 7.2 kg × U²).
#[test]
fn the_yaw_placement_covers_the_model_munk_moment_in_the_worst_flow_direction() {
    let wu =
        Vehicle::new(config::vehicle::load_builtin("bluerov2-heavy-wu2018.toml").unwrap()).unwrap();
    let u = 0.5;
    let yaw_moment = |psi: f64, beta: f64| {
        let eta = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, psi);
        let env = Environment {
            nu_c: model::current_body(&eta, &Vector3::new(u * beta.cos(), u * beta.sin(), 0.0)),
            ..Environment::default()
        };
        let x = model::state(&Vector6::zeros(), &eta);
        // M ν̇ = τ − (C + D) ν_r − g at τ = g: yaw is decoupled in M here (r_g on the z axis).
        let tau = wu.g(&eta);
        wu.m[(5, 5)] * wu.xdot(&x, &tau, &env)[5]
    };
    let h = 1e-4;
    let worst = (0..72)
        .map(|k| {
            let beta = (k as f64 * 5.0).to_radians();
            (yaw_moment(h, beta) - yaw_moment(-h, beta)) / (2.0 * h)
        })
        .fold(f64::NEG_INFINITY, f64::max);
    let want = munk_stiffness(&wu.params, u);
    assert!((want - 7.2 * u * u).abs() < 1e-9, "{want}");
    assert!(
        (worst - want).abs() < 0.01 * want,
        "model: ∂N/∂ψ up to {worst:.4} N m/rad, the placement's term {want:.4}"
    );
    // And the placed yaw loop keeps the requested poles on that negative spring.
    let mut spec = placed_spec();
    spec.munk_flow_speed_m_s = u;
    let plants = dof_plants(&wu, &spec.linearisation_speed, u, true);
    assert!((plants[5].k + want).abs() < 1e-12);
    let g = pole_placement(&plants, &spec).unwrap();
    let got = closed_loop_poles(&plants[5], g.kp[5], g.ki[5], g.kd[5]);
    let asked = requested(
        spec.natural_frequency_rad_s[5],
        spec.damping_ratio[5],
        spec.integral_pole_fraction[5],
    );
    assert!(worst_match(&asked, &got) < 1e-9, "{got:?} vs {asked:?}");
}

/// Closed loop of the shipped PID on set A through the real allocation, the plant's thrust per newton
/// `kappa` times the model's and `tether_n` pulling in +x (NED) from t = 1 s. Returns the NED trajectory
/// (one sample per 20 Hz cycle) and the PID's final disturbance estimate.
/// How the PID's disturbance observer flies in [`fly`].
#[derive(Clone, Copy, PartialEq)]
enum Observer {
    /// As control.toml configures it.
    On,
    /// Configured off.
    Off,
    /// Configured on, suspended for an identification run from the start.
    Suspended,
}

fn fly(
    observer: Observer,
    kappa: f64,
    tether_n: f64,
    goal: Setpoint,
    seconds: f64,
) -> (Vec<Vector6<f64>>, Vector6<f64>) {
    let v = set_a();
    let act = config::actuation::load(None).unwrap().build().unwrap();
    let limits = act.curves.limits(16.0);
    let cfg = config::control::load(None).unwrap();
    let mut settings = cfg.pid.settings(PresetName::PolePlacement, &v).unwrap();
    if observer == Observer::Off {
        settings.observer = PidObserver::off();
    }
    let mut pid = Pid::new(&v, settings);
    pid.suspend_observer(observer == Observer::Suspended);
    let start = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 0.0);
    let mut reference = ReferenceGenerator::new(cfg.reference, &start, 0.0);
    reference.goto(&goal, 0.0).unwrap();
    let mut x = model::state(&Vector6::zeros(), &start);
    let dt = 0.05;
    // The plant's thrust follows the command through the T200's lag (bench.toml's 0.15 s).
    let mut delivered = Vector6::zeros();
    let a = (-dt / 10.0 / 0.15f64).exp();
    let mut path = Vec::new();
    for k in 0..(seconds / dt) as usize {
        let t = k as f64 * dt;
        let out = pid.output(&x, &reference.sample(t));
        let alloc = act.allocator.allocate(&out.tau, &limits);
        pid.advance(&alloc, dt);
        let tau = act.allocator.b * alloc.forces_n * kappa;
        let pull = if t >= 1.0 { tether_n } else { 0.0 };
        for _ in 0..10 {
            delivered = a * delivered + (1.0 - a) * tau;
            let r = model::rotation_zyx(x[9], x[10], x[11]);
            let f = r.transpose() * Vector3::new(pull, 0.0, 0.0);
            let env = Environment {
                nu_c: Vector6::zeros(),
                tau_ext: Vector6::new(f.x, f.y, f.z, 0.0, 0.0, 0.0),
            };
            x = v.step(&x, &delivered, &env, dt / 10.0, Integrator::Rk4);
        }
        path.push(model::eta(&x));
    }
    (path, *pid.disturbance())
}

/// Hold the origin at `z_m` of depth, facing north.
fn at_depth(z_m: f64) -> Setpoint {
    Setpoint {
        x_m: 0.0,
        y_m: 0.0,
        z_m,
        yaw_rad: 0.0,
    }
}

/// A tether pulling 20 N in surge from t = 1 s, holding station: the observer finds the pull (the
/// force injected, not a figure of the code) and holds the vehicle within half the excursion of the integrator
/// alone, whose error must grow until K_p e + τ_I balances the pull.
#[test]
fn the_disturbance_observer_finds_a_tether_pull_and_holds_station_against_it() {
    let hold = at_depth(2.0);
    let peak = |path: &[Vector6<f64>]| path.iter().map(|e| e[0].abs()).fold(0.0, f64::max);
    let (with, d_hat) = fly(Observer::On, 1.0, 20.0, hold, 30.0);
    let (without, _) = fly(Observer::Off, 1.0, 20.0, hold, 30.0);
    assert!((d_hat[0] - 20.0).abs() < 0.5, "surge estimate {d_hat}");
    assert!(d_hat[1].abs() < 0.5 && d_hat[2].abs() < 0.5, "{d_hat}");
    let (p_with, p_without) = (peak(&with), peak(&without));
    assert!(p_with < 0.5 * p_without, "{p_with} m vs {p_without} m");
    assert!(with.last().unwrap()[0].abs() < 0.005, "{:?}", with.last());
}

/// An identification run suspends the observer: the PID then flies exactly as one configured without
/// it (the same trajectory to the bit, under the same tether pull), and estimates nothing.
#[test]
fn a_suspended_observer_flies_as_a_pid_without_one() {
    let hold = at_depth(2.0);
    let (suspended, d_hat) = fly(Observer::Suspended, 1.0, 20.0, hold, 10.0);
    let (off, _) = fly(Observer::Off, 1.0, 20.0, hold, 10.0);
    let (on, _) = fly(Observer::On, 1.0, 20.0, hold, 10.0);
    assert_eq!(suspended, off);
    assert_ne!(
        suspended, on,
        "the observer changes the flight when it is on"
    );
    assert_eq!(d_hat, Vector6::zeros());
}

/// The disturbance-observer loop makes a plant whose thrust per newton is 2.5× the model's answer like
/// the model (nominal-model recovery): the 1 m depth step on it follows the nominal plant's own step
/// response far more closely than without the observer, and overshoots within issue 10's 10 %.
#[test]
fn the_disturbance_observer_makes_a_stronger_plant_answer_like_its_model() {
    let down = at_depth(3.0);
    let (nominal, _) = fly(Observer::On, 1.0, 0.0, down, 30.0);
    let deviation = |path: &[Vector6<f64>]| {
        path.iter()
            .zip(&nominal)
            .map(|(a, b)| (a[2] - b[2]).abs())
            .fold(0.0, f64::max)
    };
    let overshoot_pct = |path: &[Vector6<f64>]| {
        (path.iter().map(|e| e[2]).fold(f64::MIN, f64::max) - 3.0).max(0.0) * 100.0
    };
    let (strong_with, _) = fly(Observer::On, 2.5, 0.0, down, 30.0);
    let (strong_without, _) = fly(Observer::Off, 2.5, 0.0, down, 30.0);
    let (dev_with, dev_without) = (deviation(&strong_with), deviation(&strong_without));
    assert!(
        dev_with < 0.5 * dev_without,
        "{dev_with} m vs {dev_without} m"
    );
    assert!(
        overshoot_pct(&strong_with) <= 10.0,
        "{}",
        overshoot_pct(&strong_with)
    );
    assert!(
        overshoot_pct(&strong_with) < overshoot_pct(&strong_without),
        "{} vs {}",
        overshoot_pct(&strong_with),
        overshoot_pct(&strong_without)
    );
}
