//! Online estimate of thrust effectiveness κ: the acceleration the vehicle shows per unit of what the
//! T200 tables and the design model promise, one factor for surge and sway together, one for heave
//! and one for yaw (roll and pitch keep 1: their restoring moment holds them). Its settings are
//! mpc.toml `[effectiveness]`; the MPC's forces go through it, and the PID's (control.toml `[pid]
//! effectiveness`). Yaw does not learn as shipped: on the plants where yaw answers harder the PID's
//! trouble is the Munk moment, not the gain, and scaling made its yaw worse (Wu 2018 coupled step
//! 13 → 19° RMS, sitl-like 1.7 → 4.1°, when all three groups scaled the PID).
//!
//! A payload, a tether, other propellers, a 3S battery or ArduSub SITL's physics change the loop gain
//! of both controllers by factors; no fixed gain set spans ×0.5 … ×3 of thrust per newton (the
//! robustness grid). With κ̂ known the chain scales the range-space part of the controllers' forces,
//! f_table = f + B⁺ (diag(κ̂)⁻¹ − I) B f (the null-space part, i.e. the thrust bias, unchanged), so
//! the vehicle answers the wrench B f as the design model says; the limits the controllers plan with
//! are the tables' × the smallest κ̂ (conservative for the others). The factors are per DOF, not
//! per thruster, because a different geometry (other moment arms) changes yaw's authority apart from
//! surge's with the same propellers.
//!
//! # Regression
//! Per control step Δt and per DOF i of a group, with ν_pred the design model's one-step prediction
//! from x̂_k under the table wrench w̄_k actually sent (through the modelled thruster lag):
//!
//! ```text
//! a_i = (ν̂_{k+1} − ν_pred)_i / Δt = (κ_g − 1) φ_i + δ_i + noise,      φ = M⁻¹ w̄_k
//! ```
//!
//! δ is everything else the model gets wrong (drag, current, buoyancy), slow next to the thrust.
//! - a and φ pass the same first-order high-pass (`highpass_s`): a slow δ drops out, the linear
//!   relation stays.
//! - The instrument is the reference's own acceleration, high-passed alike and `instrument_lag_steps`
//!   earlier: z = (ν̇_ref)~_{k−L}. Regressing on φ itself is biased in closed loop: the thrust answers
//!   the disturbances and the estimate's noise that are also in a (a current switched on made κ̂
//!   fall to 0.67 on a plant of κ = 3). The reference is exogenous: it moves the thrust (feed-forward
//!   and tracking) but knows nothing of the water or the noise. Holding a setpoint teaches nothing.
//! - Sums forget with time constant `time_constant_s`, only on steps with excitation
//!   (Σ φ̃ z above `min_excitation`): holding still keeps what was learnt.
//! - A ridge towards κ = 1 (`prior_weight`, in the units of Σ φ̃ z) keeps a weakly excited
//!   estimate near the tables: κ̂ − 1 = S_az / (S_φz + P₀), clamped to [`min`, `max`].
//!
//! Nothing here allocates; one design-model step (RK4) per call.

use nalgebra::Vector6;

use super::chatter::{Chatter, ChatterSettings, Trip};
use crate::actuation::{Allocator, Matrix6x8, Matrix8x6, ThrustLimits, Vector8};
use crate::model::{self, Environment, Integrator, State, Vehicle};

/// Longest instrument delay (steps).
pub const INSTRUMENT_LAG_MAX: usize = 16;

/// The groups: surge and sway, heave, yaw.
const GROUPS: usize = 3;
/// The DOFs regressed (surge, sway, heave, yaw) and their group.
const DOFS: [usize; 4] = [0, 1, 2, 5];
const DOF_GROUP: [usize; 4] = [0, 0, 1, 2];
/// The group scaling each wrench DOF (None: roll and pitch keep 1).
const WRENCH_GROUP: [Option<usize>; 6] = [Some(0), Some(0), Some(1), None, None, Some(2)];

/// Settings of the estimate (mpc.toml `[effectiveness]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectivenessSettings {
    pub enabled: bool,
    /// Forgetting time constant of the sums, over excited steps (s).
    pub time_constant_s: f64,
    /// Time constant of the high-pass on residual and regressor (s).
    pub highpass_s: f64,
    /// Delay of the instrument behind the regressor (control steps, 0..=16).
    pub instrument_lag_steps: usize,
    /// Ridge towards κ = 1 ((m/s²)²).
    pub prior_weight: f64,
    /// Least Σ φ̃ z of a step for it to count ((m/s²)²).
    pub min_excitation: f64,
    /// Bounds of κ̂.
    pub min: f64,
    pub max: f64,
    /// κ̂ at start and the value the ridge pulls towards (surge and sway, heave, yaw): 1 for the
    /// tables as they are, or what an earlier session or `rovctl identify` found.
    pub initial: [f64; GROUPS],
    /// Which groups learn (surge and sway, heave, yaw); one that does not keeps `initial`.
    pub learn: [bool; GROUPS],
    /// The oscillation guard on the table wrench (mpc.toml `[chatter]`): its per-DOF factor
    /// multiplies κ̂ in [`Effectiveness::per_dof`].
    pub chatter: ChatterSettings,
}

