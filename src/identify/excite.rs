//! The excitation plan (one DOF at a time: a tapered position chirp of constant velocity amplitude
//! around the start pose, then a hold) and an in-process run of it against the built-in plant, the same
//! PID and actuation chain the daemon flies, recording what the daemon's CSV records.
//!
//! Why a chirp in position with a constant velocity amplitude: the damping terms need a spread of
//! speeds up to the working speed, the mass term needs accelerations, which grow with the frequency at a
//! fixed speed; sweeping the frequency from f0 to f1 gives both, and capping the position amplitude keeps
//! the vehicle within a pool.

use nalgebra::Vector6;
use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use super::recording::{empty, Available, Recording, SourceKind};
use super::Dof;
use crate::actuation::{Actuation, N_THRUSTERS};
use crate::config::identify::ExciteSettings;
use crate::config::sim::SimConfig;
use crate::control::pid::{Pid, PidSettings};
use crate::control::RefPoint;
use crate::model::{self, Vehicle};
use crate::sim::plant::{Knobs, Plant, PlantModel};

/// Taper at each end of a chirp (s): the velocity starts and ends at zero.
const TAPER_S: f64 = 3.0;

/// The plan: `settings.dofs` in order, each `chirp_s + settle_s` long.
#[derive(Debug, Clone)]
pub struct Plan {
    pub settings: ExciteSettings,
}

impl Plan {
    pub fn new(settings: ExciteSettings) -> Self {
        Self { settings }
    }

    fn slot_s(&self) -> f64 {
        self.settings.chirp_s + self.settings.settle_s
    }

    pub fn duration_s(&self) -> f64 {
        self.slot_s() * self.settings.dofs.len() as f64
    }

    /// The DOF being excited at `t_s` (from the start of the plan) and the time into its slot.
    pub fn segment(&self, t_s: f64) -> Option<(Dof, f64)> {
        if t_s < 0.0 {
            return None;
        }
        let k = (t_s / self.slot_s()).floor() as usize;
        let dof = *self.settings.dofs.get(k)?;
        Some((dof, t_s - k as f64 * self.slot_s()))
    }

    /// Offset (m or rad) and its rate of the chirp of `dof` at `tau_s` into its slot.
    fn chirp(&self, dof: Dof, tau_s: f64) -> (f64, f64) {
        let s = &self.settings;
        if tau_s >= s.chirp_s {
            return (0.0, 0.0);
        }
        let i = dof.index();
        let rate = (s.f1_hz - s.f0_hz) / s.chirp_s;
        let f = s.f0_hz + rate * tau_s;
        let phase = std::f64::consts::TAU * (s.f0_hz * tau_s + 0.5 * rate * tau_s * tau_s);
        let amp = (s.velocity[i] / (std::f64::consts::TAU * f)).min(s.max_amplitude[i]);
        let ramp = |x: f64| (x / TAPER_S).clamp(0.0, 1.0);
        let w = ramp(tau_s).min(ramp(s.chirp_s - tau_s));
        let w = (0.5 - 0.5 * (std::f64::consts::PI * w).cos()).max(0.0);
        (
            w * amp * phase.sin(),
            w * amp * std::f64::consts::TAU * f * phase.cos(),
        )
    }

    /// The reference at `t_s` around the start pose `start` (NED pose: x y z φ θ ψ).
    pub fn reference(&self, t_s: f64, start: &Vector6<f64>) -> RefPoint {
        let mut eta = *start;
        let mut nu = Vector6::zeros();
        eta[3] = 0.0;
        eta[4] = 0.0;
        if let Some((dof, tau)) = self.segment(t_s) {
            let (o, o_dot) = self.chirp(dof, tau);
            let (c, s) = (start[5].cos(), start[5].sin());
            match dof {
                Dof::Surge => {
                    eta[0] += c * o;
                    eta[1] += s * o;
                }
                Dof::Sway => {
                    eta[0] -= s * o;
                    eta[1] += c * o;
                }
                Dof::Heave => eta[2] += o,
                Dof::Roll => eta[3] = o,
                Dof::Pitch => eta[4] = o,
                Dof::Yaw => eta[5] += o,
            }
            nu[dof.index()] = o_dot;
        }
        RefPoint { eta, nu }
    }
}

