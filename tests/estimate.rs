//! Physics tests of the state estimator: hydrostatic depth, dead reckoning against the analytic track
//! of a vehicle at constant body velocity and yaw rate, convergence to LOCAL_POSITION_NED, noise
//! reduction against an independent steady-state Riccati solution, yaw on the circle, timeouts and
//! refusal of non-finite input. All noise is seeded: every run sees the same numbers.

use std::f64::consts::PI;

use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use rovctl::estimate::{
    Estimate, Estimator, EstimatorSettings, HorizontalFrame, Measurement, Rejected, Sensor,
};
use rovctl::model::wrap_pi;

const P0_PA: f64 = 101_325.0;
const RHO_SEA: f64 = 1025.0;
const G: f64 = 9.80665;

/// The filter is told its sensors' noise (the tests compare with Kalman theory for that noise); the
/// adaptive depth noise has its own test.
fn settings() -> EstimatorSettings {
    EstimatorSettings {
        pressure_noise_adaptive: false,
        surface_pressure_pa: Some(P0_PA),
        water_density_kg_m3: RHO_SEA,
        gravity_m_s2: G,
        ..Default::default()
    }
}

/// Seeded Gaussian noise.
struct Noise {
    rng: StdRng,
    unit: Normal<f64>,
}

impl Noise {
    fn new(seed: u64) -> Self {
        Self {
            rng: StdRng::seed_from_u64(seed),
            unit: Normal::new(0.0, 1.0).unwrap(),
        }
    }
    fn sample(&mut self, std: f64) -> f64 {
        std * self.unit.sample(&mut self.rng)
    }
}

/// A level vehicle at constant body velocity (u, v) and constant yaw rate r from ψ₀ at the origin.
/// NED velocity R_z(ψ)[u v]ᵀ integrates in closed form:
/// x = [u (sin ψ − sin ψ₀) + v (cos ψ − cos ψ₀)]/r, y = [−u (cos ψ − cos ψ₀) + v (sin ψ − sin ψ₀)]/r.
#[derive(Clone, Copy)]
struct Turn {
    u: f64,
    v: f64,
    r: f64,
    psi0: f64,
    z: f64,
}

impl Turn {
    fn psi(&self, t: f64) -> f64 {
        self.psi0 + self.r * t
    }
    fn pos(&self, t: f64) -> [f64; 2] {
        let (p, p0) = (self.psi(t), self.psi0);
        if self.r == 0.0 {
            let (s, c) = p0.sin_cos();
            return [(self.u * c - self.v * s) * t, (self.u * s + self.v * c) * t];
        }
        [
            (self.u * (p.sin() - p0.sin()) + self.v * (p.cos() - p0.cos())) / self.r,
            (-self.u * (p.cos() - p0.cos()) + self.v * (p.sin() - p0.sin())) / self.r,
        ]
    }
    fn vel_ned(&self, t: f64) -> [f64; 3] {
        let (s, c) = self.psi(t).sin_cos();
        [self.u * c - self.v * s, self.u * s + self.v * c, 0.0]
    }
}

/// Drives an estimator with a scenario: sources at their own rates, in time order.
struct Run {
    est: Estimator,
    noise: Noise,
    /// Sample periods (s); `None` = source absent.
    attitude_dt: Option<f64>,
    depth_dt: Option<f64>,
    dvl_dt: Option<f64>,
    lpos_dt: Option<f64>,
    /// LOCAL_POSITION_NED starts at this time (s).
    lpos_from_s: f64,
    attitude_std: f64,
    rate_std: f64,
    pressure_std: f64,
    dvl_std: f64,
    dvl_scale: f64,
    lpos_std: f64,
    lpos_vel_std: f64,
}

impl Run {
    fn new(s: EstimatorSettings, seed: u64) -> Self {
        Self {
            est: Estimator::new(s),
            noise: Noise::new(seed),
            attitude_dt: Some(0.05),
            depth_dt: Some(0.1),
            dvl_dt: None,
            lpos_dt: None,
            lpos_from_s: 0.0,
            attitude_std: 0.0,
            rate_std: 0.0,
            pressure_std: 0.0,
            dvl_std: 0.0,
            dvl_scale: 1.0,
            lpos_std: 0.0,
            lpos_vel_std: 0.0,
        }
    }

    /// Measurements of `truth` due in the tick ending at tick `k` (period 0.05 s × k), fused in order.
    /// Steps through `ticks` with sources silent since `silent_from_s`; at each tick not within 1 µs
    /// of the `timeout_s` instant, `check(estimate, still within the timeout, t)`.
    fn fall_silent(
        &mut self,
        truth: &Turn,
        ticks: std::ops::RangeInclusive<u64>,
        silent_from_s: f64,
        timeout_s: f64,
        check: impl Fn(&Estimate, bool, f64),
    ) {
        for k in ticks {
            self.step(truth, k);
            let t = k as f64 * 0.05;
            let silent_s = t - silent_from_s;
            if (silent_s - timeout_s).abs() > 1e-6 {
                check(&self.est.estimate(t), silent_s < timeout_s, t);
            }
        }
    }