impl Default for EffectivenessSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            time_constant_s: 30.0,
            highpass_s: 1.0,
            instrument_lag_steps: 0,
            prior_weight: 0.1,
            min_excitation: 1e-4,
            min: 0.4,
            max: 16.0,
            initial: [1.0; GROUPS],
            learn: [true; GROUPS],
            chatter: ChatterSettings::default(),
        }
    }
}

/// A first-order high-pass: x − low-pass(x).
#[derive(Debug, Clone, Copy, Default)]
struct HighPass {
    low: f64,
}

impl HighPass {
    fn filter(&mut self, x: f64, beta: f64) -> f64 {
        self.low += beta * (x - self.low);
        x - self.low
    }
}

/// The estimator (one per daemon or bench run).
#[derive(Debug, Clone)]
pub struct Effectiveness {
    settings: EffectivenessSettings,
    /// Per-step fraction of a command the delivered thrust follows (the modelled lag).
    lag_alpha: f64,
    model: Vehicle,
    b: Matrix6x8,
    b_pinv: Matrix8x6,
    dt_s: f64,
    /// Last step's estimate and the table wrench sent over it.
    last: Option<(State, Vector6<f64>)>,
    /// Delivered table wrench of the lag model.
    w_delivered: Vector6<f64>,
    hp_a: [HighPass; 4],
    hp_phi: [HighPass; 4],
    /// Last step's reference body velocity, and the high-pass of its rate.
    last_nu_ref: Option<Vector6<f64>>,
    hp_z: [HighPass; 4],
    /// Ring of past filtered instruments (surge, sway, heave, yaw).
    past_z: [[f64; 4]; INSTRUMENT_LAG_MAX + 1],
    steps: usize,
    s_az: [f64; GROUPS],
    s_phiz: [f64; GROUPS],
    kappa: [f64; GROUPS],
    chatter: Chatter,
}

impl Effectiveness {
    /// `model` is the controllers' design model, `allocator` their thruster matrix B and its
    /// pseudo-inverse, `thruster_lag_s` the modelled thrust lag (s), `dt_s` the control period.
    pub fn new(
        settings: EffectivenessSettings,
        model: &Vehicle,
        allocator: &Allocator,
        thruster_lag_s: f64,
        dt_s: f64,
    ) -> Self {
        let lag_alpha = if thruster_lag_s > 0.0 {
            1.0 - (-dt_s / thruster_lag_s).exp()
        } else {
            1.0
        };
        Self {
            settings,
            lag_alpha,
            model: model.clone(),
            b: allocator.b,
            b_pinv: allocator.b_pinv,
            dt_s,
            last: None,
            w_delivered: Vector6::zeros(),
            hp_a: [HighPass::default(); 4],
            hp_phi: [HighPass::default(); 4],
            last_nu_ref: None,
            hp_z: [HighPass::default(); 4],
            past_z: [[0.0; 4]; INSTRUMENT_LAG_MAX + 1],
            steps: 0,
            s_az: [0.0; GROUPS],
            s_phiz: [0.0; GROUPS],
            kappa: settings
                .initial
                .map(|k| k.clamp(settings.min, settings.max)),
            chatter: Chatter::new(settings.chatter),
        }
    }

    /// κ̂ of surge and sway, heave, yaw.
    pub fn kappa(&self) -> [f64; GROUPS] {
        self.kappa
    }

    /// The effectiveness the chain divides each wrench DOF by: κ̂ of its group (roll and pitch 1)
    /// times the oscillation guard's factor ([`crate::control::chatter`]).
    pub fn per_dof(&self) -> Vector6<f64> {
        Vector6::from_fn(|i, _| WRENCH_GROUP[i].map_or(1.0, |g| self.kappa[g]))
            .component_mul(self.chatter.factor())
    }

    /// The oscillation guard's factor per wrench DOF (1: no back-off).
    pub fn chatter_factor(&self) -> Vector6<f64> {
        *self.chatter.factor()
    }

