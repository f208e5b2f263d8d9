//! The sixteen servo outputs, each computed from its SERVOn_FUNCTION as ArduSub does.
//!
//! | function | output |
//! |---|---|
//! | 0 disabled | no pulse (0), or the last `MAV_CMD_DO_SET_SERVO` value |
//! | 1 RCPassThru | raw RC input n |
//! | 33..40 Motor1..8 | ArduSub's Vectored_6DOF mixer, 1500 while disarmed |
//! | 51..66 RCIN1..16 | raw RC input k, **armed or not, no scaling, no timeout of its own** |
//! | 94..101 Script1..8 | the deadman script's hold, else SERVOn_TRIM; no pulse without scripting |
//! | 134 / 135 / 136 | SERVOn_MIN / TRIM / MAX |
//! | anything else | no pulse (0): not emulated |
//!
//! **Passthrough hazard.** RCIN outputs copy the RC input, and with no RC receiver the input keeps the last
//! override after RC_OVERRIDE_TIME (see `rc`): a passthrough output keeps driving its thruster at the last
//! PWM indefinitely when the sender stops. Disarming does not gate it either. The plant reproduces this on
//! purpose; a companion must send neutral itself on every exit path.
//!
//! **Motors.** Channel map as ArduSub's RCMAP defaults: 1 pitch, 2 roll, 3 throttle, 4 yaw, 5 forward,
//! 6 lateral. Each input is normalised as `RC_Channel::norm_input` with RCn_MIN/TRIM/MAX = 1100/1500/1900
//! (no dead zone). AP_Motors6DOF's vectored mixer sums roll/pitch/throttle for the verticals and
//! yaw/forward/lateral for the horizontals, scales each group down so its largest term is at most 1,
//! applies MOT_n_DIRECTION, clamps to ±1 and outputs 1500 + 400·thrust µs (1100..1900).
//!
//! **Deadman script** (the project's Lua script, see `ardusub-interface.md`): every RC_CHANNELS_OVERRIDE
//! from the GCS system id *and* the daemon's component id queues, per channel k = 1..8 whose field is not 0
//! or 65535, a PWM for the output whose function is Script k. When the script next runs (every
//! `script_period_s`) it holds that output at clamp(pwm, 1100, 1900) for `deadman_hold_s`, or at 1500 while
//! disarmed. When the hold runs out the output returns to its Script value 0 = SERVOn_TRIM. Scripting runs
//! only if SCR_ENABLE was 1 at boot and the script is installed; otherwise Script outputs emit no pulse (0),
//! as measured on ArduSub SITL.

use super::params::{function, ParamTable, N_MOTORS, N_SERVOS};
use super::rc::RcInput;
use crate::actuation::{NEUTRAL_PWM_US, PWM_MAX_US, PWM_MIN_US};

/// Script outputs the deadman drives (Script1..8).
pub const N_SCRIPT: usize = 8;

/// Vectored_6DOF factors (AP_Motors6DOF), one row per motor: roll, pitch, yaw, throttle, forward, lateral.
pub const VECTORED_6DOF: [[f64; 6]; N_MOTORS] = [
    [0.0, 0.0, 1.0, 0.0, -1.0, 1.0],
    [0.0, 0.0, -1.0, 0.0, -1.0, -1.0],
    [0.0, 0.0, -1.0, 0.0, 1.0, 1.0],
    [0.0, 0.0, 1.0, 0.0, 1.0, -1.0],
    [1.0, -1.0, 0.0, -1.0, 0.0, 0.0],
    [-1.0, -1.0, 0.0, -1.0, 0.0, 0.0],
    [1.0, 1.0, 0.0, -1.0, 0.0, 0.0],
    [-1.0, 1.0, 0.0, -1.0, 0.0, 0.0],
];

/// RC channel (1-based) of each mixer input: roll, pitch, yaw, throttle, forward, lateral (RCMAP defaults).
pub const RCMAP: [usize; 6] = [2, 1, 4, 3, 5, 6];

/// RCn_MIN / RCn_TRIM / RCn_MAX ArduSub uses for the pilot channels (µs).
const RC_MIN_US: f64 = 1100.0;
const RC_TRIM_US: f64 = 1500.0;
const RC_MAX_US: f64 = 1900.0;
/// AP_Motors: PWM per unit thrust around neutral (µs).
const MOTOR_PWM_SPAN_US: f64 = 400.0;