/// White noise (1σ) on what the in-process run records, like the daemon's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordNoise {
    pub velocity_m_s: f64,
    pub rate_rad_s: f64,
    pub angle_rad: f64,
    pub voltage_v: f64,
}

/// An in-process excitation run against the built-in plant.
pub struct InProcess<'a> {
    pub plan: &'a Plan,
    /// The plant (the truth): its vehicle, thruster geometry (with its effectiveness) and curves.
    pub plant: PlantModel,
    /// The sim settings (start pose, battery, rate); the current is set to zero (still water).
    pub sim: &'a SimConfig,
    /// The controller's model, chain and PID gains (what the daemon would fly with).
    pub controller_vehicle: &'a Vehicle,
    pub actuation: &'a Actuation,
    pub pid: PidSettings,
    pub control_rate_hz: f64,
    pub start_depth_m: f64,
    pub noise: RecordNoise,
    pub seed: u64,
}

/// Flies the plan and returns what the daemon's CSV would hold (estimate = truth + noise).
pub fn run_in_process(run: &InProcess<'_>) -> anyhow::Result<Recording> {
    let mut cfg = run.sim.clone();
    cfg.start.depth_m = run.start_depth_m;
    cfg.environment.current_speed_m_s = 0.0;
    cfg.environment.current_variation_m_s = 0.0;
    cfg.environment.tether_force_ned_n = [0.0; 3];
    let mut plant = Plant::new(&cfg, run.plant.clone(), run.seed);
    let knobs = Knobs::from_config(&cfg);
    // The excitation flies as the daemon's identification run does, the disturbance observer
    // suspended: it feeds the sensors' noise back into the thrust and makes the plant answer like
    // the model, and a fit of thrust against motion on such a closed loop is biased (the Wu 2018
    // plant's sway mass came out 21.0 kg for 24.2 with it, tests/identify.rs).
    let mut pid = Pid::new(run.controller_vehicle, run.pid);
    pid.suspend_observer(true);
    // The run's own bias state (each thruster's side).
    let mut actuation = run.actuation.clone();
    let mut rng = StdRng::seed_from_u64(run.seed);
    let unit = Normal::new(0.0, 1.0)?;
    let n = run.noise;
    let sigma = [
        n.velocity_m_s,
        n.velocity_m_s,
        n.velocity_m_s,
        n.rate_rad_s,
        n.rate_rad_s,
        n.rate_rad_s,
        0.0,
        0.0,
        0.0,
        n.angle_rad,
        n.angle_rad,
        n.angle_rad,
    ];
    let dt_c = 1.0 / run.control_rate_hz;
    let substeps = (cfg.physics.rate_hz / run.control_rate_hz).round().max(1.0) as usize;
    let h = dt_c / substeps as f64;
    let start = model::eta(plant.state());
    let available = Available {
        velocity: [true; 6],
        attitude: true,
        pwm: true,
        voltage: true,
        depth: true,
    };
    let mut rec = empty("in-process", SourceKind::Csv, available);
    let cycles = (run.plan.duration_s() * run.control_rate_hz).round() as usize;
    for k in 0..cycles {
        let t = k as f64 * dt_c;
        let mut x_hat = *plant.state();
        for (i, s) in sigma.iter().enumerate() {
            x_hat[i] += s * unit.sample(&mut rng);
        }
        let volt = plant.battery().voltage_v() + n.voltage_v * unit.sample(&mut rng);
        let r = run.plan.reference(t, &start);
        let out = pid.output(&x_hat, &r);
        let cmd = actuation.command(&out.tau, volt);
        pid.advance(&cmd.allocation, dt_c);
        rec.t_s.push(t);
        rec.nu.push(model::nu(&x_hat));
        rec.eta.push(model::eta(&x_hat));
        rec.pwm_us
            .push(std::array::from_fn::<f64, N_THRUSTERS, _>(|c| {
                f64::from(cmd.pwm_us[c])
            }));
        rec.voltage_v.push(volt);
        for _ in 0..substeps {
            plant.step(&cmd.pwm_us, &knobs, h);
        }
    }
    Ok(rec)
}
