//! The engagement and failsafe state machine, as a pure function of what the loop observed this tick.
//!
//! The thrusters follow the controller only in [`Mode::Engaged`] (and for a bounded time in
//! [`Mode::OperatorLost`] when the configured action is to hold). Every other mode sends neutral
//! (1500 µs). Faults latch: once the loop has gone neutral for a fault it stays neutral until the
//! operator explicitly engages again (hold or goto), so a vehicle never starts moving by itself because
//! a sensor came back. Disarming clears the setpoint for the same reason.
//!
//! Time comes in as a value (monotonic seconds), so every transition is tested without a clock.

use std::fmt;

/// What the operator link asked for, at most one per tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperatorIntent {
    /// A setpoint (goto) or hold-here was accepted: engage.
    Engage,
    /// Release control: neutral.
    Release,
}

/// What the operator wants when its heartbeat is lost while engaged.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OperatorLostAction {
    /// Keep holding the active setpoint for `hold_s`, then neutral.
    Hold,
    /// Neutral at once: the positively buoyant vehicle surfaces.
    Neutral,
}

/// Limits the supervisor enforces (from `[failsafe]` in the daemon config).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailsafeLimits {
    /// ATTITUDE and depth must be younger than this to stay engaged (s).
    pub telemetry_max_age_s: f64,
    /// Operator heartbeat older than this counts as lost (s). `f64::INFINITY` disables the check.
    pub operator_timeout_s: f64,
    pub operator_lost_action: OperatorLostAction,
    /// How long to hold after the operator was lost before going neutral (s).
    pub operator_lost_hold_s: f64,
    /// Autopilot heartbeat older than this is a link loss (s).
    pub autopilot_timeout_s: f64,
    /// SERVO_OUTPUT_RAW reports that disagree with what we sent, among the last
    /// `servo_mismatch_window`, that make a fault.
    pub servo_mismatch_limit: u32,
    /// Reports the count is taken over (for the fault's text; the daemon's output monitor counts).
    pub servo_mismatch_window: u32,
    /// |roll| or |pitch| beyond this while driving the thrusters is a control divergence (rad)...
    pub max_tilt_rad: f64,
    /// ...once it has lasted this long (s): a wave or a bump passes, a runaway does not.
    pub max_tilt_s: f64,
}

/// Everything the supervisor looks at in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub now_s: f64,
    /// Age of the last autopilot heartbeat (s).
    pub autopilot_age_s: f64,
    pub armed: bool,
    /// Age of the last ATTITUDE and the last depth sample (s).
    pub attitude_age_s: f64,
    pub depth_age_s: f64,
    /// The state estimate is finite.
    pub estimate_finite: bool,
    /// Age of the last operator heartbeat (s); `f64::INFINITY` if none was ever seen.
    pub operator_age_s: f64,
    pub intent: Option<OperatorIntent>,
    /// MANUAL_CONTROL with a non-neutral stick was seen this tick: the pilot takes over.
    pub pilot_active: bool,
    /// The controller produced a finite command this tick (MPC or its PID fallback).
    pub control_finite: bool,
    /// SERVO_OUTPUT_RAW reports among the last `servo_mismatch_window` that matched none of our recent
    /// overrides.
    pub servo_mismatches: u32,
    /// Estimated roll φ and pitch θ (rad).
    pub roll_rad: f64,
    pub pitch_rad: f64,
}

impl Observation {
    /// max(|φ|, |θ|) (rad); NaN if either is.
    fn tilt_rad(&self) -> f64 {
        if self.roll_rad.is_nan() || self.pitch_rad.is_nan() {
            f64::NAN
        } else {
            self.roll_rad.abs().max(self.pitch_rad.abs())
        }
    }
}

