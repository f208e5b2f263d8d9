//! The disturbance observer: the body wrench the model does not explain.
//!
//! ```text
//! ν_pred = ν part of  step([ν̄_{k−1}; η̂_{k−1}], τ_delivered + d̂, Δt)   the model's one-step prediction
//! e      = ν̂_k − ν_pred
//! d̂     ← sat(d̂ + ℓ ∘ M e / Δt)                                       per DOF, |d̂_i| ≤ max_i
//! ν̄_k    = ν_pred + l_v ∘ e                                           the observer's own velocity
//! ```
//!
//! Whatever acts on the vehicle beyond the model — a current's drag, a tether, a buoyancy error, thrust
//! per newton or damping unlike the file's — shows up as the gap between the velocity measured and the
//! velocity the model predicted from the last estimate under the wrench the thrusters delivered. The
//! MPC carries d̂ in its prediction (offset-free MPC); the PID subtracts it from its output, which makes
//! the plant look like its model within the observer's bandwidth (the classic disturbance-observer
//! loop: on a plant whose thrust per newton is κ times the model's the fixed point is
//! d̂ = ((κ − 1) τ + d) / κ and the thrust delivered is the nominal loop's).
//!
//! With l_v = 1 (the MPC's) the prediction starts from the measured velocity and d̂ is a first-order
//! filter of ≈ ℓ/Δt rad/s; but then the velocity noise enters differenced, (n_k − n_{k−1}) M/Δt, and
//! feeds the thrusters. With l_v < 1 the observer runs its own velocity ν̄ (an α-β filter on
//! [ν, d]): per DOF the error dynamics have λ² − (2 − l_v − ℓ) λ + (1 − l_v) = 0, a double pole
//! at p for l_v = 1 − p², ℓ = (1 − p)² ([`ObserverSettings::double_pole`]), and the noise reaches d̂
//! low-passed twice instead of differenced.
//!
//! Margins: on a plant κ× stronger than the model the observer's correction is κ× too bold; ℓκ
//! must stay well below 1 with the thrusters' lag and a period of delay in the loop, so the
//! bandwidth bounds the strongest plant the observer tolerates.

use nalgebra::Vector6;

use crate::model::{self, Environment, Integrator, State, Vehicle};

/// Settings of a disturbance observer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverSettings {
    pub enabled: bool,
    /// Per-DOF gain ℓ ∈ [0, 1] of d̂ ← d̂ + ℓ ∘ M (ν_meas − ν_pred) / Δt; ℓ = 1 is dead-beat,
    /// smaller values average the velocity noise over ≈ Δt/ℓ seconds, 0 leaves the DOF out.
    pub gain: Vector6<f64>,
    /// Bound |d̂_i| ≤ max (N, N m): the estimate can never ask for more than this.
    pub max_wrench: Vector6<f64>,
    /// Per-DOF velocity correction l_v ∈ (0, 1]: 1 predicts each step from the measured velocity
    /// (the MPC's), smaller values from the observer's own, filtered one.
    pub velocity_gain: Vector6<f64>,
}

impl ObserverSettings {
    /// Gains (ℓ, l_v) per DOF that put both poles of the observer's error at p = e^{−ω Δt}: a
    /// critically damped estimate of bandwidth ω (rad/s; 0 leaves the DOF out).
    pub fn double_pole(
        bandwidth_rad_s: &Vector6<f64>,
        dt_s: f64,
        max_wrench: Vector6<f64>,
    ) -> Self {
        let p = bandwidth_rad_s.map(|w| (-w * dt_s).exp());
        Self {
            enabled: bandwidth_rad_s.iter().any(|w| *w > 0.0),
            gain: p.map(|p| (1.0 - p) * (1.0 - p)),
            max_wrench,
            velocity_gain: p.zip_map(
                bandwidth_rad_s,
                |p, w| if w > 0.0 { 1.0 - p * p } else { 1.0 },
            ),
        }
    }
}

impl Default for ObserverSettings {
    /// A one-step observer of gain 0.1 in every DOF (the MPC's shipped one, `MpcSettings::default`,
    /// takes yaw's slower: config/mpc.toml `[observer]`).
    fn default() -> Self {
        Self {
            enabled: true,
            gain: Vector6::from_element(0.1),
            max_wrench: Vector6::new(60.0, 60.0, 60.0, 10.0, 10.0, 10.0),
            velocity_gain: Vector6::from_element(1.0),
        }
    }
}

/// The estimate d̂ and how it is updated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceObserver {
    settings: ObserverSettings,
    d_hat: Vector6<f64>,
    /// The observer's own velocity ν̄ after the last update (`None`: start from the measurement).
    nu_bar: Option<Vector6<f64>>,
}