    fn step(&mut self, truth: &Turn, k: u64) {
        let tick = 0.05;
        let t = k as f64 * tick;
        // Each period is a whole number of ticks.
        let due = |dt: Option<f64>| dt.is_some_and(|d| k % ((d / tick).round() as u64).max(1) == 0);
        let rho = self.est.settings().water_density_kg_m3;
        if due(self.attitude_dt) {
            let n = [
                self.noise.sample(self.attitude_std),
                self.noise.sample(self.attitude_std),
                self.noise.sample(self.attitude_std),
            ];
            let m = Measurement::Attitude {
                t_s: t,
                rpy_rad: [n[0], n[1], wrap_pi(truth.psi(t) + n[2])],
                pqr_rad_s: [
                    self.noise.sample(self.rate_std),
                    self.noise.sample(self.rate_std),
                    truth.r + self.noise.sample(self.rate_std),
                ],
            };
            self.est.update(&m).unwrap();
        }
        if due(self.depth_dt) {
            let m = Measurement::Depth {
                t_s: t,
                pressure_pa: P0_PA + rho * G * truth.z + self.noise.sample(self.pressure_std),
            };
            self.est.update(&m).unwrap();
        }
        if let (true, Some(dt)) = (due(self.dvl_dt), self.dvl_dt) {
            if t > 0.0 {
                let s = self.dvl_scale;
                let m = Measurement::DvlDelta {
                    t_s: t,
                    dt_s: dt,
                    delta_body_m: [
                        (s * truth.u + self.noise.sample(self.dvl_std)) * dt,
                        (s * truth.v + self.noise.sample(self.dvl_std)) * dt,
                        self.noise.sample(self.dvl_std) * dt,
                    ],
                    confidence: 90,
                };
                self.est.update(&m).unwrap();
            }
        }
        if due(self.lpos_dt) && t >= self.lpos_from_s {
            let p = truth.pos(t);
            let v = truth.vel_ned(t);
            let m = Measurement::LocalPosition {
                t_s: t,
                pos_ned_m: [
                    p[0] + self.noise.sample(self.lpos_std),
                    p[1] + self.noise.sample(self.lpos_std),
                    truth.z,
                ],
                vel_ned_m_s: [
                    v[0] + self.noise.sample(self.lpos_vel_std),
                    v[1] + self.noise.sample(self.lpos_vel_std),
                    v[2] + self.noise.sample(self.lpos_vel_std),
                ],
            };
            self.est.update(&m).unwrap();
        }
        self.est.predict_to(t);
    }
}

fn level_still(z: f64) -> Turn {
    Turn {
        u: 0.0,
        v: 0.0,
        r: 0.0,
        psi0: 0.0,
        z,
    }
}

fn assert_finite(e: &Estimate) {
    assert!(
        e.x.iter().all(|v| v.is_finite()),
        "state not finite: {}",
        e.x
    );
    assert!(
        e.variance.iter().all(|v| v.is_finite() && *v >= 0.0),
        "variance: {}",
        e.variance
    );
}

#[test]
fn depth_from_pressure_is_hydrostatic() {
    // p = p₀ + ρ g z: 2.5 m of sea water adds 1025 · 9.80665 · 2.5 = 25 129.54 Pa.
    for rho in [RHO_SEA, 997.0] {
        let s = EstimatorSettings {
            water_density_kg_m3: rho,
            ..settings()
        };
        let mut est = Estimator::new(s);
        for k in 0..=40 {
            let t = k as f64 * 0.05;
            est.update(&Measurement::Attitude {
                t_s: t,
                rpy_rad: [0.0; 3],
                pqr_rad_s: [0.0; 3],
            })
            .unwrap();
            est.update(&Measurement::Depth {
                t_s: t,
                pressure_pa: P0_PA + 25_129.540_625,
            })
            .unwrap();
        }
        let e = est.estimate(2.0);
        let z_expected = 25_129.540_625 / (rho * G);
        assert!(
            (e.eta()[2] - z_expected).abs() < 1e-3,
            "rho {rho}: z {} vs {z_expected}",
            e.eta()[2]
        );
        assert!(e.valid.depth());
        assert_eq!(e.surface_pressure_pa, Some(P0_PA));
    }
    // The sea-water case is 2.5 m; fresh water reads deeper by 1025/997.
    assert!((25_129.540_625 / (RHO_SEA * G) - 2.5).abs() < 1e-9);
}