/// Why the loop went neutral on its own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    AutopilotLost {
        age_s: f64,
    },
    AttitudeStale {
        age_s: f64,
    },
    DepthStale {
        age_s: f64,
    },
    EstimateNotFinite,
    ControlNotFinite,
    OperatorLost {
        age_s: f64,
    },
    /// `reports` of the last `window` SERVO_OUTPUT_RAW reports matched none of our recent overrides.
    OutputMismatch {
        reports: u32,
        window: u32,
    },
    /// Roll or pitch beyond `max_tilt_rad` for `for_s` while driving: the control diverged.
    Tilt {
        roll_rad: f64,
        pitch_rad: f64,
        for_s: f64,
    },
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::AutopilotLost { age_s } => write!(f, "autopilot heartbeat lost ({age_s:.2} s)"),
            Fault::AttitudeStale { age_s } => write!(f, "ATTITUDE stale ({age_s:.2} s)"),
            Fault::DepthStale { age_s } => write!(f, "depth stale ({age_s:.2} s)"),
            Fault::EstimateNotFinite => write!(f, "state estimate not finite"),
            Fault::ControlNotFinite => write!(f, "controller output not finite"),
            Fault::OperatorLost { age_s } => write!(f, "operator lost ({age_s:.1} s)"),
            Fault::OutputMismatch { reports, window } => {
                write!(f, "SERVO_OUTPUT_RAW disagrees with our overrides ({reports} of the last {window} reports): someone else drives the outputs")
            }
            Fault::Tilt {
                roll_rad,
                pitch_rad,
                for_s,
            } => write!(
                f,
                "tilt: roll {:.0} deg, pitch {:.0} deg for {for_s:.1} s (control diverged?)",
                roll_rad.to_degrees(),
                pitch_rad.to_degrees()
            ),
        }
    }
}

/// The supervisor's mode. Only `Engaged` and a holding `OperatorLost` drive the thrusters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Not engaged: no setpoint, released, or disarmed.
    Idle,
    /// Following the active setpoint.
    Engaged,
    /// Engaged, operator heartbeat lost at `since_s`: holding until `since_s + hold_s`.
    OperatorLost { since_s: f64 },
    /// The pilot's joystick took over: neutral, motor functions to be restored; re-engage on command.
    Yielded,
    /// Neutral because of a fault; latched until the operator engages again.
    Faulted(Fault),
}

impl Mode {
    /// Whether the thrusters follow the controller in this mode.
    pub fn drives_thrusters(&self) -> bool {
        matches!(self, Mode::Engaged | Mode::OperatorLost { .. })
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Mode::Idle => write!(f, "idle (neutral)"),
            Mode::Engaged => write!(f, "engaged"),
            Mode::OperatorLost { .. } => write!(f, "operator lost: holding"),
            Mode::Yielded => write!(f, "yielded to pilot (neutral)"),
            Mode::Faulted(fault) => write!(f, "fault: {fault} (neutral)"),
        }
    }
}

/// The state machine.
#[derive(Debug, Clone)]
pub struct Supervisor {
    pub limits: FailsafeLimits,
    mode: Mode,
    /// When the tilt first went beyond the limit while driving (cleared when it comes back or the
    /// thrusters are not ours).
    tilt_since_s: Option<f64>,
}