/// `RC_Channel::norm_input`: raw µs → −1..1 around trim. A channel that never had input reads as neutral.
pub fn norm_input(radio_in_us: u16) -> f64 {
    if radio_in_us == 0 {
        return 0.0;
    }
    let v = radio_in_us as f64;
    let n = if v < RC_TRIM_US {
        (v - RC_TRIM_US) / (RC_TRIM_US - RC_MIN_US)
    } else {
        (v - RC_TRIM_US) / (RC_MAX_US - RC_TRIM_US)
    };
    n.clamp(-1.0, 1.0)
}

/// AP_Motors6DOF's vectored mixer: pilot inputs (roll, pitch, yaw, throttle, forward, lateral in −1..1)
/// and MOT_n_DIRECTION → per-motor thrust in −1..1.
pub fn vectored_6dof(inputs: &[f64; 6], directions: &[f64; N_MOTORS]) -> [f64; N_MOTORS] {
    let [roll, pitch, yaw, throttle, forward, lateral] = *inputs;
    let mut rpt = [0.0; N_MOTORS];
    let mut yfl = [0.0; N_MOTORS];
    // Initialised to 1 so the groups are only scaled down when they saturate.
    let (mut rpt_max, mut yfl_max) = (1.0f64, 1.0f64);
    for (i, f) in VECTORED_6DOF.iter().enumerate() {
        rpt[i] = roll * f[0] + pitch * f[1] + throttle * f[3];
        yfl[i] = yaw * f[2] + forward * f[4] + lateral * f[5];
        rpt_max = rpt_max.max(rpt[i].abs());
        yfl_max = yfl_max.max(yfl[i].abs());
    }
    let mut out = [0.0; N_MOTORS];
    for i in 0..N_MOTORS {
        out[i] = (directions[i] * (rpt[i] / rpt_max + yfl[i] / yfl_max)).clamp(-1.0, 1.0);
    }
    out
}

/// AP_Motors6DOF thrust → PWM.
pub fn motor_pwm_us(thrust: f64) -> u16 {
    (NEUTRAL_PWM_US as f64 + MOTOR_PWM_SPAN_US * thrust)
        .round()
        .clamp(PWM_MIN_US as f64, PWM_MAX_US as f64) as u16
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Hold {
    pwm_us: u16,
    until_us: u64,
}

/// The deadman Lua script's state.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Script {
    /// Scripting enabled at boot and the script installed.
    pub running: bool,
    holds: [Hold; N_SCRIPT],
    pending: [Option<u16>; N_SCRIPT],
    next_run_us: u64,
}

impl Script {
    /// Boot: running or not, no holds.
    pub fn boot(&mut self, running: bool, now_us: u64) {
        *self = Script {
            running,
            next_run_us: now_us,
            ..Script::default()
        };
    }

    /// Queues the first eight override fields for the next run (0 and 65535 mean "no command").
    pub fn queue(&mut self, first8: &[u16]) {
        if !self.running {
            return;
        }
        for (slot, &v) in self.pending.iter_mut().zip(first8) {
            if v != 0 && v != u16::MAX {
                *slot = Some(v);
            }
        }
    }

    /// One pass of the script's loop if it is due.
    pub fn run(&mut self, now_us: u64, armed: bool, hold_us: u64, period_us: u64) {
        if !self.running || now_us < self.next_run_us {
            return;
        }
        self.next_run_us = if period_us == 0 {
            now_us
        } else {
            self.next_run_us + period_us * (1 + (now_us - self.next_run_us) / period_us)
        };
        for (hold, pending) in self.holds.iter_mut().zip(&mut self.pending) {
            if let Some(v) = pending.take() {
                let pwm_us = if armed {
                    v.clamp(PWM_MIN_US, PWM_MAX_US)
                } else {
                    NEUTRAL_PWM_US
                };
                *hold = Hold {
                    pwm_us,
                    until_us: now_us + hold_us,
                };
            } else if !armed && hold.until_us > now_us {
                hold.pwm_us = NEUTRAL_PWM_US;
            }
        }
    }

