//! One control step, pure and allocation-free: estimate → reference → PID or MPC → allocation at the
//! measured battery voltage → eight PWMs.
//!
//! ```text
//! x̂, valid DOFs ─► mask ─► r(t) (PID) / r(t..t+NΔt) (MPC) ─► τ_des or f ─► allocate at V ─► T200⁻¹(f, V) ─► PWM[8]
//! ```
//!
//! - Degrees of freedom the estimate cannot vouch for are not controlled: without a horizontal position
//!   the reference's x, y follow the estimate (zero error) and the horizontal velocity fed back is zero,
//!   so the loop holds depth and heading only.
//! - The MPC falls back to the PID on any failed, late or non-finite solve ([`Used::PidFallback`]); the
//!   PID's own non-finite input gives a zero wrench, and the output says so (`finite = false`), so the
//!   supervisor goes neutral. PWMs come from the actuation chain as `u16`: never a NaN on the wire.
//! - Switching controller or (re)engaging resets the controller that takes over, so it starts from the
//!   present state rather than from an old integrator or an old solution.

use nalgebra::{Vector3, Vector6};

use super::stack::Stack;
use crate::actuation::{Actuation, Allocation, Vector8, ALL_NEUTRAL_US};
use crate::control::effectiveness::Effectiveness;
use crate::control::gains::DOF_NAMES;
use crate::control::mpc::{Mpc, MpcCommand};
use crate::control::pid::{Pid, PidSettings};
use crate::control::reference::{ReferenceError, ReferenceGenerator};
use crate::control::{ControlOutput, RefPoint, Setpoint};
use crate::estimate::Estimate;
use crate::link::operator::Rates;
use crate::model::{self, State, Vehicle};

pub use crate::config::daemon::ControllerKind;

/// Which law produced this step's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Used {
    Pid,
    /// A fresh MPC solution.
    Mpc,
    /// The MPC's previous solution, shifted (this cycle's solve failed).
    MpcShifted,
    /// The MPC had no usable solution: the PID drove this cycle.
    PidFallback,
}

/// What one step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    pub pwm_us: [u16; 8],
    /// The wrench asked for (N, N m) and the forces commanded (N).
    pub tau: Vector6<f64>,
    pub forces_n: Vector8,
    /// The reference point at this instant.
    pub reference: RefPoint,
    pub used: Used,
    /// MPC solve time (ms) when a solve ran.
    pub solve_ms: Option<f64>,
    /// Everything finite (estimate, reference, wrench, forces): otherwise the PWMs are neutral and the
    /// supervisor must go neutral.
    pub finite: bool,
    /// Distance from the reference position, over the valid DOFs (m).
    pub err_m: f64,
}

/// The controllers and the chain behind them.
pub struct Controllers {
    vehicle: Vehicle,
    actuation: Actuation,
    pid: Pid,
    mpc: Mpc,
    active: ControllerKind,
    reference: ReferenceGenerator,
    /// The MPC's reference horizon r₀..r_N (preallocated).
    horizon: Vec<RefPoint>,
    /// Forces applied over the last period (the MPC's u_prev), in the controllers' units.
    applied_n: Vector8,
    /// The thrust-effectiveness estimate (mpc.toml `[effectiveness]`), when on: the MPC's forces go
    /// through it, and the PID's when its settings say so.
    effectiveness: Option<Effectiveness>,
    dt_s: f64,
}

impl Controllers {
    /// The controllers of `stack`, `active` first, stepped every `dt_s`.
    pub fn new(stack: Stack, active: ControllerKind, dt_s: f64) -> Self {
        let horizon = vec![RefPoint::default(); stack.mpc_settings.horizon + 1];
        let s = &stack.mpc_settings;
        let effectiveness = s.effectiveness.enabled.then(|| {
            Effectiveness::new(
                s.effectiveness,
                &stack.vehicle,
                &stack.actuation.allocator,
                s.thruster_lag_s,
                dt_s,
            )
        });
        Self {
            pid: Pid::new(&stack.vehicle, stack.pid),
            reference: ReferenceGenerator::new(stack.reference, &Vector6::zeros(), 0.0),
            vehicle: stack.vehicle,
            actuation: stack.actuation,
            mpc: stack.mpc,
            active,
            horizon,
            applied_n: Vector8::zeros(),
            effectiveness,
            dt_s,
        }
    }