#[test]
fn surface_pressure_is_calibrated_at_start() {
    let s = EstimatorSettings {
        surface_pressure_pa: None,
        surface_calibration_samples: 20,
        ..settings()
    };
    let p_surface = 100_800.0;
    let std_pa = 20.0;
    let mut est = Estimator::new(s);
    let mut noise = Noise::new(7);
    let mut t = 0.0;
    let feed = |est: &mut Estimator, pressure_pa: f64, t: f64| {
        est.update(&Measurement::Attitude {
            t_s: t,
            rpy_rad: [0.0; 3],
            pqr_rad_s: [0.0; 3],
        })
        .unwrap();
        est.update(&Measurement::Depth {
            t_s: t,
            pressure_pa,
        })
    };
    for _ in 0..19 {
        feed(&mut est, p_surface + noise.sample(std_pa), t).unwrap();
        assert!(
            !est.estimate(t).valid.depth(),
            "depth valid before p0 is known"
        );
        t += 0.1;
    }
    feed(&mut est, p_surface + noise.sample(std_pa), t).unwrap();
    let p0 = est
        .estimate(t)
        .surface_pressure_pa
        .expect("calibrated after 20 samples");
    // Mean of 20 samples: standard error 20/√20 ≈ 4.5 Pa; allow 4 standard errors.
    assert!(
        (p0 - p_surface).abs() < 4.0 * std_pa / 20f64.sqrt(),
        "p0 {p0}"
    );
    // Dive at 0.3 m/s to 3 m and hold: depth follows p = p₀ + ρ g z.
    let t_dive = t;
    for _ in 0..150 {
        t += 0.1;
        let z = (0.3 * (t - t_dive)).min(3.0);
        feed(&mut est, p_surface + RHO_SEA * G * z, t).unwrap();
    }
    let e = est.estimate(t);
    assert!(e.valid.depth());
    assert!((e.eta()[2] - 3.0).abs() < 0.01, "z {}", e.eta()[2]);

    // Starting already submerged (1.3 bar) is refused, counted, and depth never becomes valid.
    let mut est = Estimator::new(EstimatorSettings {
        surface_pressure_pa: None,
        surface_calibration_samples: 5,
        ..settings()
    });
    let mut last = Ok(());
    for k in 0..5 {
        last = feed(&mut est, 130_000.0, k as f64 * 0.1);
    }
    assert!(
        matches!(last, Err(Rejected::SurfacePressureImplausible { .. })),
        "{last:?}"
    );
    assert_eq!(est.rejections().surface_pressure_implausible, 1);
    let e = est.estimate(0.4);
    assert!(!e.valid.depth());
    assert_eq!(e.surface_pressure_pa, None);
}

#[test]
fn dead_reckoning_reproduces_the_ned_track() {
    // 60 s at u = 0.5, v = 0.1 m/s turning at 0.1 rad/s from ψ₀ = 2.0 rad (crosses ±π at t ≈ 11 s):
    // 30.6 m along an arc. DVL at 5 Hz with 1 cm/s noise, attitude at 20 Hz with 0.3° noise.
    let truth = Turn {
        u: 0.5,
        v: 0.1,
        r: 0.1,
        psi0: 2.0,
        z: 1.0,
    };
    // The filter is told its sensors' noise.
    let s = EstimatorSettings {
        attitude_std_rad: 0.005,
        rate_std_rad_s: 0.01,
        pressure_std_pa: 30.0,
        dvl_velocity_std_m_s: 0.01,
        ..settings()
    };
    let mut run = Run::new(s, 11);
    run.dvl_dt = Some(0.2);
    run.attitude_std = 0.005;
    run.rate_std = 0.01;
    run.pressure_std = 30.0;
    run.dvl_std = 0.01;
    // The dead-reckoning origin is where the first DVL sample arrives (t = 0.2 s).
    let origin = truth.pos(0.2);
    let mut worst = 0.0f64;
    for k in 0..=1200 {
        run.step(&truth, k);
        let t = k as f64 * 0.05;
        if t >= 0.2 {
            let e = run.est.estimate(t);
            let p = truth.pos(t);
            let err = ((e.eta()[0] - (p[0] - origin[0])).powi(2)
                + (e.eta()[1] - (p[1] - origin[1])).powi(2))
            .sqrt();
            worst = worst.max(err);
        }
    }
    let e = run.est.estimate(60.0);
    assert_finite(&e);
    assert_eq!(e.horizontal_frame, HorizontalFrame::DeadReckoning);
    assert!(e.valid.horizontal_position() && e.valid.nu[0] && e.valid.nu[1]);
    // Velocity noise 1 cm/s per 0.2 s sample integrates to ≈ 0.01·√(0.2·60) ≈ 3.5 cm; heading noise
    // averaged over many samples adds less. Stated bound: 0.25 m, under 1 % of the 30 m travelled.
    assert!(worst < 0.25, "worst dead-reckoning error {worst} m");
    // Velocities and yaw within 4 reported σ, and σ no worse than one sample of each sensor.
    let std = e.std_dev();
    let nu_err = e.nu() - nalgebra::Vector6::new(0.5, 0.1, 0.0, 0.0, 0.0, 0.1);
    for i in [0, 1, 5] {
        assert!(
            nu_err[i].abs() < 4.0 * std[i],
            "ν[{i}] error {} σ {}",
            nu_err[i],
            std[i]
        );
    }
    assert!(
        std[0] <= 0.01 && std[1] <= 0.01 && std[5] <= 0.01,
        "σ {std}"
    );
    let psi_err = wrap_pi(e.eta()[5] - truth.psi(60.0));
    assert!(
        psi_err.abs() < 4.0 * std[11] && std[11] <= 0.005,
        "ψ error {psi_err} σ {}",
        std[11]
    );
    // The reported uncertainty covers the error (≤ 3σ) and is not absurdly loose (σ < 1 m).
    let p = truth.pos(60.0);
    let err_x = (e.eta()[0] - (p[0] - origin[0])).abs();
    assert!(
        err_x < 3.0 * std[6] + 0.01 && std[6] < 1.0,
        "err {err_x} σ {}",
        std[6]
    );
}

