//! Frames in: the autopilot's telemetry (heartbeat, attitude, pressure, positions, servo outputs,
//! battery) into the estimator and the watchdogs, the pilot's MANUAL_CONTROL, and the deadman script's
//! signs of life.

use super::*;

impl Core {
    /// One received frame, at `now_s`.
    pub fn on_frame(&mut self, link: LinkId, frame: &Frame, now_s: f64) {
        let source = frame.source();
        if source == self.us {
            return;
        }
        if source.system_id == self.autopilot.system_id
            && source.component_id != self.us.component_id
        {
            self.on_autopilot(frame, now_s);
        }
        match &frame.msg {
            MavMessage::HEARTBEAT(d) if d.mavtype == MavType::MAV_TYPE_GCS => {
                let signed_ok = !self.gate.signing_required() || frame.auth == Auth::Verified;
                if signed_ok {
                    self.operator_last_s = Some(now_s);
                }
            }
            MavMessage::MANUAL_CONTROL(d) => self.on_manual_control(d, source),
            _ => {}
        }
        self.on_operator(link, frame, now_s);
    }

    /// The pilot takes over only from the ground station ArduSub takes overrides from (MAV_GCS_SYSID)
    /// and only with MANUAL_CONTROL addressed to the autopilot; anything else is counted and ignored.
    pub(super) fn on_manual_control(
        &mut self,
        d: &crate::link::dialect::MANUAL_CONTROL_DATA,
        source: Ident,
    ) {
        let pilot = source.system_id == self.gcs_sysid && d.target == self.autopilot.system_id;
        if !pilot {
            self.ignored_manual_control += 1;
            if self.ignored_manual_control == 1 {
                tracing::warn!(
                    "MANUAL_CONTROL from {source} to system {} ignored: only the pilot's ground station                      (system {}) addressing the autopilot (system {}) takes over; further ones are counted",
                    d.target,
                    self.gcs_sysid,
                    self.autopilot.system_id
                );
            }
            return;
        }
        if self.stick_active(d.x, d.y, d.z, d.r) {
            self.pilot_seen = true;
        }
    }

    pub(super) fn stick_active(&self, x: i16, y: i16, z: i16, r: i16) -> bool {
        let db = self.cfg.pilot_stick_deadband;
        let beyond = |v: i16, centre: f64, half: f64| ((f64::from(v) - centre) / half).abs() > db;
        beyond(x, 0.0, 1000.0)
            || beyond(y, 0.0, 1000.0)
            || beyond(r, 0.0, 1000.0)
            || beyond(z, 500.0, 500.0)
    }