    /// The guard's last trip, once (for the log).
    pub fn take_chatter_trip(&mut self) -> Option<Trip> {
        self.chatter.take_trip()
    }

    /// The limits in the controllers' force units: the tables' × the smallest κ̂ (conservative for
    /// the stronger groups), never more than the tables'.
    pub fn model_limits(&self, table: &ThrustLimits) -> ThrustLimits {
        let k = self.kappa.iter().fold(1.0_f64, |m, &k| m.min(k));
        ThrustLimits {
            max_forward_n: table.max_forward_n * k,
            max_reverse_n: table.max_reverse_n * k,
        }
    }

    /// The table forces that deliver the controllers' `forces_n`: the range-space part scaled per
    /// DOF by 1/κ̂, the null-space part unchanged.
    pub fn table_forces(&self, forces_n: &Vector8) -> Vector8 {
        let tau = self.b * forces_n;
        let correction = tau.component_div(&self.per_dof()) - tau;
        forces_n + self.b_pinv * correction
    }

    /// Forgets the last step (the estimate went invalid or the controller was released); κ̂ stays.
    pub fn interrupt(&mut self) {
        self.last = None;
        self.last_nu_ref = None;
    }

    /// One control step: `x_hat` the estimate now, `nu_ref` the reference's body velocity now,
    /// `table_forces_n` what is sent to the tables until the next step. Non-finite input interrupts
    /// the regression and changes nothing else.
    pub fn update(&mut self, x_hat: &State, nu_ref: &Vector6<f64>, table_forces_n: &Vector8) {
        if !self.settings.enabled {
            return;
        }
        let tau_cmd = self.b * table_forces_n;
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(x_hat.as_slice()) || !finite(tau_cmd.as_slice()) || !finite(nu_ref.as_slice()) {
            self.interrupt();
            return;
        }
        self.chatter.observe(&tau_cmd, self.dt_s);
        if let (Some((x_last, w_bar)), Some(nu_ref_last)) = (self.last, self.last_nu_ref) {
            let a_ref = (nu_ref - nu_ref_last) / self.dt_s;
            self.regress(&x_last, &w_bar, x_hat, &a_ref);
        }
        self.last_nu_ref = Some(*nu_ref);
        let w_next = self.w_delivered + (tau_cmd - self.w_delivered) * self.lag_alpha;
        let w_bar = (self.w_delivered + w_next) * 0.5;
        self.w_delivered = w_next;
        self.last = Some((*x_hat, w_bar));
    }

    fn regress(
        &mut self,
        x_last: &State,
        w_bar: &Vector6<f64>,
        x_now: &State,
        a_ref: &Vector6<f64>,
    ) {
        let s = &self.settings;
        let dt = self.dt_s;
        let x_pred = self
            .model
            .step(x_last, w_bar, &Environment::default(), dt, Integrator::Rk4);
        let phi_all = self.model.m_inv * w_bar;
        let beta = (dt / s.highpass_s).min(1.0);
        let lag = s.instrument_lag_steps.min(INSTRUMENT_LAG_MAX);
        let ring = INSTRUMENT_LAG_MAX + 1;
        let slot = self.steps % ring;
        let mut num = [0.0; GROUPS];
        let mut den = [0.0; GROUPS];
        let (nu_now, nu_pred) = (model::nu(x_now), model::nu(&x_pred));
        for (j, &i) in DOFS.iter().enumerate() {
            let a = self.hp_a[j].filter((nu_now[i] - nu_pred[i]) / dt, beta);
            let phi = self.hp_phi[j].filter(phi_all[i], beta);
            self.past_z[slot][j] = self.hp_z[j].filter(a_ref[i], beta);
            let z = self.past_z[(self.steps + ring - lag) % ring][j];
            let g = DOF_GROUP[j];
            num[g] += a * z;
            den[g] += phi * z;
        }
        self.steps += 1;
        if self.steps <= lag {
            return;
        }
        let forget = (-dt / s.time_constant_s).exp();
        for g in 0..GROUPS {
            if !s.learn[g] {
                continue;
            }
            if den[g] > s.min_excitation {
                self.s_az[g] = forget * self.s_az[g] + num[g];
                self.s_phiz[g] = forget * self.s_phiz[g] + den[g];
            }
            // Ridge towards the prior κ₀: (κ − 1)(S_φz + P₀) = S_az + P₀ (κ₀ − 1).
            let prior = s.initial[g] - 1.0;
            let k = 1.0
                + (self.s_az[g] + s.prior_weight * prior)
                    / (self.s_phiz[g].max(0.0) + s.prior_weight);
            if k.is_finite() {
                self.kappa[g] = k.clamp(s.min, s.max);
            }
        }
    }
}