#[test]
fn local_position_bounds_the_drift_of_a_biased_dvl() {
    // A DVL reading 5 % fast dead reckons 5 % of the distance wrong: 3 m after 60 m.
    let truth = Turn {
        u: 0.5,
        v: 0.0,
        r: 0.02,
        psi0: -1.0,
        z: 2.0,
    };
    let run_for = |lpos: bool| {
        let mut run = Run::new(settings(), 5);
        run.dvl_dt = Some(0.2);
        run.dvl_scale = 1.05;
        run.dvl_std = 0.01;
        if lpos {
            run.lpos_dt = Some(0.5);
            run.lpos_from_s = 10.0;
            run.lpos_std = 0.2;
            run.lpos_vel_std = 0.05;
        }
        for k in 0..=2400 {
            run.step(&truth, k);
        }
        run.est.estimate(120.0)
    };
    let p = truth.pos(120.0);
    let dr = run_for(false);
    let o = truth.pos(0.2);
    let dr_err =
        ((dr.eta()[0] - (p[0] - o[0])).powi(2) + (dr.eta()[1] - (p[1] - o[1])).powi(2)).sqrt();
    assert!(
        dr_err > 2.0,
        "biased DVL alone should drift, error {dr_err}"
    );

    let fused = run_for(true);
    assert_eq!(fused.horizontal_frame, HorizontalFrame::LocalPosition);
    assert_eq!(
        fused.xy_resets, 2,
        "anchored by the first DVL, then re-anchored by the first fix"
    );
    let err = ((fused.eta()[0] - p[0]).powi(2) + (fused.eta()[1] - p[1]).powi(2)).sqrt();
    // 0.2 m fixes at 2 Hz: the position error stays at the level of one fix or below.
    assert!(err < 0.3, "fused error {err} m");
}

#[test]
fn local_position_velocity_is_rotated_into_the_body_frame() {
    // Heading 1 rad, moving forward at 0.4 m/s: NED velocity 0.4 [cos 1, sin 1, 0]; no DVL. The
    // estimator must recover u = 0.4, v = 0 in the body frame (a rotation error of the size of ψ
    // would read u = 0.22, |v| = 0.34), and converge onto the position.
    let truth = Turn {
        u: 0.4,
        v: 0.0,
        r: 0.0,
        psi0: 1.0,
        z: 1.5,
    };
    let s = EstimatorSettings {
        local_position_std_m: 0.1,
        local_velocity_std_m_s: 0.01,
        ..settings()
    };
    let mut run = Run::new(s, 3);
    run.lpos_dt = Some(0.2);
    run.lpos_std = 0.1;
    run.lpos_vel_std = 0.01;
    run.attitude_std = 0.005;
    for k in 0..=400 {
        run.step(&truth, k);
    }
    let e = run.est.estimate(20.0);
    let std = e.std_dev();
    // One fix's worth of velocity noise, at most: the filter must not claim more than it knows.
    assert!(
        std[0] < 0.011 && std[1] < 0.011,
        "σ_u {} σ_v {}",
        std[0],
        std[1]
    );
    assert!(
        (e.nu()[0] - 0.4).abs() < 4.0 * std[0] && e.nu()[1].abs() < 4.0 * std[1],
        "nu {}",
        e.nu()
    );
    let p = truth.pos(20.0);
    assert!(
        (e.eta()[0] - p[0]).abs() < 4.0 * std[6] && (e.eta()[1] - p[1]).abs() < 4.0 * std[7],
        "eta {} vs {p:?}",
        e.eta()
    );
    assert!(std[6] < 0.1, "σ_x {} not below one fix's 0.1 m", std[6]);
    assert!(e.valid.horizontal_position() && e.valid.nu[0]);
}

