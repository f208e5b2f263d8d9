//! One closed-loop run: a controller at the control rate against the plant integrated with RK4 at the
//! plant rate, in process and faster than real time.
//!
//! Per control cycle: the controller sees the true state plus white sensor noise (or, `sensors =
//! "ardusub"`, the estimate of rovctl's estimator fed with ArduSub's messages: [`super::ardusub_sensors`]),
//! computes thruster forces (PID: τ_des → allocation; MPC: its own feasible forces), the forces go
//! through the real T200 chain (force → PWM at the battery voltage, rounded to 1 µs) and back to the
//! force that PWM gives on the PLANT's thruster curve (`crate::sim::thrusters`: the T200 tables, dead
//! band included, or SITL's quadratic curve with its dead zone, times the plant's thrust
//! effectiveness); each thruster then reaches that force with a first-order lag. The plant has its own
//! vehicle parameters (possibly another set than the controller's, scaled, without added mass), its own
//! thruster matrix and a constant current fixed in NED.
//!
//! The MPC's solve time is the wall time of its whole cycle (`Mpc::step`: linearise, update the QP,
//! solve); a cycle without a usable MPC solution (not even the shifted previous one) is served by the PID
//! and counted as a fallback.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use nalgebra::Vector6;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use super::ardusub_sensors::{ArdusubSensors, ArdusubSetup};
use super::metrics::Trace;
use super::scenario::Scenario;
use crate::actuation::{Actuation, Matrix6x8, ThrustLimits, Vector8, N_THRUSTERS};
use crate::config::bench::{NoiseSettings, PlantSettings, SensorMode};
use crate::control::effectiveness::{Effectiveness, EffectivenessSettings};
use crate::control::mpc::Mpc;
use crate::control::pid::Pid;
use crate::control::RefPoint;
use crate::model::{self, Environment, Integrator, State, Vehicle};

/// The controller of one run.
pub enum Controller {
    Pid(Box<Pid>),
    /// The MPC with the PID it falls back to and its preallocated reference horizon.
    Mpc {
        mpc: Box<Mpc>,
        fallback: Box<Pid>,
        horizon: Vec<RefPoint>,
    },
}

impl Controller {
    /// An MPC controller with `fallback` as its PID; the horizon buffer holds N + 1 samples.
    pub fn mpc(mpc: Mpc, fallback: Pid) -> Self {
        let n = mpc.settings().horizon;
        Controller::Mpc {
            mpc: Box::new(mpc),
            fallback: Box::new(fallback),
            horizon: vec![RefPoint::default(); n + 1],
        }
    }
}

/// τ_des through the allocation, the PID's integrator updated with what the thrusters gave.
fn pid_forces(
    pid: &mut Pid,
    x_hat: &State,
    r: &RefPoint,
    a: &Actuation,
    limits: &ThrustLimits,
    dt_s: f64,
) -> Vector8 {
    let out = pid.output(x_hat, r);
    let alloc = a.allocator.allocate(&out.tau, limits);
    pid.advance(&alloc, dt_s);
    alloc.forces_n
}

/// Everything one run needs.
pub struct RunInputs<'a> {
    pub scenario: &'a Scenario,
    pub plant: &'a Vehicle,
    pub actuation: &'a Actuation,
    pub plant_settings: &'a PlantSettings,
    /// The plant's thruster matrix (τ = B f).
    pub plant_b: &'a Matrix6x8,
    pub noise: &'a NoiseSettings,
    /// Needed when `plant_settings.sensors` is `Ardusub`.
    pub ardusub: Option<&'a ArdusubSetup>,
    pub saturation_margin_n: f64,
    pub seed: u64,
    /// The controllers' design model (for the effectiveness estimate).
    pub model: &'a Vehicle,
    /// The chain's thrust-effectiveness estimate and the thruster lag it models (mpc.toml
    /// `[effectiveness]` and `thruster_lag_s`), `None` when it is off. The MPC's forces go through
    /// it, and the PID's when its settings say so, as in the daemon.
    pub effectiveness: Option<(EffectivenessSettings, f64)>,
    /// Incremented once per control cycle (progress display).
    pub progress: &'a AtomicUsize,
}