    /// The held PWM of Script k (1-based) at `now_us`, if a hold is in force.
    pub fn held(&self, k: usize, now_us: u64) -> Option<u16> {
        let h = self.holds.get(k.wrapping_sub(1))?;
        (now_us < h.until_us).then_some(h.pwm_us)
    }
}

/// What the output stage reads besides the parameters and RC input.
#[derive(Debug, Clone, Copy)]
pub struct OutputInputs<'a> {
    pub params: &'a ParamTable,
    pub rc: &'a RcInput,
    pub armed: bool,
    /// The autopilot is rebooting: nothing is driven.
    pub rebooting: bool,
    pub now_us: u64,
}

/// The output stage: last computed PWMs, DO_SET_SERVO values and the deadman script.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Outputs {
    pwm_us: [u16; N_SERVOS],
    set_servo_us: [u16; N_SERVOS],
    pub script: Script,
}

impl Outputs {
    /// PWM on each output after the last [`Outputs::compute`] (0 = no pulse).
    pub fn pwm_us(&self) -> &[u16; N_SERVOS] {
        &self.pwm_us
    }

    /// Power-on: no pulses, no DO_SET_SERVO values, scripting as given.
    pub fn boot(&mut self, scripting: bool, now_us: u64) {
        self.pwm_us = [0; N_SERVOS];
        self.set_servo_us = [0; N_SERVOS];
        self.script.boot(scripting, now_us);
    }

    /// `MAV_CMD_DO_SET_SERVO`: allowed on functions 0, 1 and 51..66 (ArduPilot). On a passthrough output
    /// the value is overwritten by the RC input on the next update.
    pub fn do_set_servo(&mut self, params: &ParamTable, servo: usize, pwm_us: u16) -> bool {
        if !(1..=N_SERVOS).contains(&servo) {
            return false;
        }
        let f = params.int(params.ix.servo_function[servo - 1]);
        let allowed = f == function::DISABLED
            || f == function::RC_PASSTHRU
            || (function::RCIN1..=function::RCIN16).contains(&f);
        if allowed {
            self.set_servo_us[servo - 1] = pwm_us;
        }
        allowed
    }

    /// Computes every output for this instant.
    pub fn compute(&mut self, x: &OutputInputs) {
        if x.rebooting {
            self.pwm_us = [0; N_SERVOS];
            return;
        }
        let p = x.params;
        let motors = self.motor_outputs(x);
        for n in 0..N_SERVOS {
            let f = p.int(p.ix.servo_function[n]);
            self.pwm_us[n] = match f {
                function::DISABLED => self.set_servo_us[n],
                function::RC_PASSTHRU => x.rc.radio_in(n + 1),
                function::MOTOR1..=function::MOTOR8 => motors[(f - function::MOTOR1) as usize],
                function::RCIN1..=function::RCIN16 => {
                    x.rc.radio_in((f - function::RCIN1) as usize + 1)
                }
                function::SCRIPT1..=function::SCRIPT8 => {
                    let k = (f - function::SCRIPT1) as usize + 1;
                    if self.script.running {
                        self.script
                            .held(k, x.now_us)
                            .unwrap_or(p.value(p.ix.servo_trim[n]) as u16)
                    } else {
                        0
                    }
                }
                function::MIN => p.value(p.ix.servo_min[n]) as u16,
                function::TRIM => p.value(p.ix.servo_trim[n]) as u16,
                function::MAX => p.value(p.ix.servo_max[n]) as u16,
                _ => 0,
            };
        }
    }

