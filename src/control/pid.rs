//! The PID bank: six loops on the pose error (the design note's section 10, done properly).
//!
//! ```text
//! e   = [ R(η)ᵀ (p_ref − p) ; φ_ref − φ ; θ_ref − θ ; wrap(ψ_ref − ψ) ]     body frame
//! ė*  = ν_ref' − ν                                                          measured velocity
//! τ   = K_p e + τ_I + K_d ė* + [g(η)] + [D(ν_ref') ν_ref']                  then |τ_i| ≤ τ_max,i
//! ```
//!
//! - The position error is rotated from NED into the body frame before it becomes a force: a north error
//!   seen by a vehicle facing east is a push to port (−y), not a surge.
//! - The derivative acts on the measured body velocity ν (against the reference's velocity ν_ref', rotated
//!   into the vehicle's own body frame), never on a differentiated error: no derivative kick on a setpoint
//!   change and no amplified position noise.
//! - Integral action: the translational integrator is stored as a force in NED (what a current or a tether
//!   is) and rotated into the body each cycle, so it stays right while the vehicle yaws; the rotational one
//!   in the body. Anti-windup is *conditional integration* driven by the allocation: a DOF whose demand
//!   the thrusters could not deliver (τ_i − (B f)_i beyond a small tolerance, with the allocation reporting
//!   saturation, or the per-DOF output limit active) stops integrating in the direction that would deepen
//!   the deficit; it keeps integrating the other way, so it unwinds as soon as the error changes sign.
//!   A per-DOF clamp on the integral term is a second, independent bound.
//! - Where the observer runs (surge, sway, heave as shipped) it is itself integral action; the shipped
//!   surge and sway have no integrator (`integral_pole_fraction` 0): beside the observer it learnt the
//!   first excursion of a current switched on and then pushed the vehicle back past the setpoint.
//! - The integrators learn what the model does not know at rest (buoyancy, a current, a tether), not the
//!   tracking lag of a move: while a DOF's reference moves they integrate only `integral_while_moving`
//!   of their error (0 by default). On a plant that answers harder than the model the lag of a 0.3 m/s
//!   ramp otherwise winds the integrator up and the step overshoots (26 % in depth on ArduSub SITL). The
//!   translational integral is kept in NED, so a current's force learnt before a leg still pushes against
//!   it along the leg.
//! - Optional feed-forward of the restoring wrench g(η) (buoyancy and righting moments), of the damping
//!   at the reference velocity D(ν_ref')ν_ref' (so a moving reference needs no position lag to push water)
//!   and of the inertia M a_ref at the reference's acceleration (nor to accelerate the vehicle).
//! - A disturbance observer ([`DisturbanceObserver`]) estimates the wrench the model does not explain and
//!   the output subtracts it: within its bandwidth the plant answers like the model (a current, a tether,
//!   a thrust per newton or damping unlike the vehicle file's). An identification run suspends it
//!   ([`Pid::suspend_observer`]): a fit of thrust against motion on a loop that hides the plant is biased.
//! - The north and east parts of the position error pass a first-order low-pass
//!   (`position_error_filter_hz`, about four times the translational loops' frequency) before K_p and
//!   the integrator see them: a position fix's white noise otherwise reaches the thrusters at every sample.
//!
//! Use per cycle: [`Pid::output`] (τ_des from the estimate and the reference), allocate it, then
//! [`Pid::advance`] with the allocation (integrator update). No allocation on the heap in either.
//! The rotational loops use Euler-angle errors, valid near level where this vehicle lives (it is passively
//! stable in roll and pitch and the reference holds it level).

use nalgebra::{Matrix3, Vector3, Vector6};

use super::disturbance::{DisturbanceObserver, ObserverSettings};
use super::gains::{dof_plants, pole_placement, GainError, PidGains, PolePlacement};
use super::robust::{self, RobustSpec};
use super::{ControlOutput, RefPoint};
use crate::actuation::Allocation;
use crate::model::{self, kinetics, Integrator, State, Vehicle};

/// How the integrators avoid winding up when the thrusters saturate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AntiWindup {
    /// Conditional integration driven by the allocation's saturation (see the module doc).
    Conditional,
    /// Integrate regardless (only the integral clamp bounds it): to demonstrate windup, not to fly.
    None,
}