    /// The MPC's effectiveness estimate κ̂ (surge and sway, heave, yaw), when on.
    pub fn effectiveness(&self) -> Option<[f64; 3]> {
        self.effectiveness.as_ref().map(Effectiveness::kappa)
    }

    /// The oscillation guard's factor per wrench DOF (it lives with the effectiveness estimate).
    pub fn chatter_factor(&self) -> Option<Vector6<f64>> {
        self.effectiveness
            .as_ref()
            .map(Effectiveness::chatter_factor)
    }

    /// Forgets the effectiveness estimate's last step (a cycle it must not learn across).
    fn interrupt_effectiveness(&mut self) {
        if let Some(e) = self.effectiveness.as_mut() {
            e.interrupt();
        }
    }

    pub fn active(&self) -> ControllerKind {
        self.active
    }

    /// The disturbance wrench the controller that drove the last cycle estimates (body frame, N and
    /// N m): the MPC's, or the PID's when it flew (as itself or as the fallback); `None` when that
    /// controller runs without an observer.
    pub fn disturbance(&self, used: Used) -> Option<Vector6<f64>> {
        match used {
            Used::Mpc | Used::MpcShifted => self
                .mpc
                .settings()
                .observer
                .enabled
                .then(|| *self.mpc.disturbance_estimate()),
            Used::Pid | Used::PidFallback => {
                self.pid.observer_active().then(|| *self.pid.disturbance())
            }
        }
    }

    /// Switch the controller live; the one taking over starts fresh. Ends an identification run.
    pub fn select(&mut self, kind: ControllerKind) {
        self.end_identification();
        if kind != self.active {
            self.active = kind;
            self.interrupt_effectiveness();
            self.pid.reset();
            self.mpc.reset();
        }
    }

    /// An identification run (`rovctl identify --excite`): the PID flies, without its disturbance
    /// observer, until [`Controllers::select`] or [`Controllers::end_identification`]. A fit of
    /// thrust against motion on a loop that feeds its sensors' noise back into the thrust, and makes
    /// the plant answer like the model, is biased (in process, the Wu 2018 plant's sway mass came out
    /// 21.0 kg for 24.2 with the observer on).
    pub fn select_for_identification(&mut self) {
        self.select(ControllerKind::Pid);
        self.pid.suspend_observer(true);
    }

    /// Back to the controllers as configured; whether an identification run was on.
    pub fn end_identification(&mut self) -> bool {
        let was = self.identification();
        self.pid.suspend_observer(false);
        was
    }

    /// Whether an identification run is on (the PID's observer suspended).
    pub fn identification(&self) -> bool {
        self.pid.observer_suspended()
    }

    /// New PID settings (gains changed by the operator); the integrators restart.
    pub fn set_pid(&mut self, settings: PidSettings) {
        let identification = self.identification();
        self.pid = Pid::new(&self.vehicle, settings);
        self.pid.suspend_observer(identification);
    }

    pub fn pid_settings(&self) -> &PidSettings {
        self.pid.settings()
    }

    /// The T200 tables' voltage range (V): the curves are valid only inside it.
    pub fn voltage_range_v(&self) -> (f64, f64) {
        let v = self.actuation.curves.voltages_v();
        (v[0], v[v.len() - 1])
    }

    pub fn mpc(&self) -> &Mpc {
        &self.mpc
    }

    /// Start from rest at the pose `eta` at `t_s`: forget integrators, the stored MPC solution and the
    /// old plan. Called when the thrusters are handed to the controllers.
    pub fn engage(&mut self, eta: &Vector6<f64>, t_s: f64) {
        self.pid.reset();
        self.mpc.reset();
        self.applied_n = Vector8::zeros();
        self.reference.hold(eta, t_s);
    }

    /// Plan a move to `target` from wherever the reference is at `t_s`.
    pub fn goto(&mut self, target: &Setpoint, t_s: f64) -> Result<(), ReferenceError> {
        self.reference.goto(target, t_s)
    }

