//! The physical plant: the Fossen 6-DOF vehicle from `model`, eight T200s, a battery, water and a seabed,
//! stepped in simulated time. No sockets, no clocks: `step` advances the world by `dt_s`.
//!
//! One step, in order:
//! 1. Battery and thrusters: the current each T200 draws at its PWM and the battery voltage (Blue Robotics'
//!    tables), the hotel load, and the terminal voltage V = V_oc − R·I, solved together by fixed-point
//!    iteration (the map contracts: R·dI/dV ≪ 1).
//! 2. Thrust: the plant's thruster model (`[physics] thruster_model`: the T200 tables at that PWM and
//!    voltage, or ArduSub SITL's quadratic curve with its dead zone, see [`super::thrusters`]) times
//!    `thrust_effectiveness` is the commanded thrust; the delivered thrust
//!    follows it through a first-order lag, discretised exactly: f ← f + (f_cmd − f)(1 − e^(−dt/T)). A PWM
//!    of 0 (no pulse) stops the ESC: no thrust, no current.
//! 3. τ = B f with B from the plant's own thruster geometry (channel k+1 drives thruster k).
//! 4. Environment: the water current (a constant part plus a horizontal first-order Gauss-Markov part)
//!    as ν_c in the body frame, and a constant external force in NED (tether) rotated into the body.
//! 5. x ← RK4 step of the model.
//! 6. Limits: the vehicle cannot rise above the surface (z = 0) nor sink through the flat seabed (its
//!    hull bottom at `seabed_depth_m`). There the position is clamped and the velocity component into
//!    the boundary (in NED) is removed: a hard, inelastic contact. The model has no reduced buoyancy while
//!    breaching; a positively buoyant vehicle therefore floats with its CO at z = 0.
//! 7. A non-finite state (it should not happen) is replaced by the last good one at rest, with a log line.

use super::battery::Battery;
use super::thrusters::PlantThrusters;
use crate::actuation::{
    thruster_matrix, Matrix6x8, T200Curves, ThrusterGeometry, Vector8, N_THRUSTERS,
};
use crate::actuation::{PWM_MAX_US, PWM_MIN_US};
use crate::config::sim::SimConfig;
use crate::model::{self, Environment, Integrator, State, Vehicle};
use nalgebra::{Vector2, Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// Fixed-point iterations of the battery voltage / thruster current pair per step.
const VOLTAGE_ITERATIONS: usize = 4;

/// What the plant is made of.
#[derive(Debug, Clone)]
pub struct PlantModel {
    pub vehicle: Vehicle,
    pub geometry: ThrusterGeometry,
    pub curves: T200Curves,
}

/// Runtime knobs (the SIM_* parameters) the plant reads each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Knobs {
    /// Constant current speed (m/s) and the direction it flows towards (rad from north, clockwise).
    pub current_speed_m_s: f64,
    pub current_direction_rad: f64,
    /// Standard deviation of the Gauss-Markov part (m/s).
    pub current_variation_m_s: f64,
    /// Open-circuit voltage override (V); 0 = the battery model.
    pub battery_voltage_v: f64,
    pub seabed_depth_m: f64,
}

impl Knobs {
    /// The knobs as `sim.toml` sets them.
    pub fn from_config(cfg: &SimConfig) -> Self {
        Knobs {
            current_speed_m_s: cfg.environment.current_speed_m_s,
            current_direction_rad: cfg.environment.current_direction_deg.to_radians(),
            current_variation_m_s: cfg.environment.current_variation_m_s,
            battery_voltage_v: 0.0,
            seabed_depth_m: cfg.environment.seabed_depth_m,
        }
    }
}

/// The plant.
#[derive(Debug, Clone)]
pub struct Plant {
    vehicle: Vehicle,
    b: Matrix6x8,
    curves: T200Curves,
    /// The force the thrusters really give at a pulse (curve × effectiveness).
    thrusters: PlantThrusters,
    /// Output channel (0-based) that drives thruster k.
    channel: [usize; N_THRUSTERS],
    thruster_tc_s: f64,
    hull_below_co_m: f64,
    tether_ned_n: Vector3<f64>,
    current_tc_s: f64,
    x: State,
    thrust_n: Vector8,
    thruster_current_a: Vector8,
    tau: Vector6<f64>,
    nu_c: Vector6<f64>,
    /// Gauss-Markov part of the current, north and east (m/s), at unit standard deviation.
    current_gm: Vector2<f64>,
    battery: Battery,
    rng: StdRng,
    time_s: f64,
}

