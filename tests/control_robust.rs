//! Robust pole placement (src/control/robust.rs) against two independent computations: the
//! continuous-time closed-loop poles (companion matrix of m s³ + (d + K_d) s² + (k + K_p) s + K_i,
//! `gains::closed_loop_poles`) in the limit of fast sampling, and a time-domain simulation of the
//! sampled loop (RK4 on m ÿ + d ẏ + k y = b f, τ ḟ = u − f, one period of delay) that shows which gains
//! ring down and which oscillate.

use rovctl::control::gains::{closed_loop_poles, DofPlant};
use rovctl::control::robust::{
    choose, closed_loop_eigenvalues, placed_gains, worst_damping_ratio, RobustSpec, SmallSet,
};

fn spec(period_s: f64, delay_samples: usize, gains: &[f64], lags: &[f64]) -> RobustSpec {
    RobustSpec {
        gain_scale: SmallSet::new(gains),
        thruster_lag_s: SmallSet::new(lags),
        delay_samples,
        period_s,
        min_damping_ratio: 0.25,
        damping_ratio_candidates: SmallSet::new(&[0.7, 0.9, 1.2, 1.5]),
        damping_credit: 1.0,
    }
}

/// The Heavy's heave (set A: 13.5 + 18.68 kg, D_L 33 + tangent of 190 |w| w at 0.05 m/s) and roll
/// (0.26 + 0.189 kg m², no linear damping, righting moment B·BG = 131.45 N · 0.01 m).
const HEAVE: DofPlant = DofPlant {
    m: 32.18,
    d: 52.0,
    k: 0.0,
    d_rest: 33.0,
};
const ROLL: DofPlant = DofPlant {
    m: 0.449,
    d: 0.0,
    k: 1.3145,
    d_rest: 0.0,
};

#[test]
fn fast_sampling_without_delay_gives_the_continuous_poles() {
    let h = 1e-4;
    let s = spec(h, 0, &[1.0], &[0.0]);
    let (kp, ki, kd) = placed_gains(&HEAVE, 1.0, 0.9, 0.2).expect("gains");
    let z = closed_loop_eigenvalues(&HEAVE, 1.0, 0.0, (kp, ki, kd), &s);
    let mut discrete: Vec<(f64, f64)> = z
        .iter()
        .filter(|zi| zi.norm() > 1e-9)
        .map(|zi| {
            let sc = nalgebra::Complex::new(zi.norm().ln(), zi.im.atan2(zi.re)) / h;
            (sc.re, sc.im.abs())
        })
        .collect();
    let mut continuous: Vec<(f64, f64)> = closed_loop_poles(&HEAVE, kp, ki, kd)
        .iter()
        .map(|p| (p.re, p.im.abs()))
        .collect();
    discrete.sort_by(|a, b| a.partial_cmp(b).unwrap());
    continuous.sort_by(|a, b| a.partial_cmp(b).unwrap());
    assert_eq!(discrete.len(), 3, "{discrete:?}");
    for (d, c) in discrete.iter().zip(&continuous) {
        assert!(
            (d.0 - c.0).abs() < 2e-3 && (d.1 - c.1).abs() < 2e-3,
            "{d:?} vs {c:?}"
        );
    }
    // And they are where pole placement put them: ω_n = 1, ζ = 0.9, integral pole at −0.2.
    assert!(continuous.iter().any(|c| (c.0 + 0.2).abs() < 1e-6));
}