    /// Take a streamed setpoint (a pose with its NED velocity and yaw rate).
    pub fn stream(
        &mut self,
        target: &Setpoint,
        rates: &Rates,
        t_s: f64,
    ) -> Result<(), ReferenceError> {
        self.reference
            .stream(target, &v_ned(rates), rates.yaw_rate_rad_s, t_s)
    }

    /// Whether a streamed setpoint's velocity is within the reference's limits.
    pub fn check_stream(&self, rates: &Rates) -> Result<(), ReferenceError> {
        self.reference
            .check_stream(&v_ned(rates), rates.yaw_rate_rad_s)
    }

    /// The final pose of the present plan.
    pub fn goal(&self) -> Setpoint {
        self.reference.goal()
    }

    /// The thrusters went neutral without us: nothing was applied.
    pub fn idle(&mut self) {
        self.applied_n = Vector8::zeros();
        self.interrupt_effectiveness();
        self.pid.skip();
    }

    /// One control step at `t_s` on the estimate `est` at battery voltage `voltage_v`.
    pub fn step(&mut self, est: &Estimate, t_s: f64, voltage_v: f64) -> StepOutput {
        let x = controlled_state(est);
        let mut r0 = self.reference.sample(t_s);
        mask_reference(&mut r0, &x, est);
        let err_m = position_error_m(&x, &r0, est);
        let inputs_finite = x.iter().all(|v| v.is_finite())
            && r0.eta.iter().all(|v| v.is_finite())
            && r0.nu.iter().all(|v| v.is_finite())
            && voltage_v.is_finite();
        if !inputs_finite {
            self.applied_n = Vector8::zeros();
            self.interrupt_effectiveness();
            self.pid.skip();
            return neutral_output(r0, err_m);
        }
        let (output, used, solve_ms) = match self.active {
            ControllerKind::Pid => (None, Used::Pid, None),
            ControllerKind::Mpc => self.mpc_step(&x, est, t_s, voltage_v),
        };
        let (tau, forces_n, pwm_us, used) = match output {
            Some(out) => {
                // The MPC drives this cycle: the PID's observer must not take it for its own.
                self.pid.skip();
                let (forces, pwm) = self.actuate_mpc(&out, &x, est, &r0, voltage_v);
                (out.tau, forces, pwm, used)
            }
            None => {
                let out = self.pid.output(&x, &r0);
                let (allocation, pwm) = self.actuate_pid(&out.tau, &x, est, &r0, voltage_v);
                self.pid.advance(&allocation, self.dt_s);
                let used = if self.active == ControllerKind::Mpc {
                    Used::PidFallback
                } else {
                    Used::Pid
                };
                (out.tau, allocation.forces_n, pwm, used)
            }
        };
        let finite = tau.iter().all(|v| v.is_finite()) && forces_n.iter().all(|v| v.is_finite());
        if !finite {
            self.applied_n = Vector8::zeros();
            self.interrupt_effectiveness();
            self.pid.skip();
            return neutral_output(r0, err_m);
        }
        self.applied_n = forces_n;
        StepOutput {
            pwm_us,
            tau,
            forces_n,
            reference: r0,
            used,
            solve_ms,
            finite,
            err_m,
        }
    }

    /// The MPC's output for this cycle, or `None` (fall back to the PID).
    fn mpc_step(
        &mut self,
        x: &State,
        est: &Estimate,
        t_s: f64,
        voltage_v: f64,
    ) -> (Option<ControlOutput>, Used, Option<f64>) {
        let dt = self.mpc.settings().dt_s;
        self.reference.sample_horizon(t_s, dt, &mut self.horizon);
        for r in self.horizon.iter_mut() {
            mask_reference(r, x, est);
        }
        let table = self.actuation.limits(voltage_v);
        let limits = self
            .effectiveness
            .as_ref()
            .map_or(table, |e| e.model_limits(&table));
        let outcome = self.mpc.step(x, &self.horizon, &limits, &self.applied_n);
        let solve_ms = (outcome.report.solve_time_s.is_finite()
            && outcome.report.solve_time_s > 0.0)
            .then_some(outcome.report.solve_time_s * 1e3);
        match outcome.command {
            MpcCommand::Fresh(out) => (Some(out), Used::Mpc, solve_ms),
            MpcCommand::Shifted { output, .. } => (Some(output), Used::MpcShifted, solve_ms),
            MpcCommand::Fallback(_) => (None, Used::PidFallback, solve_ms),
        }
    }