impl Plant {
    /// A plant at the `start` pose of `cfg`, at rest. `seed` drives the current's random part.
    pub fn new(cfg: &SimConfig, parts: PlantModel, seed: u64) -> Self {
        let mut channel = [0usize; N_THRUSTERS];
        for (k, t) in parts
            .geometry
            .thrusters
            .iter()
            .take(N_THRUSTERS)
            .enumerate()
        {
            channel[k] = (t.channel as usize).saturating_sub(1);
        }
        let s = &cfg.start;
        let eta = Vector6::new(
            s.north_m,
            s.east_m,
            s.depth_m,
            0.0,
            0.0,
            model::wrap_pi(s.yaw_deg.to_radians()),
        );
        let t = cfg.environment.tether_force_ned_n;
        Plant {
            b: thruster_matrix(&parts.geometry),
            vehicle: parts.vehicle,
            curves: parts.curves,
            thrusters: cfg.physics.thrusters_model,
            channel,
            thruster_tc_s: cfg.physics.thruster_time_constant_s,
            hull_below_co_m: cfg.physics.hull_below_co_m,
            tether_ned_n: Vector3::new(t[0], t[1], t[2]),
            current_tc_s: cfg.environment.current_time_constant_s,
            x: model::state(&Vector6::zeros(), &eta),
            thrust_n: Vector8::zeros(),
            thruster_current_a: Vector8::zeros(),
            tau: Vector6::zeros(),
            nu_c: Vector6::zeros(),
            current_gm: Vector2::zeros(),
            battery: Battery::new(&cfg.battery),
            rng: StdRng::seed_from_u64(seed),
            time_s: 0.0,
        }
    }

    /// Advances the world by `dt_s` with the sixteen servo outputs `servo_pwm_us` (0 = no pulse).
    pub fn step(&mut self, servo_pwm_us: &[u16], knobs: &Knobs, dt_s: f64) {
        let pwm = self.thruster_pwm(servo_pwm_us);
        let voltage_v = self.solve_battery(&pwm, knobs);
        self.update_thrust(&pwm, voltage_v, dt_s);
        self.tau = self.b * self.thrust_n;
        let env = self.environment(knobs, dt_s);
        let last = self.x;
        self.x = self
            .vehicle
            .step(&self.x, &self.tau, &env, dt_s, Integrator::Rk4);
        self.apply_limits(knobs.seabed_depth_m);
        if !self.x.iter().all(|v| v.is_finite()) {
            tracing::error!("plant state became non-finite; holding the last good pose at rest");
            self.x = model::state(&Vector6::zeros(), &model::eta(&last));
        }
        let total_a = self.thruster_current_a.sum() + self.battery.hotel_current_a();
        self.battery.draw(total_a, voltage_v, dt_s);
        self.time_s += dt_s;
    }

    /// PWM on each thruster's channel.
    fn thruster_pwm(&self, servo_pwm_us: &[u16]) -> [u16; N_THRUSTERS] {
        self.channel
            .map(|c| servo_pwm_us.get(c).copied().unwrap_or(0))
    }

    /// Terminal voltage with the current the thrusters draw at it; stores the per-thruster currents.
    fn solve_battery(&mut self, pwm: &[u16; N_THRUSTERS], knobs: &Knobs) -> f64 {
        let ocv_v = if knobs.battery_voltage_v > 0.0 {
            knobs.battery_voltage_v
        } else {
            self.battery.open_circuit_v()
        };
        let hotel_a = self.battery.hotel_current_a();
        let mut voltage_v = self.battery.voltage_v().clamp(0.0, ocv_v);
        for _ in 0..VOLTAGE_ITERATIONS {
            for (k, &p) in pwm.iter().enumerate() {
                self.thruster_current_a[k] = self.current_a(p, voltage_v);
            }
            let total_a = self.thruster_current_a.sum() + hotel_a;
            voltage_v = self.battery.terminal_v(ocv_v, total_a);
        }
        voltage_v
    }

    fn current_a(&self, pwm_us: u16, voltage_v: f64) -> f64 {
        if pwm_us == 0 {
            0.0
        } else {
            self.curves.current_a(esc_pwm(pwm_us), voltage_v).max(0.0)
        }
    }