/// Steady state of the 2-state constant-velocity Kalman filter [z, ż] with white acceleration of
/// density q, position fixes every T with noise variance r, written out by hand (independent of
/// the estimator's matrices): the discrete Riccati recursion gives the posterior variance P₁₁ and
/// the gain K = [k₁, k₂].
fn riccati_steady_state(q: f64, t: f64, r: f64) -> (f64, f64, f64) {
    let (mut p11, mut p12, mut p22) = (1.0, 0.0, 1.0);
    let (mut k1, mut k2) = (0.0, 0.0);
    for _ in 0..100_000 {
        // Prediction: Φ = [[1, T], [0, 1]], Q = q [[T³/3, T²/2], [T²/2, T]].
        let m11 = p11 + 2.0 * t * p12 + t * t * p22 + q * t * t * t / 3.0;
        let m12 = p12 + t * p22 + q * t * t / 2.0;
        let m22 = p22 + q * t;
        // Update with H = [1, 0].
        let s = m11 + r;
        k1 = m11 / s;
        k2 = m12 / s;
        p11 = (1.0 - k1) * m11;
        p12 = (1.0 - k1) * m12;
        p22 = m22 - k2 * m12;
    }
    (p11, k1, k2)
}

/// Variance of the posterior position error of that filter when the truth does not move: the error
/// obeys e⁺ = A e + K v with A = (I − K H) Φ = [[1 − k₁, (1 − k₁) T], [−k₂, 1 − k₂ T]], so its
/// covariance solves the Lyapunov equation Σ = A Σ Aᵀ + r K Kᵀ (iterated to convergence).
fn still_truth_error_variance(k1: f64, k2: f64, t: f64, r: f64) -> f64 {
    let a = [[1.0 - k1, (1.0 - k1) * t], [-k2, 1.0 - k2 * t]];
    let k = [k1, k2];
    let mut sigma = [[0.0; 2]; 2];
    for _ in 0..100_000 {
        let mut next = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                let mut v = r * k[i] * k[j];
                for m in 0..2 {
                    for n in 0..2 {
                        v += a[i][m] * sigma[m][n] * a[j][n];
                    }
                }
                next[i][j] = v;
            }
        }
        sigma = next;
    }
    sigma[0][0]
}

/// 600 s still and level at 2 m with `std_pa` of pressure noise at 10 Hz: the run, and the variance of
/// the depth estimate right after each depth fix (every second tick) past the first 10 s.
fn still_at_two_metres(s: EstimatorSettings, std_pa: f64, seed: u64) -> (Run, f64) {
    let mut run = Run::new(s, seed);
    run.pressure_std = std_pa;
    let truth = level_still(2.0);
    let (mut sum_sq, mut n) = (0.0, 0u32);
    for k in 0..=12_000u64 {
        run.step(&truth, k);
        if k % 2 == 0 && k > 200 {
            let e = run.est.estimate(k as f64 * 0.05);
            sum_sq += (e.eta()[2] - 2.0).powi(2);
            n += 1;
        }
    }
    (run, sum_sq / f64::from(n))
}

#[test]
fn depth_noise_is_reduced_as_kalman_theory_predicts() {
    // Still at 2 m, pressure noise 150 Pa (≈ 1.5 cm of depth) at 10 Hz for 600 s, level.
    let std_pa = 150.0;
    let s = EstimatorSettings {
        pressure_std_pa: std_pa,
        ..settings()
    };
    let q = s.linear_accel_noise_m_s2.powi(2);
    let r = (std_pa / (RHO_SEA * G)).powi(2);
    let (run, var_est) = still_at_two_metres(s, std_pa, 42);
    let (p11, k1, k2) = riccati_steady_state(q, 0.1, r);
    let var_theory = still_truth_error_variance(k1, k2, 0.1, r);
    // The estimate is less noisy than a single fix, by the amount theory predicts.
    assert!(var_est < 0.8 * r, "estimate {var_est} vs measurement {r}");
    // Errors are correlated over a few samples, so 6000 samples give a few % sampling error.
    let ratio = var_est / var_theory;
    assert!(
        (0.85..1.15).contains(&ratio),
        "empirical/theory = {ratio} ({var_est} vs {var_theory})"
    );
    // The filter's own covariance is the Riccati solution (it also allows for accelerations the
    // still truth never makes, hence P₁₁ ≥ the still-truth error variance).
    let reported = run.est.estimate(600.0).variance[8];
    assert!(
        (reported / p11 - 1.0).abs() < 0.02,
        "reported {reported} vs Riccati {p11}"
    );
    assert!(var_theory <= p11);
}

#[test]
fn adaptive_depth_noise_finds_the_sensor_and_matches_kalman_theory_for_it() {
    // As above, but the filter is not told: its floor is 20 Pa (a Bar30) and the sensor has 150 Pa.
    let std_pa = 150.0;
    let s = EstimatorSettings {
        pressure_noise_adaptive: true,
        pressure_std_pa: 20.0,
        ..settings()
    };
    let q = s.linear_accel_noise_m_s2.powi(2);
    let r = (std_pa / (RHO_SEA * G)).powi(2);
    let (run, var_est) = still_at_two_metres(s, std_pa, 43);
    let measured = run.est.pressure_std_pa();
    // 64 second differences: σ̂ scatters by about 1/√(2·64/…) ≈ 10-15 %.
    assert!(
        (measured / std_pa - 1.0).abs() < 0.25,
        "measured {measured} Pa for {std_pa} Pa"
    );
    let (_, k1, k2) = riccati_steady_state(q, 0.1, r);
    let var_theory = still_truth_error_variance(k1, k2, 0.1, r);
    // The measured σ̂ wanders, so the gains do: a looser band than the told-noise test's.
    let ratio = var_est / var_theory;
    assert!(
        (0.8..1.25).contains(&ratio),
        "empirical/theory = {ratio} ({var_est} vs {var_theory})"
    );
}