    /// Motor1..8 PWMs: the mixer on the pilot channels when armed, 1500 when disarmed.
    fn motor_outputs(&self, x: &OutputInputs) -> [u16; N_MOTORS] {
        if !x.armed {
            return [NEUTRAL_PWM_US; N_MOTORS];
        }
        let inputs = RCMAP.map(|ch| norm_input(x.rc.radio_in(ch)));
        let p = x.params;
        let directions = p.ix.mot_direction.map(|i| p.value(i) as f64);
        vectored_6dof(&inputs, &directions).map(motor_pwm_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONES: [f64; 8] = [1.0; 8];

    #[test]
    fn norm_input_is_linear_around_trim() {
        assert_eq!(norm_input(1500), 0.0);
        assert_eq!(norm_input(1900), 1.0);
        assert_eq!(norm_input(1100), -1.0);
        assert!((norm_input(1700) - 0.5).abs() < 1e-12);
        assert_eq!(norm_input(2100), 1.0);
    }

    #[test]
    fn pure_throttle_drives_only_the_verticals() {
        // Throttle +0.5: motors 5..8 have throttle factor -1 → thrust -0.5 → 1300 µs.
        let t = vectored_6dof(&[0.0, 0.0, 0.0, 0.5, 0.0, 0.0], &ONES);
        assert_eq!(
            t.map(motor_pwm_us),
            [1500, 1500, 1500, 1500, 1300, 1300, 1300, 1300]
        );
    }

    #[test]
    fn forward_and_yaw_follow_the_factor_table() {
        let t = vectored_6dof(&[0.0, 0.0, 0.0, 0.0, 0.25, 0.0], &ONES);
        assert_eq!(&t[..4], &[-0.25, -0.25, 0.25, 0.25]);
        let t = vectored_6dof(&[0.0, 0.0, 0.25, 0.0, 0.0, 0.0], &ONES);
        assert_eq!(&t[..4], &[0.25, -0.25, -0.25, 0.25]);
    }

    #[test]
    fn saturated_group_is_scaled_not_clipped() {
        // Full forward + full lateral: motor 1 sums -1 + 1 = 0, motor 2 sums -2: group max 2 → halves.
        let t = vectored_6dof(&[0.0, 0.0, 0.0, 0.0, 1.0, 1.0], &ONES);
        assert_eq!(&t[..4], &[0.0, -1.0, 1.0, 0.0]);
        let t = vectored_6dof(&[0.0, 0.0, 0.5, 0.0, 1.0, 0.0], &ONES);
        // yfl = [-0.5, -1.5, 0.5, 1.5] / 1.5
        assert!((t[0] + 1.0 / 3.0).abs() < 1e-12 && (t[1] + 1.0).abs() < 1e-12);
    }

    #[test]
    fn direction_reverses_a_motor() {
        let mut dirs = ONES;
        dirs[4] = -1.0;
        let t = vectored_6dof(&[0.0, 0.0, 0.0, 0.5, 0.0, 0.0], &dirs);
        assert_eq!(t[4], 0.5);
        assert_eq!(t[5], -0.5);
    }

    #[test]
    fn script_holds_for_the_hold_time_and_clamps() {
        let mut s = Script::default();
        s.boot(true, 0);
        s.queue(&[2000, 1600, 0, 65535, 1000, 1500, 1500, 1500]);
        s.run(0, true, 250_000, 20_000);
        assert_eq!(s.held(1, 1), Some(1900));
        assert_eq!(s.held(2, 1), Some(1600));
        assert_eq!(s.held(3, 1), None);
        assert_eq!(s.held(4, 1), None);
        assert_eq!(s.held(5, 1), Some(1100));
        assert_eq!(s.held(2, 249_999), Some(1600));
        assert_eq!(s.held(2, 250_000), None);
    }

    #[test]
    fn script_forces_neutral_while_disarmed_and_ignores_when_not_running() {
        let mut s = Script::default();
        s.boot(true, 0);
        s.queue(&[1800; 8]);
        s.run(0, false, 250_000, 20_000);
        assert_eq!(s.held(1, 1), Some(1500));
        s.queue(&[1800; 8]);
        s.run(20_000, true, 250_000, 20_000);
        assert_eq!(s.held(1, 20_001), Some(1800));
        s.run(40_000, false, 250_000, 20_000);
        assert_eq!(s.held(1, 40_001), Some(1500));
        let mut off = Script::default();
        off.boot(false, 0);
        off.queue(&[1800; 8]);
        off.run(0, true, 250_000, 20_000);
        assert_eq!(off.held(1, 1), None);
    }

    #[test]
    fn script_applies_queued_values_only_when_it_runs() {
        let mut s = Script::default();
        s.boot(true, 0);
        s.run(0, true, 250_000, 20_000);
        s.queue(&[1700; 8]);
        s.run(10_000, true, 250_000, 20_000);
        assert_eq!(s.held(1, 10_000), None);
        s.run(20_000, true, 250_000, 20_000);
        assert_eq!(s.held(1, 20_000), Some(1700));
    }
}