impl DisturbanceObserver {
    pub fn new(settings: ObserverSettings) -> Self {
        Self {
            settings,
            d_hat: Vector6::zeros(),
            nu_bar: None,
        }
    }

    pub fn settings(&self) -> &ObserverSettings {
        &self.settings
    }

    /// New gains (e.g. for another period); the estimate is kept.
    pub fn set_settings(&mut self, settings: ObserverSettings) {
        self.settings = settings;
    }

    /// The present estimate d̂ (N, N m); zero when the observer is off.
    pub fn estimate(&self) -> &Vector6<f64> {
        &self.d_hat
    }

    /// The environment the model predicts with: no current (it is part of d̂), d̂ as external wrench.
    pub fn environment(&self) -> Environment {
        Environment {
            nu_c: Vector6::zeros(),
            tau_ext: self.d_hat,
        }
    }

    pub fn reset(&mut self) {
        self.d_hat = Vector6::zeros();
        self.nu_bar = None;
    }

    /// The steps are no longer consecutive: keep d̂, restart the velocity from the next measurement.
    pub fn restart(&mut self) {
        self.nu_bar = None;
    }

    /// One update from the estimate `prev` of the last cycle to `x_hat` of this one, `tau_n` being
    /// the wrench the thrusters delivered in between (N, N m) and `dt_s` the time between the two.
    /// Returns whether a bound clipped the estimate. A non-finite result resets that DOF to zero.
    pub fn update(
        &mut self,
        vehicle: &Vehicle,
        prev: &State,
        x_hat: &State,
        tau_n: &Vector6<f64>,
        dt_s: f64,
        integrator: Integrator,
    ) -> bool {
        if !self.settings.enabled {
            self.d_hat = Vector6::zeros();
            return false;
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return false;
        }
        let mut start = *prev;
        if let Some(nu_bar) = &self.nu_bar {
            start.fixed_rows_mut::<6>(0).copy_from(nu_bar);
        }
        let pred = vehicle.step(&start, tau_n, &self.environment(), dt_s, integrator);
        let nu_meas = model::nu(x_hat);
        let nu_pred = model::nu(&pred);
        let e = nu_meas - nu_pred;
        let innovation = vehicle.m * e / dt_s;
        let l_v = &self.settings.velocity_gain;
        // l_v = 1 takes the measurement as it is (the MPC's observer, bit for bit).
        self.nu_bar = Some(Vector6::from_fn(|i, _| {
            if l_v[i] >= 1.0 {
                nu_meas[i]
            } else {
                nu_pred[i] + l_v[i] * e[i]
            }
        }))
        .filter(|v| v.iter().all(|x| x.is_finite()));
        let mut saturated = false;
        for i in 0..6 {
            let d = self.d_hat[i] + self.settings.gain[i] * innovation[i];
            let bound = self.settings.max_wrench[i];
            let clipped = d.clamp(-bound, bound);
            saturated |= clipped != d;
            self.d_hat[i] = if clipped.is_finite() { clipped } else { 0.0 };
        }
        saturated
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle() -> Vehicle {
        crate::config::vehicle::load_vehicle(None).expect("the shipped vehicle")
    }

    /// A constant external wrench acting on the model's own plant is found, to the newton, at the rate
    /// the gain sets: after n cycles (1 − ℓ)ⁿ of it is left.
    #[test]
    fn finds_a_constant_wrench_at_the_rate_the_gain_sets() {
        let v = vehicle();
        let d_true = Vector6::new(17.0, -8.0, 4.0, 0.0, 0.0, 1.5);
        let gain = 0.1;
        let mut obs = DisturbanceObserver::new(ObserverSettings {
            enabled: true,
            gain: Vector6::from_element(gain),
            max_wrench: Vector6::from_element(100.0),
            velocity_gain: Vector6::from_element(1.0),
        });
        let dt = 0.05;
        let plant_env = Environment {
            nu_c: Vector6::zeros(),
            tau_ext: d_true,
        };
        // The thrusters cancel the restoring wrench so the plant stays near level.
        let mut x = model::state(&Vector6::zeros(), &Vector6::zeros());
        let n = 30;
        for _ in 0..n {
            let tau = v.g(&model::eta(&x));
            let next = v.step(&x, &tau, &plant_env, dt, Integrator::Rk4);
            obs.update(&v, &x, &next, &tau, dt, Integrator::Rk4);
            x = next;
        }
        let left = (1.0_f64 - gain).powi(n);
        for i in [0, 1, 2, 5] {
            let expected = d_true[i] * (1.0 - left);
            assert!(
                (obs.estimate()[i] - expected).abs() < 0.03 * d_true[i].abs(),
                "DOF {i}: {} against {expected}",
                obs.estimate()[i]
            );
        }
    }

    /// The bound holds and a zero gain leaves a DOF out.
    #[test]
    fn bound_and_zero_gain() {
        let v = vehicle();
        let mut gain = Vector6::from_element(1.0);
        gain[1] = 0.0;
        let mut obs = DisturbanceObserver::new(ObserverSettings {
            enabled: true,
            gain,
            max_wrench: Vector6::from_element(5.0),
            velocity_gain: Vector6::from_element(1.0),
        });
        let x0 = model::state(&Vector6::zeros(), &Vector6::zeros());
        // The vehicle moved 1 m/s in surge and sway in one cycle with no thrust: a huge disturbance.
        let x1 = model::state(
            &Vector6::new(1.0, 1.0, 0.0, 0.0, 0.0, 0.0),
            &Vector6::zeros(),
        );
        let tau = v.g(&Vector6::zeros());
        assert!(obs.update(&v, &x0, &x1, &tau, 0.05, Integrator::Rk4));
        assert_eq!(obs.estimate()[0], 5.0);
        assert_eq!(obs.estimate()[1], 0.0);
    }

    /// The double pole: a vehicle held at rest by a 10 N heave pull the model does not know (the
    /// thrusters said to give g(η) − pull) is found along the α-β filter's own error recursion,
    /// ε⁺ = [(1 − l_v) a, (1 − l_v) b; −ℓ a m/Δt, 1 − ℓ b m/Δt] ε from ε₀ = [0, pull], with a = e^{−(d/m)Δt} and
    /// b = (1 − a)/d the exact one-step response of heave's linear damping d on its mass m (the vehicle's
    /// quadratic damping removed, so that the recursion is exact); and white
    /// velocity noise reaches the estimate far weaker than through the one-step observer of the same
    /// first-order bandwidth.
    #[test]
    fn the_double_pole_tracks_critically_and_filters_the_noise() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut params = vehicle().params.clone();
        params.d_quad = Vector6::zeros();
        let v = Vehicle::new(params).expect("set A without quadratic damping");
        let dt = 0.05;
        let w = 3.0;
        let mut bw = Vector6::zeros();
        bw[2] = w;
        let settings = ObserverSettings::double_pole(&bw, dt, Vector6::from_element(100.0));
        let p = (-w * dt).exp();
        assert!((settings.velocity_gain[2] - (1.0 - p * p)).abs() < 1e-12);
        assert!((settings.gain[2] - (1.0 - p) * (1.0 - p)).abs() < 1e-12);
        assert_eq!(settings.gain[0], 0.0);
        let pull = 10.0;
        let rest = model::state(
            &Vector6::zeros(),
            &Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 0.0),
        );
        let mut tau = v.g(&model::eta(&rest));
        tau[2] -= pull;
        let (m, d) = (v.m[(2, 2)], v.params.d_lin[2]);
        let a = (-(d / m) * dt).exp();
        let b = (1.0 - a) / d;
        let (l_v, l) = (settings.velocity_gain[2], settings.gain[2]);
        let mut eps = [0.0, pull];
        let mut obs = DisturbanceObserver::new(settings);
        for k in 1..=(4.0 / dt) as usize {
            obs.update(&v, &rest, &rest, &tau, dt, Integrator::Rk4);
            let pred = a * eps[0] + b * eps[1];
            eps = [(1.0 - l_v) * pred, eps[1] - l * m / dt * pred];
            let expected = pull - eps[1];
            let got = obs.estimate()[2];
            assert!(
                (got - expected).abs() < 0.01 * pull,
                "step {k}: {got} N against {expected} N"
            );
        }
        assert!((obs.estimate()[2] - pull).abs() < 0.01 * pull);
        // Noise: at rest, σ 1 cm/s on the measured heave velocity.
        let noise_rms = |settings: ObserverSettings| {
            let mut rng = rand::rngs::StdRng::seed_from_u64(7);
            let n = Normal::new(0.0, 0.01).unwrap();
            let mut obs = DisturbanceObserver::new(settings);
            let level = model::state(&Vector6::zeros(), &Vector6::zeros());
            let mut prev = level;
            let mut sum = 0.0;
            let steps = 4000;
            for _ in 0..steps {
                let mut meas = level;
                meas[2] = n.sample(&mut rng);
                obs.update(
                    &v,
                    &prev,
                    &meas,
                    &v.g(&Vector6::zeros()),
                    dt,
                    Integrator::Rk4,
                );
                prev = meas;
                sum += obs.estimate()[2].powi(2);
            }
            (sum / steps as f64).sqrt()
        };
        let one_step = ObserverSettings {
            gain: Vector6::from_element(1.0 - (-w * dt).exp()),
            ..ObserverSettings::default()
        };
        let (double, single) = (noise_rms(settings), noise_rms(one_step));
        assert!(double < 0.3 * single, "{double} N vs {single} N");
    }
}