/// Everything a PID bank needs besides the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidSettings {
    pub gains: PidGains,
    /// Per-DOF output limit |τ_i| ≤ τ_max,i (N, N m).
    pub output_limit: Vector6<f64>,
    /// Per-DOF clamp on the integral term |τ_I,i| (N, N m).
    pub integral_limit: Vector6<f64>,
    /// Feed forward g(η) of the controller's vehicle model.
    pub restoring_feedforward: bool,
    /// Feed forward D(ν_ref)ν_ref of the controller's vehicle model.
    pub damping_feedforward: bool,
    /// Feed forward the rotational part of C(ν)ν (rigid body and added mass, at the measured ν): the
    /// Munk moment (Z_ẇ − X_u̇) u w that pitches a moving Heavy, so low attitude gains suffice.
    pub coriolis_feedforward: bool,
    /// Feed forward M a_ref, the model's inertia times the reference's acceleration (a move starts and
    /// stops without waiting for a position error to push it).
    pub inertia_feedforward: bool,
    pub anti_windup: AntiWindup,
    /// Fraction of the error integrated in a DOF whose reference is moving, in [0, 1] (1: always).
    pub integral_while_moving: f64,
    /// Bounds on the reference acceleration fed forward (m/s², rad/s²): the reference's own limits
    /// never reach them, a streamed setpoint's velocity step would otherwise be an impulse.
    pub feedforward_accel_limit_m_s2: f64,
    pub feedforward_yaw_accel_limit_rad_s2: f64,
    /// Corner of the first-order low-pass on the horizontal position error (Hz; 0: none). The
    /// proportional and integral terms see it; depth and the angles are taken as measured.
    pub position_error_filter_hz: f64,
    /// Corner of the first-order low-pass on the surge, sway and heave velocity the derivative term
    /// sees (Hz; 0: none). The reference's velocity and the angular rates are taken as they are.
    pub velocity_filter_hz: f64,
    /// The PID's forces go through the chain's online thrust-effectiveness estimate
    /// ([`crate::control::effectiveness`], configured in mpc.toml `[effectiveness]`), as the MPC's
    /// do: the allocation works in the model's newtons and the tables are asked for κ̂⁻¹ of them.
    pub effectiveness: bool,
    /// The disturbance observer whose estimate the output subtracts.
    pub observer: PidObserver,
}

/// The PID's disturbance observer ([`DisturbanceObserver`]) as configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidObserver {
    /// Bandwidth per DOF (rad/s; 0 leaves the DOF out, all 0: off): a double pole
    /// ([`ObserverSettings::double_pole`]).
    pub bandwidth_rad_s: Vector6<f64>,
    /// Bound on the estimate per DOF (N, N m).
    pub max_wrench: Vector6<f64>,
    /// First-order lag of the thrust the thrusters deliver behind the allocation's (s; 0: none),
    /// for the wrench the observer's prediction acts with.
    pub thruster_lag_s: f64,
}

impl PidObserver {
    /// No observer.
    pub fn off() -> Self {
        Self {
            bandwidth_rad_s: Vector6::zeros(),
            max_wrench: Vector6::zeros(),
            thruster_lag_s: 0.0,
        }
    }

    pub fn is_on(&self) -> bool {
        self.bandwidth_rad_s.iter().any(|w| *w > 0.0)
    }

    /// The observer's gains for a control period of `dt_s`.
    fn settings(&self, dt_s: f64) -> ObserverSettings {
        ObserverSettings::double_pole(&self.bandwidth_rad_s, dt_s, self.max_wrench)
    }
}

/// A reference speed below this (m/s, rad/s) is at rest for the integrators.
const REFERENCE_AT_REST: f64 = 1e-6;

/// What [`Pid::output`] computed, kept for [`Pid::advance`].
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    /// Body-frame pose error e.
    error: Vector6<f64>,
    /// τ before the output limit.
    tau_raw: Vector6<f64>,
    /// R(η) body → NED at the estimate.
    r_nb: Matrix3<f64>,
    /// Per DOF, the fraction of the error to integrate (1 at rest, `integral_while_moving` moving).
    integrate: Vector6<f64>,
    /// The estimate the output was computed from (the observer's next update starts from it).
    x_hat: State,
}

/// The last cycle as the observer needs it: where the vehicle was and what acted on it since.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LastStep {
    x_hat: State,
    /// Mean wrench the thrusters delivered over the period (N, N m).
    acting_n: Vector6<f64>,
    dt_s: f64,
}