    /// Telemetry from the autopilot's system (ArduSub and the DVL extension beside it).
    pub(super) fn on_autopilot(&mut self, frame: &Frame, now_s: f64) {
        let Some(decoded) = telemetry::decode(&frame.msg, &self.plausibility) else {
            return;
        };
        let m = match decoded {
            Ok(m) => m,
            Err(rejected) => {
                self.rejected_telemetry += 1;
                tracing::debug!("telemetry refused: {rejected}");
                return;
            }
        };
        use telemetry::Measurement as T;
        let from_autopilot = frame.source() == self.autopilot;
        match m {
            T::Heartbeat(h) if from_autopilot && h.is_ardusub() => {
                self.on_heartbeat(h.armed, now_s)
            }
            T::Attitude(a) if from_autopilot => {
                if !self.attitude_in_order(a.time_boot_ms, now_s) {
                    return;
                }
                self.fuse(Measurement::Attitude {
                    t_s: now_s,
                    rpy_rad: [a.roll_rad, a.pitch_rad, a.yaw_rad],
                    pqr_rad_s: [a.p_rad_s, a.q_rad_s, a.r_rad_s],
                });
            }
            T::Pressure(p)
                if from_autopilot && p.sensor == self.cfg.streams.depth_sensor.index() =>
            {
                self.on_depth_pressure(p.press_abs_hpa * 100.0, now_s)
            }
            T::LocalPosition(p) if from_autopilot => {
                self.surface.on_autopilot_depth(
                    surface::AutopilotDepth {
                        message: "LOCAL_POSITION_NED z",
                        depth_m: p.down_m,
                    },
                    now_s,
                );
                self.fuse(Measurement::LocalPosition {
                    t_s: now_s,
                    pos_ned_m: [p.north_m, p.east_m, p.down_m],
                    vel_ned_m_s: [p.v_north_m_s, p.v_east_m_s, p.v_down_m_s],
                })
            }
            T::AutopilotDepth(d) if from_autopilot => self.surface.on_autopilot_depth(
                surface::AutopilotDepth {
                    message: d.source,
                    depth_m: d.depth_m,
                },
                now_s,
            ),
            T::VisionDelta(v) => self.fuse(Measurement::DvlDelta {
                t_s: now_s,
                dt_s: v.dt_s,
                delta_body_m: v.delta_body_m,
                confidence: v.confidence_pct.round().clamp(0.0, 100.0) as u8,
            }),
            T::Distance(d) if d.pointing_down() => self.fuse(Measurement::Altitude {
                t_s: now_s,
                altitude_m: d.distance_m,
            }),
            T::Power(p) if from_autopilot => {
                self.ap.sys_voltage_v = self.ap.sys_voltage_filter.push(p.voltage_v);
                self.update_battery();
            }
            T::Battery(b) if from_autopilot && b.id == 0 => {
                self.ap.battery_voltage_v = self.ap.battery_voltage_filter.push(b.voltage_v);
                self.update_battery();
            }
            T::ServoOutputs(s) if from_autopilot && s.port == 0 => self.on_servo(&s.pwm_us, now_s),
            T::GlobalOrigin(g) if from_autopilot => self.ap.origin = Some(g),
            T::StatusText(t) if from_autopilot && t.is_deadman_announcement() => {
                self.ap.announced = true;
                tracing::info!("autopilot: {}", t.text);
            }
            _ => {}
        }
    }

    /// A depth-sensor sample: it decides p₀ until that is known, then it is a depth.
    pub(super) fn on_depth_pressure(&mut self, pressure_pa: f64, now_s: f64) {
        if self.surface.known_pa().is_none() {
            match self.surface.on_pressure(pressure_pa, now_s) {
                Some(surface::Change::Known(c, note)) => {
                    let depth_m = (pressure_pa - c.p0_pa) / self.surface_rho_g();
                    tracing::info!(
                        "surface pressure p0 {:.0} Pa from {} ({note}): depth now {depth_m:.2} m",
                        c.p0_pa,
                        c.source
                    );
                    self.estimator.set_surface_pressure_pa(c.p0_pa);
                    if !matches!(c.source, surface::Source::Saved { .. }) {
                        self.surface_to_save = Some(c);
                    }
                }
                Some(surface::Change::Refused(why)) => {
                    tracing::error!("depth refused: {why}");
                    self.say(
                        MavSeverity::MAV_SEVERITY_ERROR,
                        "rovctl: no depth: surface pressure sources disagree (see the log)",
                    );
                }
                None => {}
            }
            if self.surface.known_pa().is_none() {
                return;
            }
        }
        self.fuse(Measurement::Depth {
            t_s: now_s,
            pressure_pa,
        });
    }

    pub(super) fn surface_rho_g(&self) -> f64 {
        self.cfg.estimate.water_density_kg_m3 * self.cfg.estimate.gravity_m_s2
    }

    /// Whether an ATTITUDE sample continues the autopilot's timeline (fuse it). A sample more than 1 s
    /// older than the newest is out of order, or the first of a rebooted autopilot's: it is not fused,
    /// and only [`REWOUND_SAMPLES_FOR_REBOOT`] such samples in a row, each newer than the one before,
    /// make a reboot (a single stray or replayed frame must not redo the start-up).
    pub(super) fn attitude_in_order(&mut self, t_ms: u32, now_s: f64) -> bool {
        let Some(newest) = self.ap.boot_ms else {
            self.ap.boot_ms = Some(t_ms);
            return true;
        };
        if t_ms.saturating_add(1000) >= newest {
            self.ap.rewound = None;
            self.ap.boot_ms = Some(newest.max(t_ms));
            return true;
        }
        self.stale_attitude += 1;
        let run = match self.ap.rewound {
            Some((last, n)) if t_ms > last => n + 1,
            _ => 1,
        };
        self.ap.rewound = Some((t_ms, run));
        if run < REWOUND_SAMPLES_FOR_REBOOT {
            tracing::debug!(
                "ATTITUDE time_boot_ms {t_ms} behind {newest}: not fused ({run} in a row)"
            );
            return false;
        }
        self.autopilot_restarted(
            &format!(
                "ATTITUDE.time_boot_ms restarted: {run} samples in a row at {t_ms} ms, behind {newest} ms"
            ),
            now_s,
        );
        self.ap.boot_ms = Some(t_ms);
        true
    }