/// Peak |y| over the last `tail_s` of a sampled-loop simulation from y(0) = 0.1 (RK4 at 1 ms).
fn simulate_tail_peak(
    plant: &DofPlant,
    b: f64,
    lag_s: f64,
    gains: (f64, f64, f64),
    h: f64,
) -> (f64, f64) {
    let (kp, ki, kd) = gains;
    let (mut y, mut v, mut f) = (0.1_f64, 0.0_f64, 0.0_f64);
    let (mut integral, mut u_delayed) = (0.0_f64, 0.0_f64);
    let steps = (h / 1e-3).round() as usize;
    let dt = h / steps as f64;
    let total_s = 20.0;
    let mut early: f64 = 0.0;
    let mut late: f64 = 0.0;
    let mut t = 0.0;
    while t < total_s {
        // Sample, compute, apply one period later (the delay state).
        let u_now = -kp * y - kd * v + ki * integral;
        integral -= y * h;
        let u = u_delayed;
        u_delayed = u_now;
        for _ in 0..steps {
            let deriv = |y: f64, v: f64, f: f64| {
                let force = if lag_s > 0.0 { f } else { u };
                let fdot = if lag_s > 0.0 { (u - f) / lag_s } else { 0.0 };
                (v, (b * force - plant.d * v - plant.k * y) / plant.m, fdot)
            };
            let k1 = deriv(y, v, f);
            let k2 = deriv(
                y + 0.5 * dt * k1.0,
                v + 0.5 * dt * k1.1,
                f + 0.5 * dt * k1.2,
            );
            let k3 = deriv(
                y + 0.5 * dt * k2.0,
                v + 0.5 * dt * k2.1,
                f + 0.5 * dt * k2.2,
            );
            let k4 = deriv(y + dt * k3.0, v + dt * k3.1, f + dt * k3.2);
            y += dt / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
            v += dt / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
            f += dt / 6.0 * (k1.2 + 2.0 * k2.2 + 2.0 * k3.2 + k4.2);
        }
        t += h;
        if (5.0..10.0).contains(&t) {
            early = early.max(y.abs());
        }
        if t >= 15.0 {
            late = late.max(y.abs());
        }
    }
    (early, late)
}

#[test]
fn the_old_roll_gains_oscillate_on_a_stiffer_plant_and_the_robust_ones_ring_down() {
    // The shipped roll loop before the robust placement: ω_n = 4 rad/s, ζ = 0.9, α = 0.1, on a plant
    // answering 4× harder with a 0.25 s thruster lag and one 50 ms period of delay (ArduSub SITL's
    // roll and pitch answer 2-4× harder than the design model).
    let h = 0.05;
    let old = placed_gains(&ROLL, 4.0, 0.9, 0.1).expect("gains");
    let (_, old_late) = simulate_tail_peak(&ROLL, 4.0, 0.25, old, h);
    assert!(
        old_late > 0.1,
        "old gains should not settle: late peak {old_late}"
    );

    let s = spec(h, 1, &[0.5, 1.0, 2.0, 3.0, 4.0], &[0.0, 0.15, 0.25]);
    let c = choose(3, &ROLL, 4.0, 0.1, &s);
    let new = c.gains;
    for b in [0.5, 1.0, 4.0] {
        for lag in [0.0, 0.25] {
            // From a 0.1 rad tilt, the last 5 s stay under 5 % of it (the old gains grow past it).
            let (early, late) = simulate_tail_peak(&ROLL, b, lag, new, h);
            assert!(
                late < 5e-3,
                "b {b}, lag {lag}: late peak {late} vs early {early}"
            );
        }
    }
    // The eigenvalue test agrees with the simulations: unstable before, damped after.
    assert!(worst_damping_ratio(&ROLL, old.0, old.1, old.2, &s) < 0.0);
    assert!(worst_damping_ratio(&ROLL, new.0, new.1, new.2, &s) > 0.0);
}

#[test]
fn a_loop_that_meets_the_requirement_keeps_its_ceiling() {
    // A lightly damped heave at 0.5 rad/s is far inside every plant's limits: the search keeps the
    // ceiling.
    let plant = DofPlant { d: 10.0, ..HEAVE };
    let s = spec(0.05, 1, &[0.5, 1.0, 2.0], &[0.0, 0.15]);
    let c = choose(2, &plant, 0.5, 0.2, &s);
    assert!(c.meets_requirement, "{c:?}");
    assert!((c.natural_frequency_rad_s - 0.5).abs() < 1e-12);
}