/// Six PID loops on the body-frame pose error.
#[derive(Debug, Clone)]
pub struct Pid {
    settings: PidSettings,
    vehicle: Vehicle,
    /// Translational integral term as a force in NED (N).
    integral_ned_n: Vector3<f64>,
    /// Rotational integral term in the body (N m).
    integral_rot_nm: Vector3<f64>,
    pending: Option<Pending>,
    /// R(η) at the last estimate, to report the integral term in the body.
    last_r_nb: Matrix3<f64>,
    observer: DisturbanceObserver,
    /// The control period [`Pid::advance`] last reported (s), which the observer's gains are for;
    /// `None` before the first.
    period_s: Option<f64>,
    /// The wrench the thrusters deliver now, behind the allocation's by the lag (`None`: unknown).
    delivered_n: Option<Vector6<f64>>,
    last_step: Option<LastStep>,
    /// The reference's NED velocity and yaw rate last cycle (for its acceleration).
    last_reference: Option<(Vector3<f64>, f64)>,
    /// The observer switched off for the present run ([`Pid::suspend_observer`]).
    observer_suspended: bool,
    /// The low-passed NED position error (m), `None` until the first cycle with a known period.
    error_ned_filtered: Option<Vector3<f64>>,
    /// The low-passed body translational velocity (m/s), `None` until the first cycle with a known
    /// period.
    velocity_filtered: Option<Vector3<f64>>,
}

/// Pole a = e^{−2π f Δt} of the discrete first-order low-pass y ← a y + (1 − a) x with corner `f_hz`
/// sampled every `dt_s`.
fn low_pass_pole(f_hz: f64, dt_s: f64) -> f64 {
    (-2.0 * std::f64::consts::PI * f_hz * dt_s).exp()
}

/// Body-frame pose error [R(η)ᵀ(p_ref − p); φ_ref − φ; θ_ref − θ; ψ_ref − ψ], angles on the circle.
pub fn pose_error_body(eta: &Vector6<f64>, eta_ref: &Vector6<f64>) -> Vector6<f64> {
    let r_nb = model::rotation_zyx(eta[3], eta[4], eta[5]);
    let dp_ned = eta_ref.fixed_rows::<3>(0) - eta.fixed_rows::<3>(0);
    let dp_body = r_nb.transpose() * dp_ned;
    Vector6::new(
        dp_body.x,
        dp_body.y,
        dp_body.z,
        model::wrap_pi(eta_ref[3] - eta[3]),
        model::wrap_pi(eta_ref[4] - eta[4]),
        model::wrap_pi(eta_ref[5] - eta[5]),
    )
}