/// Number of control cycles in a scenario.
pub fn cycles(scenario: &Scenario, plant: &PlantSettings) -> usize {
    ((scenario.duration_s + scenario.limit_cycle_hold_s) * plant.control_rate_hz).round() as usize
}

/// Control cycles every figure but the limit-cycle flag is judged over (the run less its hold).
pub fn judged_cycles(scenario: &Scenario, plant: &PlantSettings) -> usize {
    (scenario.duration_s * plant.control_rate_hz).round() as usize
}

/// Runs `controller` through the scenario and records the trace.
pub fn run(controller: &mut Controller, inp: &RunInputs<'_>) -> anyhow::Result<Trace> {
    let sc = inp.scenario;
    let ps = inp.plant_settings;
    let v_batt = ps.battery_voltage_v;
    let dt_c = 1.0 / ps.control_rate_hz;
    let substeps = (ps.rate_hz / ps.control_rate_hz).round() as usize;
    let h = dt_c / substeps as f64;
    let lag = if ps.thruster_time_constant_s > 0.0 {
        1.0 - (-h / ps.thruster_time_constant_s).exp()
    } else {
        1.0
    };
    let table_limits = inp.actuation.curves.limits(v_batt);
    // This run's own bias state (each thruster's side).
    let mut actuation = inp.actuation.clone();
    // The MPC's forces go through the effectiveness estimate, as in the daemon, and the PID's (as
    // itself or as the MPC's fallback) when its settings say so.
    let pid_scaled = match controller {
        Controller::Pid(pid) => pid.settings().effectiveness,
        Controller::Mpc { fallback, .. } => fallback.settings().effectiveness,
    };
    let mut effectiveness = inp
        .effectiveness
        .filter(|_| pid_scaled || matches!(controller, Controller::Mpc { .. }))
        .map(|(settings, lag_s)| {
            Effectiveness::new(settings, inp.model, &inp.actuation.allocator, lag_s, dt_c)
        });
    let pid_limits = |limits: &ThrustLimits| if pid_scaled { *limits } else { table_limits };
    let b = *inp.plant_b;
    let reference = sc
        .reference_generator()
        .map_err(|e| anyhow::anyhow!("{}: reference: {e}", sc.name.as_str()))?;
    let v_c_ned = sc.current_ned();
    let mut x = model::state(&Vector6::zeros(), &sc.start_eta());
    let mut sensor = Sensing::new(inp, &x)?;

    let n = cycles(sc, ps);
    let mut trace = Trace::with_capacity(n);
    let mut delayed = CommandDelay::new(ps.command_delay_s, h, substeps);
    let mut f_delivered = Vector8::zeros();
    let mut u_prev = Vector8::zeros();
    for k in 0..n {
        let t = k as f64 * dt_c;
        let x_hat = sensor.state(&x, t);
        let r = reference.sample(t);
        let limits = effectiveness
            .as_ref()
            .map_or(table_limits, |e| e.model_limits(&table_limits));
        // `planned`: forces in the model's newtons, the ones the effectiveness estimate scales.
        let (forces, planned) = match controller {
            Controller::Pid(pid) => (
                pid_forces(pid, &x_hat, &r, inp.actuation, &pid_limits(&limits), dt_c),
                pid_scaled,
            ),
            Controller::Mpc {
                mpc,
                fallback,
                horizon,
            } => {
                reference.sample_horizon(t, mpc.settings().dt_s, horizon);
                let started = Instant::now();
                let outcome = mpc.step(&x_hat, horizon, &limits, &u_prev);
                trace.solve_ms.push(started.elapsed().as_secs_f64() * 1e3);
                let output = outcome.output();
                if output.is_some() {
                    // The MPC drives this cycle: the fallback's observer must not take it for its own.
                    fallback.skip();
                }
                match output {
                    Some(out) => match out.forces_n {
                        Some(f) => (f, true),
                        // The wrench variant: its τ goes through the same allocation as the PID's.
                        None => (
                            inp.actuation
                                .allocator
                                .allocate(&out.tau, &table_limits)
                                .forces_n,
                            false,
                        ),
                    },
                    None => {
                        trace.fallbacks += 1;
                        let lim = pid_limits(&limits);
                        let f = pid_forces(fallback, &x_hat, &r, inp.actuation, &lim, dt_c);
                        (f, pid_scaled)
                    }
                }
            }
        };
        let forces = sanitize(&forces, if planned { &limits } else { &table_limits });
        u_prev = forces;
        let table_forces = match effectiveness.as_mut() {
            Some(e) if planned => {
                let f = e.table_forces(&forces);
                e.update(&x_hat, &r.nu, &f);
                f
            }
            Some(e) => {
                e.interrupt();
                forces
            }
            None => forces,
        };
        let pwm = actuation.pwm_for_forces(&table_forces, v_batt);
        let mut f_target = Vector8::zeros();
        let mut power_w = 0.0;
        for i in 0..N_THRUSTERS {
            let us = f64::from(pwm[i]);
            f_target[i] = ps.thrusters.force_n(&inp.actuation.curves, us, v_batt);
            power_w += v_batt * inp.actuation.curves.current_a(us, v_batt);
        }
        trace.t_s.push(t);
        trace.pwm_us.push(pwm);
        trace.eta.push(model::eta(&x));
        trace.eta_ref.push(r.eta);
        trace.forces_n.push(forces);
        trace.power_w.push(power_w);
        trace
            .saturated
            .push(at_limit(&forces, &limits, inp.saturation_margin_n));
        delayed.push(f_target);
        for j in 0..substeps {
            f_delivered += (delayed.at_substep(j) - f_delivered) * lag;
            let tau = b * f_delivered;
            let env = Environment {
                nu_c: model::current_body(&model::eta(&x), &v_c_ned),
                tau_ext: Vector6::zeros(),
            };
            x = inp.plant.step(&x, &tau, &env, h, Integrator::Rk4);
            // Messages due by the end of this substep, so the next control instant has them.
            sensor.sample(&x, t + (j + 1) as f64 * h);
        }
        inp.progress.fetch_add(1, Ordering::Relaxed);
        if !x.iter().all(|v| v.is_finite()) {
            trace.diverged = true;
            inp.progress.fetch_add(n - k - 1, Ordering::Relaxed);
            break;
        }
    }
    Ok(trace)
}