    fn update_thrust(&mut self, pwm: &[u16; N_THRUSTERS], voltage_v: f64, dt_s: f64) {
        let alpha = if self.thruster_tc_s > 0.0 {
            1.0 - (-dt_s / self.thruster_tc_s).exp()
        } else {
            1.0
        };
        for (k, &p) in pwm.iter().enumerate() {
            let f_cmd = if p == 0 {
                0.0
            } else {
                self.thrusters.force_n(&self.curves, esc_pwm(p), voltage_v)
            };
            self.thrust_n[k] += (f_cmd - self.thrust_n[k]) * alpha;
        }
    }

    /// ν_c and τ_ext for this step; advances the random part of the current.
    fn environment(&mut self, knobs: &Knobs, dt_s: f64) -> Environment {
        let a = (-dt_s / self.current_tc_s).exp();
        let kick = (1.0 - a * a).sqrt();
        for i in 0..2 {
            let n: f64 = self.rng.sample(StandardNormal);
            self.current_gm[i] = a * self.current_gm[i] + kick * n;
        }
        let (s, c) = knobs.current_direction_rad.sin_cos();
        let v_c_ned = Vector3::new(
            knobs.current_speed_m_s * c + knobs.current_variation_m_s * self.current_gm[0],
            knobs.current_speed_m_s * s + knobs.current_variation_m_s * self.current_gm[1],
            0.0,
        );
        let eta = model::eta(&self.x);
        self.nu_c = model::current_body(&eta, &v_c_ned);
        let r = model::rotation_zyx(eta[3], eta[4], eta[5]);
        let f_body = r.transpose() * self.tether_ned_n;
        let mut tau_ext = Vector6::zeros();
        tau_ext.fixed_rows_mut::<3>(0).copy_from(&f_body);
        Environment {
            nu_c: self.nu_c,
            tau_ext,
        }
    }

    /// Surface and seabed: clamp depth, remove the velocity into the boundary.
    fn apply_limits(&mut self, seabed_depth_m: f64) {
        let z = self.x[8];
        let z_max = (seabed_depth_m - self.hull_below_co_m).max(0.0);
        let (z_new, blocked) = if z < 0.0 {
            (0.0, Some(-1.0))
        } else if z > z_max {
            (z_max, Some(1.0))
        } else {
            (z, None)
        };
        let Some(sign) = blocked else {
            return;
        };
        self.x[8] = z_new;
        let eta = model::eta(&self.x);
        let r = model::rotation_zyx(eta[3], eta[4], eta[5]);
        let v_body = Vector3::new(self.x[0], self.x[1], self.x[2]);
        let mut v_ned = r * v_body;
        // sign −1: at the surface, upward (negative) NED velocity is blocked; +1: at the seabed, downward.
        if v_ned.z * sign > 0.0 {
            v_ned.z = 0.0;
        }
        let v_body = r.transpose() * v_ned;
        self.x.fixed_rows_mut::<3>(0).copy_from(&v_body);
    }

    // ---- truth, for the sensors and the tests ----

    pub fn state(&self) -> &State {
        &self.x
    }
    /// Replaces the state (tests, scenario set-up).
    pub fn set_state(&mut self, x: State) {
        self.x = x;
    }
    pub fn eta(&self) -> Vector6<f64> {
        model::eta(&self.x)
    }
    pub fn nu(&self) -> Vector6<f64> {
        model::nu(&self.x)
    }
    /// Velocity over ground in NED (m/s).
    pub fn velocity_ned(&self) -> Vector3<f64> {
        let e = self.eta();
        model::rotation_zyx(e[3], e[4], e[5]) * Vector3::new(self.x[0], self.x[1], self.x[2])
    }
    pub fn depth_m(&self) -> f64 {
        self.x[8]
    }
    /// Delivered thrust per thruster (N).
    pub fn thrust_n(&self) -> &Vector8 {
        &self.thrust_n
    }
    /// Body wrench of the thrusters at the last step.
    pub fn tau(&self) -> &Vector6<f64> {
        &self.tau
    }
    /// Current in the body frame at the last step.
    pub fn nu_c(&self) -> &Vector6<f64> {
        &self.nu_c
    }
    pub fn battery(&self) -> &Battery {
        &self.battery
    }
    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }
    pub fn curves(&self) -> &T200Curves {
        &self.curves
    }
    pub fn thruster_matrix(&self) -> &Matrix6x8 {
        &self.b
    }
    pub fn time_s(&self) -> f64 {
        self.time_s
    }
}

/// What an ESC does with a pulse: it clamps to its calibrated 1100..1900 µs range.
fn esc_pwm(pwm_us: u16) -> f64 {
    pwm_us.clamp(PWM_MIN_US, PWM_MAX_US) as f64
}