/// The reference's velocity expressed in the vehicle's own body frame: linear part R(η)ᵀ R(η_ref) v_ref,
/// angular part T(φ, θ)⁻¹ T(φ_ref, θ_ref) ω_ref (the same Euler-angle rates seen from the vehicle).
pub fn reference_velocity_body(eta: &Vector6<f64>, reference: &RefPoint) -> Vector6<f64> {
    let e = &reference.eta;
    let r_nb = model::rotation_zyx(eta[3], eta[4], eta[5]);
    let v = r_nb.transpose() * reference.velocity_ned();
    let euler_rates = model::t_zyx(e[3], e[4]) * reference.nu.fixed_rows::<3>(3);
    let (sphi, cphi) = eta[3].sin_cos();
    let (sth, cth) = eta[4].sin_cos();
    // T⁻¹(φ, θ): body rates from Euler rates (the inverse of T_zyx, Fossen 2011 ch. 2).
    let t_inv = Matrix3::new(
        1.0,
        0.0,
        -sth,
        0.0,
        cphi,
        cth * sphi,
        0.0,
        -sphi,
        cth * cphi,
    );
    let w = t_inv * euler_rates;
    Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

impl Pid {
    /// A PID bank for `vehicle` (its model supplies the feed-forward terms) with zeroed integrators.
    pub fn new(vehicle: &Vehicle, settings: PidSettings) -> Self {
        Self {
            settings,
            vehicle: vehicle.clone(),
            integral_ned_n: Vector3::zeros(),
            integral_rot_nm: Vector3::zeros(),
            pending: None,
            last_r_nb: Matrix3::identity(),
            // Gains follow the first period advance() reports; nothing is updated before it.
            observer: DisturbanceObserver::new(PidObserver::off().settings(1.0)),
            period_s: None,
            delivered_n: None,
            last_step: None,
            last_reference: None,
            observer_suspended: false,
            error_ned_filtered: None,
            velocity_filtered: None,
        }
    }

    pub fn settings(&self) -> &PidSettings {
        &self.settings
    }

    /// Zero the integrators (e.g. when control engages).
    pub fn reset(&mut self) {
        self.integral_ned_n = Vector3::zeros();
        self.integral_rot_nm = Vector3::zeros();
        self.pending = None;
        self.observer.reset();
        self.skip();
    }

    /// Another controller drove the thrusters this cycle (or nothing did): the observer forgets the
    /// last step and what the thrusters deliver, and keeps its estimate.
    pub fn skip(&mut self) {
        self.error_ned_filtered = None;
        self.velocity_filtered = None;
        self.last_reference = None;
        self.delivered_n = None;
        self.last_step = None;
        self.observer.restart();
    }

    /// Fly without the disturbance observer (`true`) or with it as configured (`false`). An
    /// identification run fits thrust against motion, and the observer's feedback (the sensors' noise
    /// fed into the thrust, the plant made to answer like the model) biases that fit. Either way the
    /// estimate restarts from zero.
    pub fn suspend_observer(&mut self, suspended: bool) {
        if suspended != self.observer_suspended {
            self.observer_suspended = suspended;
            self.observer.reset();
            self.skip();
        }
    }

    /// Whether the observer is suspended ([`Pid::suspend_observer`]).
    pub fn observer_suspended(&self) -> bool {
        self.observer_suspended
    }

    /// Whether the output subtracts an observer's estimate (configured and not suspended).
    pub fn observer_active(&self) -> bool {
        self.settings.observer.is_on() && !self.observer_suspended
    }

    /// The disturbance observer's estimate d̂ (N, N m), subtracted from the output.
    pub fn disturbance(&self) -> &Vector6<f64> {
        self.observer.estimate()
    }

    /// The integral term as a body wrench at the last estimate (N, N m).
    pub fn integral_wrench(&self) -> Vector6<f64> {
        self.integral_body(&self.last_r_nb)
    }

    /// τ_des for the estimate `x_hat` and the reference point `reference`, within the output limits.
    /// A non-finite input gives a zero wrench (neutral thrust) and no integrator update.
    pub fn output(&mut self, x_hat: &State, reference: &RefPoint) -> ControlOutput {
        if !(x_hat.iter().all(|v| v.is_finite())
            && reference.eta.iter().all(|v| v.is_finite())
            && reference.nu.iter().all(|v| v.is_finite()))
        {
            self.pending = None;
            self.skip();
            return ControlOutput {
                tau: Vector6::zeros(),
                forces_n: None,
            };
        }
        if let Some(last) = self.last_step.take().filter(|_| !self.observer_suspended) {
            self.observer.update(
                &self.vehicle,
                &last.x_hat,
                x_hat,
                &last.acting_n,
                last.dt_s,
                Integrator::Rk4,
            );
        }
        let nu = model::nu(x_hat);
        let eta = model::eta(x_hat);
        let r_nb = model::rotation_zyx(eta[3], eta[4], eta[5]);
        let mut error = pose_error_body(&eta, &reference.eta);
        if let Some(e) = self.filtered_position_error(&eta, &reference.eta, &r_nb) {
            error.fixed_rows_mut::<3>(0).copy_from(&e);
        }
        let nu_d = self.filtered_velocity(&nu);
        let g = &self.settings.gains;
        let nu_ref = reference_velocity_body(&eta, reference);
        let mut tau = g.kp.component_mul(&error) + g.kd.component_mul(&(nu_ref - nu_d));
        tau += self.integral_body(&r_nb);
        if self.settings.restoring_feedforward {
            tau += self.vehicle.g(&eta);
        }
        if self.settings.coriolis_feedforward {
            let c = kinetics::coriolis_wrench(&self.vehicle.m_rb, &nu)
                + kinetics::coriolis_wrench(&self.vehicle.m_a, &nu);
            for i in 3..6 {
                tau[i] += c[i];
            }
        }
        if self.settings.damping_feedforward {
            tau += self.damping(&nu_ref);
        }
        let a_ref = self.reference_acceleration(reference, &r_nb);
        if self.settings.inertia_feedforward {
            tau += self.vehicle.m * a_ref;
        }
        if !self.observer_suspended {
            tau -= self.observer.estimate();
        }
        let limit = &self.settings.output_limit;
        let tau_out = tau.zip_map(limit, |t, l| t.clamp(-l, l));
        self.last_r_nb = r_nb;
        let moving_scale = self.settings.integral_while_moving;
        let integrate = nu_ref.map(|v| {
            if v.abs() > REFERENCE_AT_REST {
                moving_scale
            } else {
                1.0
            }
        });
        self.pending = Some(Pending {
            error,
            tau_raw: tau,
            r_nb,
            integrate,
            x_hat: *x_hat,
        });
        ControlOutput {
            tau: tau_out,
            forces_n: None,
        }
    }

    /// Integrator update after the last [`Pid::output`] went through the allocation `allocation`
    /// (conditional integration on what the thrusters could not deliver). `dt_s` is the cycle time.
    pub fn advance(&mut self, allocation: &Allocation, dt_s: f64) {
        let Some(p) = self.pending.take() else {
            return;
        };
        if !(dt_s.is_finite() && dt_s > 0.0) {
            self.skip();
            return;
        }
        self.remember_step(&p.x_hat, &allocation.achieved_wrench, dt_s);
        let limit = &self.settings.output_limit;
        // What was asked and not delivered, per DOF: the output limit plus the thrusters' saturation.
        let deficit = p.tau_raw - allocation.achieved_wrench;
        let mut increment = self
            .settings
            .gains
            .ki
            .component_mul(&p.error)
            .component_mul(&p.integrate)
            * dt_s;
        if self.settings.anti_windup == AntiWindup::Conditional {
            for i in 0..6 {
                let clamped = p.tau_raw[i].abs() > limit[i];
                let short = deficit[i].abs() > 1e-4 * limit[i].max(1.0);
                let saturated = short && (allocation.saturated || clamped);
                if saturated && increment[i] * deficit[i] > 0.0 {
                    increment[i] = 0.0;
                }
            }
        }
        let il = &self.settings.integral_limit;
        let f_body = p.r_nb.transpose() * self.integral_ned_n + increment.fixed_rows::<3>(0);
        let f_body = f_body.zip_map(&il.fixed_rows::<3>(0), |f, l| f.clamp(-l, l));
        self.integral_ned_n = p.r_nb * f_body;
        let m = self.integral_rot_nm + increment.fixed_rows::<3>(3);
        self.integral_rot_nm = m.zip_map(&il.fixed_rows::<3>(3), |v, l| v.clamp(-l, l));
    }

    /// The reference's acceleration seen from the vehicle's body, [R(η)ᵀ a_ned; 0; 0; ṙ], by
    /// differencing its NED velocity and yaw rate over the period; each part bounded (a stream's
    /// velocity steps would otherwise be impulses).
    fn reference_acceleration(
        &mut self,
        reference: &RefPoint,
        r_nb: &Matrix3<f64>,
    ) -> Vector6<f64> {
        let v_ned = reference.velocity_ned();
        let r = reference.nu[5];
        let out = match (self.last_reference, self.period_s) {
            (Some((v0, r0)), Some(dt)) => {
                let mut a = (v_ned - v0) / dt;
                let (a_max, r_dot_max) = (
                    self.settings.feedforward_accel_limit_m_s2,
                    self.settings.feedforward_yaw_accel_limit_rad_s2,
                );
                let n = a.norm();
                if n > a_max {
                    a *= a_max / n;
                }
                let a_body = r_nb.transpose() * a;
                let r_dot = ((r - r0) / dt).clamp(-r_dot_max, r_dot_max);
                Vector6::new(a_body.x, a_body.y, a_body.z, 0.0, 0.0, r_dot)
            }
            _ => Vector6::zeros(),
        };
        self.last_reference = Some((v_ned, r));
        out
    }

    /// The position error p_ref − p with its north and east parts low-passed
    /// (`position_error_filter_hz`), in the body frame; `None` when the filter is off or the period is
    /// not known yet (the raw error is used). The error is filtered, not the position, so a moving
    /// reference is followed without the filter's lag behind the vehicle's own motion; depth is left
    /// out (its loop is the one whose phase matters at 2× mass, and its sensor noise is small).
    fn filtered_position_error(
        &mut self,
        eta: &Vector6<f64>,
        eta_ref: &Vector6<f64>,
        r_nb: &Matrix3<f64>,
    ) -> Option<Vector3<f64>> {
        let f_hz = self.settings.position_error_filter_hz;
        let dt = self.period_s?;
        if f_hz <= 0.0 {
            return None;
        }
        let raw = eta_ref.fixed_rows::<3>(0) - eta.fixed_rows::<3>(0);
        let a = low_pass_pole(f_hz, dt);
        let mut e = match self.error_ned_filtered {
            Some(prev) => a * prev + (1.0 - a) * raw,
            None => raw,
        };
        e.z = raw.z;
        self.error_ned_filtered = Some(e);
        Some(r_nb.transpose() * e)
    }

    /// The measured velocity with surge, sway and heave low-passed (`velocity_filter_hz`), for the
    /// derivative term: K_d multiplies the velocity's noise at every sample, and a damped loop at rest
    /// needs a K_d the quadratic drag does not share. The filter sits above the translational loops
    /// (the shipped 0.9 Hz is 5.7 rad/s against their 1-1.4 rad/s: 10-14° of phase there) and below the
    /// sample rate's noise.
    fn filtered_velocity(&mut self, nu: &Vector6<f64>) -> Vector6<f64> {
        let f_hz = self.settings.velocity_filter_hz;
        let Some(dt) = self.period_s.filter(|_| f_hz > 0.0) else {
            return *nu;
        };
        let raw = nu.fixed_rows::<3>(0).into_owned();
        let a = low_pass_pole(f_hz, dt);
        let v = match self.velocity_filtered {
            Some(prev) => a * prev + (1.0 - a) * raw,
            None => raw,
        };
        self.velocity_filtered = Some(v);
        let mut out = *nu;
        out.fixed_rows_mut::<3>(0).copy_from(&v);
        out
    }

    /// What the observer's next update needs: this cycle's estimate and the mean wrench the thrusters
    /// deliver over the period when they are asked for `achieved_n` (the lag's mean, as the MPC's).
    fn remember_step(&mut self, x_hat: &State, achieved_n: &Vector6<f64>, dt_s: f64) {
        if !achieved_n.iter().all(|v| v.is_finite()) {
            self.skip();
            return;
        }
        if !self.period_s.is_some_and(|p| (dt_s - p).abs() <= 1e-9) {
            self.observer
                .set_settings(self.settings.observer.settings(dt_s));
            self.period_s = Some(dt_s);
        }
        let lag_s = self.settings.observer.thruster_lag_s;
        let (acting_n, next_n) = match self.delivered_n {
            Some(w) if lag_s > 0.0 => {
                // w → w_next = a w + (1 − a) cmd over the period; its mean there is β w + (1 − β) cmd.
                let a = (-dt_s / lag_s).exp();
                let beta = lag_s / dt_s * (1.0 - a);
                (
                    beta * w + (1.0 - beta) * achieved_n,
                    a * w + (1.0 - a) * achieved_n,
                )
            }
            _ => (*achieved_n, *achieved_n),
        };
        self.delivered_n = Some(next_n);
        self.last_step = Some(LastStep {
            x_hat: *x_hat,
            acting_n,
            dt_s,
        });
    }

    fn integral_body(&self, r_nb: &Matrix3<f64>) -> Vector6<f64> {
        let f = r_nb.transpose() * self.integral_ned_n;
        Vector6::new(
            f.x,
            f.y,
            f.z,
            self.integral_rot_nm.x,
            self.integral_rot_nm.y,
            self.integral_rot_nm.z,
        )
    }

    /// D(ν)ν = (D_L + D_NL(ν)) ν of the controller's model (diagonal linear plus quadratic damping).
    fn damping(&self, nu: &Vector6<f64>) -> Vector6<f64> {
        let p = &self.vehicle.params;
        Vector6::from_fn(|i, _| (p.d_lin[i] + p.d_quad[i] * nu[i].abs()) * nu[i])
    }
}

/// Gains of each DOF from the robust choice (natural frequency, damping ratio, credited damping).
pub fn robust_gains(
    plants: &[super::gains::DofPlant; 6],
    spec: &PolePlacement,
    set: &RobustSpec,
) -> PidGains {
    let mut g = PidGains {
        kp: nalgebra::Vector6::zeros(),
        ki: nalgebra::Vector6::zeros(),
        kd: nalgebra::Vector6::zeros(),
    };
    for (i, plant) in plants.iter().enumerate() {
        let c = robust::choose(
            i,
            plant,
            spec.natural_frequency_rad_s[i],
            spec.integral_pole_fraction[i],
            set,
        );
        (g.kp[i], g.ki[i], g.kd[i]) = c.gains;
    }
    g
}

/// Which gain preset of [`PidConfig`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PresetName {
    /// The design note's Table 2, as printed.
    DesignNote,
    /// Gains placed on the linearised vehicle model at start-up.
    PolePlacement,
}