impl Supervisor {
    pub fn new(limits: FailsafeLimits) -> Self {
        Self {
            limits,
            mode: Mode::Idle,
            tilt_since_s: None,
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Advances one tick; returns the new mode when it changed (the caller logs and announces it).
    pub fn tick(&mut self, obs: &Observation) -> Option<Mode> {
        self.watch_tilt(obs);
        let next = self.next_mode(obs);
        if next != self.mode {
            self.mode = next;
            Some(next)
        } else {
            None
        }
    }

    /// Times how long the tilt has been beyond the limit while the controller drives. Only while
    /// driving: a vehicle that lists while idle is not the controller's doing, and engaging it gives
    /// the controller `max_tilt_s` to right it. NaN counts as beyond (the estimate check also trips).
    fn watch_tilt(&mut self, obs: &Observation) {
        let tilt_rad = obs.tilt_rad();
        let beyond = tilt_rad.is_nan() || tilt_rad > self.limits.max_tilt_rad;
        self.tilt_since_s = if self.mode.drives_thrusters() && beyond {
            Some(self.tilt_since_s.unwrap_or(obs.now_s))
        } else {
            None
        };
    }

    fn next_mode(&self, obs: &Observation) -> Mode {
        // The pilot always wins, whatever else is going on.
        if obs.pilot_active {
            return Mode::Yielded;
        }
        let wants = match obs.intent {
            Some(OperatorIntent::Release) => return Mode::Idle,
            Some(OperatorIntent::Engage) => true,
            None => self.mode.drives_thrusters(),
        };
        if !wants {
            return self.mode;
        }
        if !obs.armed {
            return Mode::Idle;
        }
        if let Some(fault) = self.fault(obs) {
            return Mode::Faulted(fault);
        }
        if obs.intent == Some(OperatorIntent::Engage) {
            return Mode::Engaged;
        }
        self.operator_check(obs)
    }

    /// Faults that force neutral at once, in order of severity.
    fn fault(&self, obs: &Observation) -> Option<Fault> {
        let l = &self.limits;
        if !fresh(obs.autopilot_age_s, l.autopilot_timeout_s) {
            return Some(Fault::AutopilotLost {
                age_s: obs.autopilot_age_s,
            });
        }
        if !fresh(obs.attitude_age_s, l.telemetry_max_age_s) {
            return Some(Fault::AttitudeStale {
                age_s: obs.attitude_age_s,
            });
        }
        if !fresh(obs.depth_age_s, l.telemetry_max_age_s) {
            return Some(Fault::DepthStale {
                age_s: obs.depth_age_s,
            });
        }
        if !obs.estimate_finite {
            return Some(Fault::EstimateNotFinite);
        }
        if !obs.control_finite {
            return Some(Fault::ControlNotFinite);
        }
        if let Some(since_s) = self.tilt_since_s {
            let for_s = obs.now_s - since_s;
            if for_s >= l.max_tilt_s {
                return Some(Fault::Tilt {
                    roll_rad: obs.roll_rad,
                    pitch_rad: obs.pitch_rad,
                    for_s,
                });
            }
        }
        if obs.servo_mismatches >= l.servo_mismatch_limit {
            return Some(Fault::OutputMismatch {
                reports: obs.servo_mismatches,
                window: l.servo_mismatch_window,
            });
        }
        None
    }

    /// Engaged or holding: watch the operator heartbeat.
    fn operator_check(&self, obs: &Observation) -> Mode {
        let l = &self.limits;
        let lost = obs.operator_age_s > l.operator_timeout_s;
        match (self.mode, lost) {
            (_, false) => Mode::Engaged,
            (Mode::OperatorLost { since_s }, true) => {
                if obs.now_s - since_s >= l.operator_lost_hold_s {
                    Mode::Faulted(Fault::OperatorLost {
                        age_s: obs.operator_age_s,
                    })
                } else {
                    Mode::OperatorLost { since_s }
                }
            }
            (_, true) => match l.operator_lost_action {
                OperatorLostAction::Hold if l.operator_lost_hold_s > 0.0 => {
                    Mode::OperatorLost { since_s: obs.now_s }
                }
                _ => Mode::Faulted(Fault::OperatorLost {
                    age_s: obs.operator_age_s,
                }),
            },
        }
    }
}

/// An age within its limit. NaN is never fresh.
fn fresh(age_s: f64, max_s: f64) -> bool {
    age_s <= max_s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> FailsafeLimits {
        FailsafeLimits {
            telemetry_max_age_s: 0.5,
            operator_timeout_s: 5.0,
            operator_lost_action: OperatorLostAction::Hold,
            operator_lost_hold_s: 30.0,
            autopilot_timeout_s: 3.0,
            servo_mismatch_limit: 20,
            servo_mismatch_window: 40,
            max_tilt_rad: 45f64.to_radians(),
            max_tilt_s: 1.0,
        }
    }

    fn healthy(now_s: f64) -> Observation {
        Observation {
            now_s,
            autopilot_age_s: 0.1,
            armed: true,
            attitude_age_s: 0.05,
            depth_age_s: 0.1,
            estimate_finite: true,
            operator_age_s: 0.5,
            intent: None,
            pilot_active: false,
            control_finite: true,
            servo_mismatches: 0,
            roll_rad: 0.02,
            pitch_rad: -0.01,
        }
    }

    fn engaged() -> Supervisor {
        let mut s = Supervisor::new(limits());
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            ..healthy(0.0)
        });
        assert_eq!(s.mode(), Mode::Engaged);
        s
    }

    #[test]
    fn starts_idle_and_stays_idle_without_a_command() {
        let mut s = Supervisor::new(limits());
        assert_eq!(s.tick(&healthy(0.0)), None);
        assert!(!s.mode().drives_thrusters());
    }