#[test]
fn yaw_crossing_pi_does_not_jump() {
    // Spinning in place at 0.5 rad/s from ψ = 3.0: ATTITUDE yaw wraps from +π to −π after 0.28 s.
    let truth = Turn {
        u: 0.0,
        v: 0.0,
        r: 0.5,
        psi0: 3.0,
        z: 1.0,
    };
    let mut run = Run::new(settings(), 9);
    run.dvl_dt = Some(0.2);
    run.attitude_std = 0.005;
    run.rate_std = 0.01;
    let mut prev: Option<f64> = None;
    for k in 0..=400u64 {
        run.step(&truth, k);
        let t = k as f64 * 0.05;
        let e = run.est.estimate(t);
        let psi = e.eta()[5];
        assert!(psi > -PI && psi <= PI, "ψ {psi} outside (−π, π]");
        if k >= 10 {
            assert!(
                wrap_pi(psi - truth.psi(t)).abs() < 0.02,
                "t {t}: ψ {psi} vs {}",
                wrap_pi(truth.psi(t))
            );
            // Successive estimates 50 ms apart differ by r·dt = 0.025 rad on the circle, never 2π.
            let step = wrap_pi(psi - prev.unwrap());
            assert!((step - 0.025).abs() < 0.01, "t {t}: step {step}");
            // Spinning in place: the position must not move either.
            assert!(
                e.eta()[0].abs() < 0.05 && e.eta()[1].abs() < 0.05,
                "xy {} {}",
                e.eta()[0],
                e.eta()[1]
            );
        }
        prev = Some(psi);
    }
}

#[test]
fn dvl_lever_arm_is_compensated() {
    // The DVL sits 0.25 m forward and 0.1 m below the origin. Spinning in place at r = 0.4 rad/s it
    // sees ω × r = (0, 0, 0.4) × (0.25, 0, 0.1) = (0, 0.1, 0) m/s although the vehicle is not moving.
    let lever = [0.25, 0.0, 0.1];
    let s = EstimatorSettings {
        dvl_lever_arm_m: lever,
        ..settings()
    };
    let mut est = Estimator::new(s);
    for k in 0..=200u64 {
        let t = k as f64 * 0.05;
        est.update(&Measurement::Attitude {
            t_s: t,
            rpy_rad: [0.0, 0.0, wrap_pi(0.4 * t)],
            pqr_rad_s: [0.0, 0.0, 0.4],
        })
        .unwrap();
        if k % 4 == 0 && k > 0 {
            est.update(&Measurement::DvlDelta {
                t_s: t,
                dt_s: 0.2,
                delta_body_m: [0.0, 0.1 * 0.2, 0.0],
                confidence: 100,
            })
            .unwrap();
        }
    }
    let e = est.estimate(10.0);
    assert!(e.nu().fixed_rows::<3>(0).norm() < 0.005, "v {}", e.nu());
    assert!(
        e.eta()[0].abs() < 0.02 && e.eta()[1].abs() < 0.02,
        "moved to {} {}",
        e.eta()[0],
        e.eta()[1]
    );
}

#[test]
fn silent_sources_invalidate_their_dofs_and_ages_report_it() {
    let s = settings();
    let mut run = Run::new(s.clone(), 1);
    run.dvl_dt = Some(0.2);
    run.lpos_dt = Some(0.2);
    let truth = level_still(1.0);
    for k in 0..=100 {
        run.step(&truth, k); // to t = 5 s
    }
    let e = run.est.estimate(5.0);
    assert_eq!(e.valid.eta, [true; 6]);
    assert_eq!(e.valid.nu, [true; 6]);
    assert_eq!(e.age_s.dvl, Some(0.0));

    // DVL and LOCAL_POSITION_NED fall silent at 5 s; attitude and depth go on.
    run.dvl_dt = None;
    run.lpos_dt = None;
    // To t = 7 s: x, y (dead reckoned through the gap) stay valid exactly as long as the DVL timeout.
    run.fall_silent(&truth, 101..=140, 5.0, s.dvl_timeout_s, |e, within, t| {
        assert_eq!(e.valid.horizontal_position(), within, "t = {t}");
        assert_eq!(e.valid.nu[0], within, "t = {t}");
    });
    let e = run.est.estimate(7.0);
    assert_eq!(
        e.valid.eta,
        [false, false, true, true, true, true],
        "depth and attitude only"
    );
    assert_eq!(
        e.valid.nu,
        [false, false, true, true, true, true],
        "w from the depth rate"
    );
    assert!((e.age_s.dvl.unwrap() - 2.0).abs() < 1e-9);
    assert!((e.age_s.local_position.unwrap() - 2.0).abs() < 1e-9);
    assert!(!e.fresh.dvl && e.fresh.attitude && e.fresh.depth);

    // Attitude falls silent too: after its 0.5 s timeout only z remains.
    run.attitude_dt = None;
    run.fall_silent(
        &truth,
        141..=160,
        7.0,
        s.attitude_timeout_s,
        |e, within, t| {
            assert_eq!(e.valid.attitude(), within, "t = {t}");
            assert!(e.valid.depth());
        },
    ); // to t = 8 s
    let e = run.est.estimate(8.0);
    assert_eq!(e.valid.eta, [false, false, true, false, false, false]);
    assert_eq!(e.valid.nu, [false; 6]);
    assert!((e.age_s.attitude.unwrap() - 1.0).abs() < 1e-9);

    // And depth: nothing valid. `estimate` looks ahead without changing the estimator.
    let e = run.est.estimate(8.0 + s.depth_timeout_s + 0.01);
    assert_eq!(e.valid.eta, [false; 6]);
    assert!(run.est.estimate(8.0).valid.depth());
    assert_finite(&e);
}