    /// The PID's wrench to PWM: allocated in the model's newtons within the tables' limits × κ̂ and
    /// scaled to the tables by the effectiveness estimate when the PID's settings say so (control.toml
    /// `[pid] effectiveness`; not during an identification run); else through the tables as they are.
    fn actuate_pid(
        &mut self,
        tau: &Vector6<f64>,
        x: &State,
        est: &Estimate,
        r0: &RefPoint,
        voltage_v: f64,
    ) -> (Allocation, [u16; 8]) {
        let scaled = self.pid.settings().effectiveness && !self.identification();
        let Some(e) = self.effectiveness.as_ref().filter(|_| scaled) else {
            self.interrupt_effectiveness();
            let cmd = self.actuation.command(tau, voltage_v);
            return (cmd.allocation, cmd.pwm_us);
        };
        let limits = e.model_limits(&self.actuation.limits(voltage_v));
        let allocation = self.actuation.allocator.allocate(tau, &limits);
        let table = self.table_forces_learning(&allocation.forces_n, x, est, r0);
        (allocation, self.actuation.pwm_for_forces(&table, voltage_v))
    }

    /// The MPC's forces (already feasible) to PWM through the effectiveness estimate, or its wrench
    /// through the allocator.
    fn actuate_mpc(
        &mut self,
        out: &ControlOutput,
        x: &State,
        est: &Estimate,
        r0: &RefPoint,
        voltage_v: f64,
    ) -> (Vector8, [u16; 8]) {
        let Some(f) = out.forces_n else {
            self.interrupt_effectiveness();
            let cmd = self.actuation.command(&out.tau, voltage_v);
            return (cmd.allocation.forces_n, cmd.pwm_us);
        };
        let table = self.table_forces_learning(&f, x, est, r0);
        (f, self.actuation.pwm_for_forces(&table, voltage_v))
    }

    /// Forces in the model's newtons → what to ask the tables for (κ̂⁻¹ of them); the estimate learns
    /// from this step when the estimate has every DOF it regresses, and forgets the step otherwise.
    /// Without an estimate the forces are the tables' already.
    fn table_forces_learning(
        &mut self,
        model_n: &Vector8,
        x: &State,
        est: &Estimate,
        r0: &RefPoint,
    ) -> Vector8 {
        let Some(e) = self.effectiveness.as_mut() else {
            return *model_n;
        };
        let table = e.table_forces(model_n);
        if est.valid.horizontal_position() && est.valid.depth() && est.valid.attitude() {
            e.update(x, &r0.nu, &table);
        } else {
            e.interrupt();
        }
        if let Some(trip) = e.take_chatter_trip() {
            // rare (a few times a dive at most): the one formatted line is not a per-cycle cost
            tracing::warn!(
                "{} loop chattered at {:.1} Hz: its thrust is now divided by {:.2} (oscillation guard, mpc.toml [chatter])",
                DOF_NAMES[trip.dof],
                trip.frequency_hz,
                trip.factor
            );
        }
        table
    }
}

fn neutral_output(reference: RefPoint, err_m: f64) -> StepOutput {
    StepOutput {
        pwm_us: ALL_NEUTRAL_US,
        tau: Vector6::zeros(),
        forces_n: Vector8::zeros(),
        reference,
        used: Used::Pid,
        solve_ms: None,
        finite: false,
        err_m,
    }
}

/// The state the controllers see: velocities the estimate cannot vouch for are taken as zero (no
/// damping against a phantom velocity).
pub fn controlled_state(est: &Estimate) -> State {
    let mut x = est.x;
    for i in 0..6 {
        if !est.valid.nu[i] {
            x[i] = 0.0;
        }
    }
    x
}