impl PresetName {
    pub fn as_str(&self) -> &'static str {
        match self {
            PresetName::DesignNote => "design-note",
            PresetName::PolePlacement => "pole-placement",
        }
    }
}

/// How a preset's gains are obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Tuning {
    Fixed(PidGains),
    PolePlacement(PolePlacement),
}

/// One gain preset and its feed-forward switches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidPreset {
    pub tuning: Tuning,
    pub restoring_feedforward: bool,
    pub damping_feedforward: bool,
    pub coriolis_feedforward: bool,
    pub inertia_feedforward: bool,
    /// Pole placement only: choose each DOF's natural frequency (at most the configured one) so the
    /// loop stays damped over this set of plants ([`robust`]).
    pub robust: Option<RobustSpec>,
}

/// The validated `[pid]` section of `control.toml`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidConfig {
    /// The preset the daemon flies.
    pub preset: PresetName,
    pub design_note: PidPreset,
    pub pole_placement: PidPreset,
    pub output_limit: Vector6<f64>,
    pub integral_limit: Vector6<f64>,
    pub anti_windup: AntiWindup,
    /// See [`PidSettings::integral_while_moving`].
    pub integral_while_moving: f64,
    /// See [`PidSettings::feedforward_accel_limit_m_s2`].
    pub feedforward_accel_limit_m_s2: f64,
    pub feedforward_yaw_accel_limit_rad_s2: f64,
    /// See [`PidSettings::position_error_filter_hz`]; the pole-placement preset's.
    pub position_error_filter_hz: f64,
    /// See [`PidSettings::velocity_filter_hz`]; the pole-placement preset's.
    pub velocity_filter_hz: f64,
    /// See [`PidSettings::effectiveness`]; the pole-placement preset's.
    pub effectiveness: bool,
    /// See [`PidSettings::observer`]; the pole-placement preset's (the design note's Table 2 flies
    /// without it).
    pub observer: PidObserver,
}