#[test]
fn non_finite_and_out_of_order_measurements_are_refused_and_change_nothing() {
    let mut run = Run::new(settings(), 2);
    run.dvl_dt = Some(0.2);
    let truth = level_still(1.0);
    for k in 0..=40 {
        run.step(&truth, k); // to t = 2 s
    }
    let before = run.est.estimate(2.0);
    let bad = [
        Measurement::Attitude {
            t_s: 2.0,
            rpy_rad: [0.0, f64::NAN, 0.0],
            pqr_rad_s: [0.0; 3],
        },
        Measurement::Attitude {
            t_s: 2.0,
            rpy_rad: [0.0; 3],
            pqr_rad_s: [f64::INFINITY, 0.0, 0.0],
        },
        Measurement::Depth {
            t_s: 2.0,
            pressure_pa: f64::NAN,
        },
        Measurement::Depth {
            t_s: f64::NAN,
            pressure_pa: P0_PA,
        },
        Measurement::LocalPosition {
            t_s: 2.0,
            pos_ned_m: [0.0, f64::NEG_INFINITY, 0.0],
            vel_ned_m_s: [0.0; 3],
        },
        Measurement::DvlDelta {
            t_s: 2.0,
            dt_s: 0.2,
            delta_body_m: [f64::NAN, 0.0, 0.0],
            confidence: 90,
        },
        Measurement::DvlDelta {
            t_s: 2.0,
            dt_s: f64::NAN,
            delta_body_m: [0.0; 3],
            confidence: 90,
        },
        Measurement::Altitude {
            t_s: 2.0,
            altitude_m: f64::NAN,
        },
    ];
    for m in &bad {
        assert!(
            matches!(run.est.update(m), Err(Rejected::NonFinite { .. })),
            "{m:?} accepted"
        );
    }
    assert_eq!(run.est.rejections().non_finite, bad.len() as u64);
    // Out of range and out of order.
    let r = run.est.update(&Measurement::Depth {
        t_s: 2.0,
        pressure_pa: -5.0,
    });
    assert!(
        matches!(
            r,
            Err(Rejected::OutOfRange {
                sensor: Sensor::Depth,
                field: "pressure_pa",
                ..
            })
        ),
        "{r:?}"
    );
    let r = run.est.update(&Measurement::Attitude {
        t_s: 1.0,
        rpy_rad: [0.0; 3],
        pqr_rad_s: [0.0; 3],
    });
    assert!(
        matches!(
            r,
            Err(Rejected::OutOfOrder {
                sensor: Sensor::Attitude,
                ..
            })
        ),
        "{r:?}"
    );
    let r = run.est.update(&Measurement::DvlDelta {
        t_s: 2.0,
        dt_s: 0.2,
        delta_body_m: [0.0; 3],
        confidence: 10,
    });
    assert!(
        matches!(r, Err(Rejected::LowConfidence { confidence: 10, .. })),
        "{r:?}"
    );

    let after = run.est.estimate(2.0);
    assert_eq!(before, after, "a refused measurement changed the estimate");
    assert_finite(&after);
    assert_eq!(run.est.resets(), 0);
    assert_eq!(run.est.rejections().total(), bad.len() as u64 + 3);
    // Non-finite times in predict/estimate do nothing either.
    run.est.predict_to(f64::NAN);
    assert_finite(&run.est.estimate(f64::INFINITY));
}