/// Without a horizontal position the reference's x, y follow the estimate (zero error, no horizontal
/// feed-forward): the loop holds depth and heading only.
pub fn mask_reference(r: &mut RefPoint, x: &State, est: &Estimate) {
    if !est.valid.horizontal_position() {
        let eta = model::eta(x);
        r.eta[0] = eta[0];
        r.eta[1] = eta[1];
        r.nu[0] = 0.0;
        r.nu[1] = 0.0;
    }
}

/// ‖p_ref − p̂‖ over the valid position DOFs (m).
pub fn position_error_m(x: &State, r: &RefPoint, est: &Estimate) -> f64 {
    let eta = model::eta(x);
    let dz = if est.valid.depth() {
        r.eta[2] - eta[2]
    } else {
        0.0
    };
    let (dx, dy) = if est.valid.horizontal_position() {
        (r.eta[0] - eta[0], r.eta[1] - eta[1])
    } else {
        (0.0, 0.0)
    };
    (dx * dx + dy * dy + dz * dz).sqrt()
}

/// A streamed setpoint's NED velocity (m/s).
fn v_ned(r: &Rates) -> Vector3<f64> {
    Vector3::new(r.north_m_s, r.east_m_s, r.down_m_s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::daemon::{load, Overrides};
    use crate::estimate::{HorizontalFrame, PerSensor, ValidDofs};

    fn controllers(kind: ControllerKind) -> Controllers {
        let cfg = load(None, &Overrides::default()).unwrap();
        let stack = super::super::stack::build(&cfg).unwrap();
        Controllers::new(stack, kind, 1.0 / cfg.rate_hz)
    }

    fn estimate_at(eta: [f64; 6], valid: ValidDofs) -> Estimate {
        let mut x = State::zeros();
        for i in 0..6 {
            x[6 + i] = eta[i];
        }
        Estimate {
            t_s: 0.0,
            x,
            variance: State::from_element(1e-4),
            valid,
            age_s: PerSensor::default(),
            fresh: PerSensor::default(),
            altitude_m: None,
            surface_pressure_pa: Some(101_325.0),
            horizontal_frame: HorizontalFrame::LocalPosition,
            xy_resets: 0,
        }
    }

    const ALL: ValidDofs = ValidDofs {
        eta: [true; 6],
        nu: [true; 6],
    };

    /// Net vertical force (N, NED: positive down) of the thrusters for a PWM vector, from the T200
    /// curves and the geometry: an independent path from PWM back to the wrench.
    fn heave_force_n(c: &Controllers, pwm: &[u16; 8], voltage_v: f64) -> f64 {
        let f = Vector8::from_fn(|k, _| c.actuation.curves.force_n(f64::from(pwm[k]), voltage_v));
        (c.actuation.allocator.b * f)[2]
    }

    #[test]
    fn both_controllers_push_down_towards_a_deeper_setpoint() {
        for kind in [ControllerKind::Pid, ControllerKind::Mpc] {
            let mut c = controllers(kind);
            let est = estimate_at([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], ALL);
            c.engage(&model::eta(&est.x), 0.0);
            c.goto(
                &Setpoint {
                    x_m: 0.0,
                    y_m: 0.0,
                    z_m: 2.0,
                    yaw_rad: 0.0,
                },
                0.0,
            )
            .unwrap();
            // Two seconds into the move the reference is below the vehicle.
            let out = c.step(&est, 2.0, 16.0);
            assert!(out.finite, "{kind:?}");
            assert!(out.reference.eta[2] > 1.0);
            assert!(
                heave_force_n(&c, &out.pwm_us, 16.0) > 0.0,
                "{kind:?}: {:?}",
                out.pwm_us
            );
            assert!(out.pwm_us.iter().all(|p| (1100..=1900).contains(p)));
        }
    }

    /// Net wrench of the thrusters for a PWM vector: T200 curves then B (independent of the controller).
    fn wrench_of_pwm(c: &Controllers, pwm: &[u16; 8], voltage_v: f64) -> Vector6<f64> {
        let f = Vector8::from_fn(|k, _| c.actuation.curves.force_n(f64::from(pwm[k]), voltage_v));
        c.actuation.allocator.b * f
    }

    /// Thruster order and signs on the daemon's MPC path: a vehicle rolled or pitched away from level
    /// is pushed back (moment of the PWMs, through the T200 curves and B, opposes the angle), as the
    /// PID does. A sign or channel-order slip between the MPC's B and the PWM channels would push
    /// it further over (the roll runaway once seen with τ_K > 0).
    #[test]
    fn both_controllers_right_a_tilted_vehicle() {
        for kind in [ControllerKind::Pid, ControllerKind::Mpc] {
            for (axis, angle) in [(3, 0.2), (3, -0.2), (4, 0.2), (4, -0.2)] {
                let mut c = controllers(kind);
                let mut eta = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
                c.engage(&Vector6::from_row_slice(&eta), 0.0);
                eta[axis] = angle;
                let est = estimate_at(eta, ALL);
                let out = c.step(&est, 0.05, 16.0);
                assert!(out.finite, "{kind:?}");
                let w = wrench_of_pwm(&c, &out.pwm_us, 16.0);
                assert!(
                    w[axis] * angle < 0.0,
                    "{kind:?}: angle {angle} rad on axis {axis}: moment {:.3} N m, pwm {:?}",
                    w[axis],
                    out.pwm_us
                );
            }
        }
    }

    #[test]
    fn invalid_horizontal_position_is_not_controlled() {
        let mut c = controllers(ControllerKind::Pid);
        let valid = ValidDofs {
            eta: [false, false, true, true, true, true],
            nu: [false, false, true, true, true, true],
        };
        // Far from the goal horizontally, at the goal depth and heading.
        let est = estimate_at([5.0, -3.0, 1.0, 0.0, 0.0, 0.0], valid);
        c.engage(&Vector6::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0), 0.0);
        let out = c.step(&est, 1.0, 16.0);
        assert!(out.finite);
        assert_eq!(out.err_m, 0.0);
        assert!(
            out.tau[0].abs() < 1e-9 && out.tau[1].abs() < 1e-9,
            "{}",
            out.tau
        );
    }

    /// The PID's forces go through the effectiveness estimate: with the heave factor known to be 2
    /// (and not learning) the thrusters are asked, through the T200 curves and B, for half the heave
    /// force the PID wants; with the setting off, or during an identification run, for all of it.
    #[test]
    fn the_pids_heave_force_is_scaled_by_the_effectiveness_factor() {
        let heave_ratio = |scaled: bool, identification: bool| {
            let cfg = load(None, &Overrides::default()).unwrap();
            let mut stack = super::super::stack::build(&cfg).unwrap();
            stack.pid.effectiveness = scaled;
            stack.mpc_settings.effectiveness.initial = [1.0, 2.0, 1.0];
            stack.mpc_settings.effectiveness.learn = [false; 3];
            let mut c = Controllers::new(stack, ControllerKind::Pid, 1.0 / cfg.rate_hz);
            if identification {
                c.select_for_identification();
            }
            let est = estimate_at([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], ALL);
            c.engage(&Vector6::new(0.0, 0.0, 1.3, 0.0, 0.0, 0.0), 0.0);
            let out = c.step(&est, 0.05, 16.0);
            assert!(out.finite);
            assert!(out.tau[2] > 5.0, "the PID pushes down: {}", out.tau);
            heave_force_n(&c, &out.pwm_us, 16.0) / out.tau[2]
        };
        let scaled = heave_ratio(true, false);
        assert!((scaled - 0.5).abs() < 0.03, "{scaled}");
        for (s, i) in [(false, false), (true, true)] {
            let tables = heave_ratio(s, i);
            assert!(
                (tables - 1.0).abs() < 0.03,
                "scaled {s}, identification {i}: {tables}"
            );
        }
    }

    #[test]
    fn non_finite_voltage_is_neutral_and_flagged() {
        let mut c = controllers(ControllerKind::Pid);
        let est = estimate_at([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], ALL);
        c.engage(&model::eta(&est.x), 0.0);
        let out = c.step(&est, 0.5, f64::NAN);
        assert!(!out.finite);
        assert_eq!(out.pwm_us, ALL_NEUTRAL_US);
    }
}