/// The plant's transport delay: the thrust target a substep acts on is the one commanded `delay`
/// substeps earlier (zero before the first command), at the plant's substep resolution.
struct CommandDelay {
    /// Targets of the last control steps, newest last.
    history: std::collections::VecDeque<Vector8>,
    delay_substeps: usize,
    substeps: usize,
}

impl CommandDelay {
    fn new(delay_s: f64, substep_s: f64, substeps: usize) -> Self {
        let delay_substeps = (delay_s / substep_s).round() as usize;
        let depth = delay_substeps.div_ceil(substeps) + 1;
        Self {
            history: std::iter::repeat(Vector8::zeros()).take(depth).collect(),
            delay_substeps,
            substeps,
        }
    }

    /// This control step's target.
    fn push(&mut self, target: Vector8) {
        self.history.pop_front();
        self.history.push_back(target);
    }

    /// The target acting during substep `j` (0-based) of this control step.
    fn at_substep(&self, j: usize) -> Vector8 {
        // Substeps back from this step's start to the command acting at j, in whole control steps.
        let back = (self.delay_substeps + self.substeps - 1 - j) / self.substeps;
        self.history[self.history.len() - 1 - back]
    }
}

/// Forces within the limits and finite: what any controller hands the chain is checked once more here.
fn sanitize(forces: &Vector8, limits: &ThrustLimits) -> Vector8 {
    forces.map(|f| {
        if f.is_finite() {
            f.clamp(limits.max_reverse_n, limits.max_forward_n)
        } else {
            0.0
        }
    })
}