#[test]
fn a_late_sample_is_fused_at_filter_time_but_a_stale_one_is_refused() {
    let mut est = Estimator::new(settings());
    est.update(&Measurement::Attitude {
        t_s: 1.0,
        rpy_rad: [0.0; 3],
        pqr_rad_s: [0.0; 3],
    })
    .unwrap();
    est.predict_to(1.05);
    // Depth stamped 20 ms before the filter time: fused.
    est.update(&Measurement::Depth {
        t_s: 1.03,
        pressure_pa: P0_PA + RHO_SEA * G,
    })
    .unwrap();
    assert!((est.estimate(1.05).eta()[2] - 1.0).abs() < 0.01);
    assert!((est.estimate(1.05).age_s.depth.unwrap() - 0.02).abs() < 1e-9);
    // A depth sample 0.6 s behind (timeout 0.5 s) is stale.
    est.predict_to(2.0);
    let r = est.update(&Measurement::Depth {
        t_s: 1.4,
        pressure_pa: P0_PA,
    });
    assert!(
        matches!(
            r,
            Err(Rejected::Stale {
                sensor: Sensor::Depth,
                ..
            })
        ),
        "{r:?}"
    );
}

/// Straight run at 0.4 m/s, heading 0.5 rad, DVL at 5 Hz, LOCAL_POSITION_NED at 2 Hz for 10 s.
fn straight_run(s: EstimatorSettings) -> (Run, Turn) {
    let truth = Turn {
        u: 0.4,
        v: 0.0,
        r: 0.0,
        psi0: 0.5,
        z: 2.0,
    };
    let mut run = Run::new(s, 21);
    run.dvl_dt = Some(0.2);
    run.dvl_std = 0.01;
    run.lpos_dt = Some(0.5);
    run.lpos_std = 0.05;
    run.lpos_vel_std = 0.02;
    for k in 0..=200 {
        run.step(&truth, k); // to t = 10 s
    }
    (run, truth)
}

#[test]
fn outliers_are_refused_and_change_nothing() {
    let (mut run, _) = straight_run(settings());
    let t = 10.0;
    let before = run.est.estimate(t);
    // A DVL spike to 1.9 m/s (5 m/s² would be needed to get there in 0.2 s): refused.
    let r = run.est.update(&Measurement::DvlDelta {
        t_s: t,
        dt_s: 0.2,
        delta_body_m: [1.9 * 0.2, 0.0, 0.0],
        confidence: 95,
    });
    assert!(
        matches!(r, Err(Rejected::Outlier { sensor: Sensor::Dvl, distance, gate }) if distance > gate),
        "{r:?}"
    );
    // A depth glitch of +10 m: refused.
    let r = run.est.update(&Measurement::Depth {
        t_s: t,
        pressure_pa: P0_PA + RHO_SEA * G * 12.0,
    });
    assert!(
        matches!(
            r,
            Err(Rejected::Outlier {
                sensor: Sensor::Depth,
                ..
            })
        ),
        "{r:?}"
    );
    assert_eq!(
        run.est.estimate(t),
        before,
        "an outlier changed the estimate"
    );
    assert_eq!(run.est.rejections().outlier, 2);
}

#[test]
fn a_persistent_jump_of_local_position_reanchors_the_frame() {
    // ArduSub's EKF moves its origin: from 10.5 s every fix is 20 m north of before. Fixes are refused
    // as outliers until either `outlier_reinit_count` of them came in a row or the source has had
    // no accepted fix for its timeout; then x, y re-anchor in the new frame.
    for (timeout_s, expect_refused) in [(1.0, 2), (5.0, 4)] {
        let s = EstimatorSettings {
            local_position_timeout_s: timeout_s,
            ..settings()
        };
        assert_eq!(s.outlier_reinit_count, 5);
        let (mut run, truth) = straight_run(s);
        let resets_before = run.est.estimate(10.0).xy_resets;
        run.lpos_dt = None;
        let shift = 20.0;
        let mut refused = 0;
        for k in 201..=300u64 {
            run.step(&truth, k);
            let t = k as f64 * 0.05;
            if k % 10 == 0 {
                let p = truth.pos(t);
                let r = run.est.update(&Measurement::LocalPosition {
                    t_s: t,
                    pos_ned_m: [p[0] + shift, p[1], truth.z],
                    vel_ned_m_s: truth.vel_ned(t),
                });
                if let Err(e) = r {
                    assert!(matches!(e, Rejected::Outlier { .. }), "{e}");
                    refused += 1;
                }
            }
        }
        // With a 1 s timeout the fixes at 10.5 and 11.0 s are refused and the one at 11.5 s finds
        // the source stale; with 5 s the fifth outlier in a row (12.5 s) re-anchors.
        assert_eq!(refused, expect_refused, "timeout {timeout_s}");
        let e = run.est.estimate(15.0);
        assert_eq!(e.xy_resets, resets_before + 1);
        let p = truth.pos(15.0);
        assert!(
            (e.eta()[0] - (p[0] + shift)).abs() < 0.1,
            "x {} vs {}",
            e.eta()[0],
            p[0] + shift
        );
        assert!((e.eta()[1] - p[1]).abs() < 0.1);
        // The velocity never saw the jump.
        assert!((e.nu()[0] - 0.4).abs() < 0.03, "u {}", e.nu()[0]);
        assert!(e.valid.horizontal_position());
    }
}