    #[test]
    fn engage_needs_arming() {
        let mut s = Supervisor::new(limits());
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            armed: false,
            ..healthy(0.0)
        });
        assert_eq!(s.mode(), Mode::Idle);
    }

    #[test]
    fn disarm_while_engaged_goes_idle_and_does_not_resume_on_rearm() {
        let mut s = engaged();
        s.tick(&Observation {
            armed: false,
            ..healthy(1.0)
        });
        assert_eq!(s.mode(), Mode::Idle);
        s.tick(&healthy(2.0));
        assert_eq!(
            s.mode(),
            Mode::Idle,
            "re-arming alone must not move the vehicle"
        );
    }

    #[test]
    fn stale_attitude_is_a_latched_fault() {
        let mut s = engaged();
        s.tick(&Observation {
            attitude_age_s: 0.6,
            ..healthy(1.0)
        });
        assert_eq!(s.mode(), Mode::Faulted(Fault::AttitudeStale { age_s: 0.6 }));
        s.tick(&healthy(2.0));
        assert!(
            !s.mode().drives_thrusters(),
            "fresh telemetry alone does not re-engage"
        );
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            ..healthy(3.0)
        });
        assert_eq!(s.mode(), Mode::Engaged);
    }

    #[test]
    fn every_fault_source_goes_neutral() {
        let cases = [
            Observation {
                autopilot_age_s: 3.5,
                ..healthy(1.0)
            },
            Observation {
                depth_age_s: f64::INFINITY,
                ..healthy(1.0)
            },
            Observation {
                attitude_age_s: f64::NAN,
                ..healthy(1.0)
            },
            Observation {
                estimate_finite: false,
                ..healthy(1.0)
            },
            Observation {
                control_finite: false,
                ..healthy(1.0)
            },
            Observation {
                servo_mismatches: 20,
                ..healthy(1.0)
            },
        ];
        for obs in cases {
            let mut s = engaged();
            s.tick(&obs);
            assert!(
                matches!(s.mode(), Mode::Faulted(_)),
                "{obs:?} → {:?}",
                s.mode()
            );
        }
    }

    #[test]
    fn engage_refused_while_a_fault_persists() {
        let mut s = Supervisor::new(limits());
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            depth_age_s: 2.0,
            ..healthy(0.0)
        });
        assert!(matches!(s.mode(), Mode::Faulted(Fault::DepthStale { .. })));
    }

    #[test]
    fn operator_loss_holds_then_goes_neutral() {
        let mut s = engaged();
        s.tick(&Observation {
            operator_age_s: 5.5,
            ..healthy(10.0)
        });
        assert_eq!(s.mode(), Mode::OperatorLost { since_s: 10.0 });
        assert!(s.mode().drives_thrusters());
        s.tick(&Observation {
            operator_age_s: 30.0,
            ..healthy(39.9)
        });
        assert!(s.mode().drives_thrusters());
        s.tick(&Observation {
            operator_age_s: 35.5,
            ..healthy(40.0)
        });
        assert!(matches!(
            s.mode(),
            Mode::Faulted(Fault::OperatorLost { .. })
        ));
    }

    #[test]
    fn output_mismatch_faults_at_the_limit_and_names_the_window() {
        let mut s = engaged();
        s.tick(&Observation {
            servo_mismatches: 19,
            ..healthy(1.0)
        });
        assert_eq!(s.mode(), Mode::Engaged);
        s.tick(&Observation {
            servo_mismatches: 20,
            ..healthy(1.1)
        });
        let Mode::Faulted(fault) = s.mode() else {
            panic!("{:?}", s.mode())
        };
        assert_eq!(
            fault,
            Fault::OutputMismatch {
                reports: 20,
                window: 40
            }
        );
        assert!(
            fault.to_string().contains("20 of the last 40 reports"),
            "{fault}"
        );
    }

    #[test]
    fn operator_back_during_hold_resumes() {
        let mut s = engaged();
        s.tick(&Observation {
            operator_age_s: 6.0,
            ..healthy(10.0)
        });
        s.tick(&Observation {
            operator_age_s: 0.2,
            ..healthy(12.0)
        });
        assert_eq!(s.mode(), Mode::Engaged);
    }

    #[test]
    fn operator_loss_with_neutral_action_is_immediate() {
        let mut s = Supervisor::new(FailsafeLimits {
            operator_lost_action: OperatorLostAction::Neutral,
            ..limits()
        });
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            ..healthy(0.0)
        });
        s.tick(&Observation {
            operator_age_s: 5.1,
            ..healthy(1.0)
        });
        assert!(matches!(
            s.mode(),
            Mode::Faulted(Fault::OperatorLost { .. })
        ));
    }

    #[test]
    fn pilot_joystick_wins_and_needs_an_explicit_command_to_return() {
        let mut s = engaged();
        s.tick(&Observation {
            pilot_active: true,
            ..healthy(1.0)
        });
        assert_eq!(s.mode(), Mode::Yielded);
        s.tick(&healthy(2.0));
        assert_eq!(s.mode(), Mode::Yielded);
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            ..healthy(3.0)
        });
        assert_eq!(s.mode(), Mode::Engaged);
    }

    #[test]
    fn release_goes_idle_from_anywhere() {
        let mut s = engaged();
        s.tick(&Observation {
            intent: Some(OperatorIntent::Release),
            ..healthy(1.0)
        });
        assert_eq!(s.mode(), Mode::Idle);
    }

    fn tilted(now_s: f64, roll_deg: f64, pitch_deg: f64) -> Observation {
        Observation {
            roll_rad: roll_deg.to_radians(),
            pitch_rad: pitch_deg.to_radians(),
            ..healthy(now_s)
        }
    }

    #[test]
    fn sustained_tilt_goes_neutral_and_latches() {
        let mut s = engaged();
        // 50° of roll from t = 1 s: still engaged until it has lasted max_tilt_s (1 s).
        for t in [1.0, 1.5, 1.95] {
            s.tick(&tilted(t, 50.0, 0.0));
            assert_eq!(s.mode(), Mode::Engaged, "t = {t}");
        }
        s.tick(&tilted(2.0, 50.0, 0.0));
        assert!(
            matches!(s.mode(), Mode::Faulted(Fault::Tilt { for_s, .. }) if (for_s - 1.0).abs() < 1e-9),
            "{:?}",
            s.mode()
        );
        assert!(!s.mode().drives_thrusters());
        // Upright again: still neutral until the operator engages.
        s.tick(&healthy(3.0));
        assert!(matches!(s.mode(), Mode::Faulted(Fault::Tilt { .. })));
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            ..healthy(4.0)
        });
        assert_eq!(s.mode(), Mode::Engaged);
    }

    #[test]
    fn pitch_counts_and_a_short_excursion_does_not() {
        // A 0.8 s excursion to −60° pitch, then upright: no fault; the timer restarts.
        let mut s = engaged();
        s.tick(&tilted(1.0, 0.0, -60.0));
        s.tick(&tilted(1.8, 0.0, -60.0));
        s.tick(&healthy(1.85));
        s.tick(&tilted(1.9, 0.0, -60.0));
        s.tick(&tilted(2.5, 0.0, -60.0));
        assert_eq!(s.mode(), Mode::Engaged);
        s.tick(&tilted(2.9, 0.0, -60.0));
        assert!(matches!(s.mode(), Mode::Faulted(Fault::Tilt { .. })));
        // Just inside the limit never trips.
        let mut s = engaged();
        for k in 0..100 {
            s.tick(&tilted(1.0 + 0.05 * f64::from(k), 44.9, -44.9));
        }
        assert_eq!(s.mode(), Mode::Engaged);
    }

    #[test]
    fn tilt_while_idle_is_not_a_fault_and_engaging_gives_time_to_right_it() {
        let mut s = Supervisor::new(limits());
        for k in 0..40 {
            s.tick(&tilted(0.05 * f64::from(k), 70.0, 0.0));
        }
        assert_eq!(s.mode(), Mode::Idle);
        s.tick(&Observation {
            intent: Some(OperatorIntent::Engage),
            ..tilted(2.0, 70.0, 0.0)
        });
        assert_eq!(s.mode(), Mode::Engaged);
        s.tick(&tilted(2.5, 70.0, 0.0));
        assert_eq!(s.mode(), Mode::Engaged);
        s.tick(&tilted(3.6, 70.0, 0.0));
        assert!(matches!(s.mode(), Mode::Faulted(Fault::Tilt { .. })));
    }
}