fn at_limit(forces: &Vector8, limits: &ThrustLimits, margin_n: f64) -> bool {
    forces
        .iter()
        .any(|f| *f >= limits.max_forward_n - margin_n || *f <= limits.max_reverse_n + margin_n)
}

/// Where the controller's state comes from (`[plant] sensors`). One per run: its size is no concern.
#[allow(clippy::large_enum_variant)]
enum Sensing {
    White(Sensor),
    /// Boxed: the estimator and the sensor models are large next to `White`.
    Ardusub(Box<ArdusubSensors>),
}

impl Sensing {
    fn new(inp: &RunInputs<'_>, x0: &State) -> anyhow::Result<Self> {
        Ok(match inp.plant_settings.sensors {
            SensorMode::WhiteNoise => Sensing::White(Sensor::new(inp.noise, inp.seed)?),
            SensorMode::Ardusub => {
                let setup = inp
                    .ardusub
                    .ok_or_else(|| anyhow::anyhow!("sensors = \"ardusub\" without its set-up"))?;
                Sensing::Ardusub(Box::new(ArdusubSensors::new(setup, inp.seed, x0)))
            }
        })
    }

    /// The plant's truth at `t_s`, between control instants (messages due then are sent).
    fn sample(&mut self, x: &State, t_s: f64) {
        if let Sensing::Ardusub(a) = self {
            a.sample(x, t_s);
        }
    }

    /// The state the controller sees at `t_s`.
    fn state(&mut self, x: &State, t_s: f64) -> State {
        match self {
            Sensing::White(s) => s.measure(x),
            Sensing::Ardusub(a) => a.state(t_s),
        }
    }
}

/// The true state plus white Gaussian noise per component.
struct Sensor {
    rng: StdRng,
    sigma: [f64; 12],
    unit: Normal<f64>,
}

impl Sensor {
    fn new(n: &NoiseSettings, seed: u64) -> anyhow::Result<Self> {
        let v = n.velocity_m_s;
        let w = n.rate_rad_s;
        let p = n.position_m;
        let a = n.roll_pitch_rad;
        Ok(Self {
            rng: StdRng::seed_from_u64(seed),
            sigma: [v, v, v, w, w, w, p, p, n.depth_m, a, a, n.yaw_rad],
            unit: Normal::new(0.0, 1.0)?,
        })
    }

    fn measure(&mut self, x: &State) -> State {
        let mut y = *x;
        for (i, s) in self.sigma.iter().enumerate() {
            y[i] += s * self.unit.sample(&mut self.rng);
        }
        y[11] = model::wrap_pi(y[11]);
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Control step k commands k + 1 N on every thruster; with 10 substeps of 5 ms per step, substep
    /// m acts on the command of step ⌊(m − D) / 10⌋ (none, 0 N, before the first), D the delay in
    /// substeps: no delay, less than a step, exactly one, and more than two.
    #[test]
    fn a_command_delay_shifts_what_the_thrusters_get_by_whole_substeps() {
        let (h, substeps) = (0.005, 10);
        for (delay_s, d) in [(0.0, 0), (0.025, 5), (0.05, 10), (0.123, 25)] {
            let mut delayed = CommandDelay::new(delay_s, h, substeps);
            for k in 0..8usize {
                delayed.push(Vector8::repeat(k as f64 + 1.0));
                for j in 0..substeps {
                    let m = (k * substeps + j) as i64;
                    let source = (m - d).div_euclid(substeps as i64);
                    let want = if source < 0 { 0.0 } else { source as f64 + 1.0 };
                    assert_eq!(
                        delayed.at_substep(j)[3],
                        want,
                        "delay {delay_s} s, step {k}, substep {j}"
                    );
                }
            }
        }
    }
}