    pub(super) fn fuse(&mut self, m: Measurement) {
        if let Err(r) = self.estimator.update(&m) {
            tracing::debug!("estimate: {r}");
        }
    }

    pub(super) fn on_heartbeat(&mut self, armed: bool, now_s: f64) {
        let gap = self
            .ap
            .last_heartbeat_s
            .map(|last| now_s - last)
            .filter(|gap| *gap > self.cfg.failsafe.autopilot_timeout_s);
        if let Some(gap) = gap {
            self.autopilot_restarted(&format!("heartbeat back after {gap:.1} s"), now_s);
        }
        if self.ap.armed != armed && self.ap.last_heartbeat_s.is_some() {
            tracing::info!("autopilot {}", if armed { "armed" } else { "disarmed" });
        }
        self.ap.armed = armed;
        self.ap.last_heartbeat_s = Some(now_s);
    }

    /// The autopilot rebooted or the link had a gap: its parameters and stream rates may be back at
    /// their defaults. The supervisor has gone (or goes) neutral on its own; redo the start-up.
    pub(super) fn autopilot_restarted(&mut self, why: &str, _now_s: f64) {
        tracing::warn!("autopilot restarted or link gap ({why}): redoing start-up");
        self.ap.announced = false;
        self.ap.servo = None;
        self.ap.boot_ms = None;
        self.ap.rewound = None;
        self.monitor.reset();
        self.restart_due = true;
        self.say(
            MavSeverity::MAV_SEVERITY_WARNING,
            "rovctl: autopilot restarted: neutral, redoing start-up",
        );
        self.start_jobs_if_idle();
    }

    pub(super) fn on_servo(&mut self, pwm_us: &[u16; 8], now_s: f64) {
        self.ap.servo = Some((now_s, *pwm_us));
        if self.outputs != Outputs::Ours {
            return;
        }
        let verdict = self.monitor.check(pwm_us);
        let n = self.monitor.mismatches_in_window();
        if n == 0 {
            self.servo_limit_logged = false;
        }
        match verdict {
            OutputCheck::Match | OutputCheck::NothingSent => {}
            other => {
                // The first of an episode, and the one that reaches the limit (once until the window
                // is clean again: an intermittent intruder moves the count up and down around it).
                let limit = self.cfg.output.servo_mismatch_limit;
                let at_limit = n >= limit && !self.servo_limit_logged;
                if n == 1 || at_limit {
                    tracing::warn!(
                        "SERVO_OUTPUT_RAW: {other:?} ({n} in the last {} reports, {} in a row)",
                        self.monitor.window(),
                        self.monitor.consecutive_mismatches()
                    );
                }
                if at_limit {
                    self.servo_limit_logged = true;
                }
            }
        }
    }

    /// Whether the deadman script is evidently running (always true in passthrough mode).
    pub fn deadman_alive(&self, now_s: f64) -> bool {
        self.deadman_verdict(now_s) == Some(true)
    }

    /// What the autopilot shows of the deadman script: a recent SERVO_OUTPUT_RAW with pulses on all
    /// eight thruster outputs (alive) or a 0 (the script is not driving them); without a recent report,
    /// its start-up STATUSTEXT since the last boot; `None` when there is no evidence either way.
    pub(super) fn deadman_verdict(&self, now_s: f64) -> Option<bool> {
        if self.cfg.output.mode == OutputMode::Passthrough {
            return Some(true);
        }
        match self.ap.servo {
            Some((t, pwm)) if now_s - t <= SERVO_REPORT_MAX_AGE_S => {
                Some(pwm.iter().all(|&p| p != 0))
            }
            _ => self.ap.announced.then_some(true),
        }
    }
}