impl PidConfig {
    /// Settings of preset `name` for the controller's `vehicle` (pole placement computes the gains here).
    pub fn settings(&self, name: PresetName, vehicle: &Vehicle) -> Result<PidSettings, GainError> {
        let preset = match name {
            PresetName::DesignNote => &self.design_note,
            PresetName::PolePlacement => &self.pole_placement,
        };
        let gains = match &preset.tuning {
            Tuning::Fixed(g) => *g,
            Tuning::PolePlacement(spec) => {
                let plants = dof_plants(
                    vehicle,
                    &spec.linearisation_speed,
                    spec.munk_flow_speed_m_s,
                    preset.restoring_feedforward,
                );
                match &preset.robust {
                    Some(r) => robust_gains(&plants, spec, r),
                    None => pole_placement(&plants, spec)?,
                }
            }
        };
        Ok(PidSettings {
            gains,
            output_limit: self.output_limit,
            integral_limit: self.integral_limit,
            restoring_feedforward: preset.restoring_feedforward,
            damping_feedforward: preset.damping_feedforward,
            coriolis_feedforward: preset.coriolis_feedforward,
            inertia_feedforward: preset.inertia_feedforward,
            anti_windup: self.anti_windup,
            integral_while_moving: self.integral_while_moving,
            feedforward_accel_limit_m_s2: self.feedforward_accel_limit_m_s2,
            feedforward_yaw_accel_limit_rad_s2: self.feedforward_yaw_accel_limit_rad_s2,
            position_error_filter_hz: match name {
                PresetName::DesignNote => 0.0,
                PresetName::PolePlacement => self.position_error_filter_hz,
            },
            velocity_filter_hz: match name {
                PresetName::DesignNote => 0.0,
                PresetName::PolePlacement => self.velocity_filter_hz,
            },
            effectiveness: name == PresetName::PolePlacement && self.effectiveness,
            // The design note's controller is Table 2 as printed: no observer either.
            observer: match name {
                PresetName::DesignNote => PidObserver::off(),
                PresetName::PolePlacement => self.observer,
            },
        })
    }

    /// Settings of the configured preset.
    pub fn active(&self, vehicle: &Vehicle) -> Result<PidSettings, GainError> {
        self.settings(self.preset, vehicle)
    }
}
