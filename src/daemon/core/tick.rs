//! The 20 Hz tick: the jobs that change ArduSub's outputs, the estimate, the controllers, the
//! supervisor's verdict and the PWMs; battery, validity watch, mode changes, status and telemetry rows.

use super::*;

impl Core {
    pub(super) fn start_jobs_if_idle(&mut self) {
        if matches!(self.outputs, Outputs::Changing(_)) {
            return;
        }
        if self.restart_due {
            self.restart_due = false;
            let apply_outputs = self.outputs != Outputs::Pilot;
            let job = Job::Restart { apply_outputs };
            if apply_outputs {
                self.outputs = Outputs::Changing(job);
            }
            self.jobs.push(job);
        }
    }

    /// A job finished.
    pub fn on_job_done(&mut self, job: Job, result: JobResult, now_s: f64) {
        let failed = match &result {
            JobResult::Failed(why) => Some(why.clone()),
            _ => None,
        };
        if let JobResult::Restarted { gcs_sysid } = result {
            if gcs_sysid != self.gcs_sysid {
                tracing::warn!("GCS system id changed {} → {gcs_sysid}", self.gcs_sysid);
                self.gcs_sysid = gcs_sysid;
            }
        }
        match (job, failed) {
            (Job::RestoreMotorFunctions, None) => {
                self.outputs = Outputs::Pilot;
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: motor functions restored: the pilot has the thrusters",
                );
                if self.pending.is_some() {
                    // An operator asked to engage while the functions were being restored.
                    self.outputs = Outputs::Changing(Job::ApplyOutputMode);
                    self.jobs.push(Job::ApplyOutputMode);
                }
            }
            (Job::ApplyOutputMode, None) => {
                self.outputs = Outputs::Ours;
                self.monitor.reset();
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: thruster outputs are rovctl's again",
                );
                if let Some(what) = self.pending.take() {
                    let est = self.estimator.estimate(now_s);
                    if let Some(why) = self.engage_blocked(&est, now_s) {
                        self.say(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("rovctl: not engaging: {why}"),
                        );
                    } else {
                        self.engage_now(what, &est, now_s);
                    }
                }
            }
            (Job::Restart { apply_outputs }, None) => {
                self.restart_retry_at_s = None;
                if apply_outputs {
                    self.outputs = Outputs::Ours;
                    self.monitor.reset();
                }
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: start-up redone after the autopilot restart",
                );
            }
            (job, Some(why)) => {
                tracing::error!("{job:?} failed: {why}");
                self.pending = None;
                // Whatever state the outputs were left in, overrides continue and stay neutral until an
                // operator engages again; a failed restart is retried.
                self.outputs = Outputs::Ours;
                if let Job::Restart { .. } = job {
                    self.restart_retry_at_s = Some(now_s + 5.0);
                    self.outputs = Outputs::Changing(job);
                }
                self.say(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    &format!("rovctl: {} failed: {why}", job_name(job)),
                );
            }
        }
        self.start_jobs_if_idle();
    }

    // ---------------------------------------------------------------- tick

    /// One control period at `now_s`: the PWMs to send as RC_CHANNELS_OVERRIDE, or `None` when the
    /// outputs are the pilot's and nothing may be sent.
    pub fn tick(&mut self, now_s: f64) -> Option<[u16; 8]> {
        if let Some(last) = self.last_tick_s {
            self.stats.period_ms.push((now_s - last) * 1e3);
        }
        self.last_tick_s = Some(now_s);
        if self.restart_retry_at_s.is_some_and(|t| now_s >= t) {
            self.restart_retry_at_s = None;
            if let Outputs::Changing(job @ Job::Restart { .. }) = self.outputs {
                self.jobs.push(job);
            }
        }
        self.estimator.predict_to(now_s);
        let est = self.estimator.estimate(now_s);
        self.watch_validity(&est, now_s);

        let intent = self.intent.take();
        let pilot_active = std::mem::take(&mut self.pilot_seen);
        let wants =
            self.supervisor.mode().drives_thrusters() || intent == Some(OperatorIntent::Engage);
        let step = (wants && self.outputs == Outputs::Ours)
            .then(|| self.controllers.step(&est, now_s, self.voltage_v()));
        let age = |a: Option<f64>| a.unwrap_or(f64::INFINITY);
        let obs = Observation {
            now_s,
            autopilot_age_s: self
                .ap
                .last_heartbeat_s
                .map_or(f64::INFINITY, |t| now_s - t),
            armed: self.ap.armed,
            attitude_age_s: age(est.age_s.attitude),
            depth_age_s: age(est.age_s.depth),
            estimate_finite: est.x.iter().all(|v| v.is_finite())
                && est.valid.attitude()
                && est.valid.depth(),
            operator_age_s: self.operator_last_s.map_or(f64::INFINITY, |t| now_s - t),
            intent,
            pilot_active,
            control_finite: step.as_ref().map_or(true, |s| s.finite),
            servo_mismatches: if self.outputs == Outputs::Ours {
                self.monitor.mismatches_in_window()
            } else {
                0
            },
            roll_rad: est.eta()[3],
            pitch_rad: est.eta()[4],
        };
        let before = self.supervisor.mode();
        if let Some(after) = self.supervisor.tick(&obs) {
            self.on_mode_change(before, after, now_s);
        }
        let drives = self.supervisor.mode().drives_thrusters() && self.outputs == Outputs::Ours;
        if !drives {
            self.controllers.idle();
        }
        self.last_step = step;
        let pwm = match self.outputs {
            Outputs::Pilot => None,
            Outputs::Changing(_) => Some(ALL_NEUTRAL_US),
            Outputs::Ours => Some(match (&step, drives) {
                (Some(s), true) => s.pwm_us,
                _ => ALL_NEUTRAL_US,
            }),
        };
        if let Some(p) = &pwm {
            self.monitor.record_sent(p);
        }
        if let Some(s) = &step {
            if let Some(ms) = s.solve_ms {
                self.stats.solve_ms.push(ms);
            }
        }
        self.periodic(now_s, &est);
        pwm
    }

    pub(super) fn voltage_v(&self) -> f64 {
        self.battery.voltage_v
    }

    /// Re-resolves the battery voltage after a report; logs when its source changes (not per report).
    pub(super) fn update_battery(&mut self) {
        let next = battery_voltage(
            [self.ap.sys_voltage_v, self.ap.battery_voltage_v],
            self.voltage_range_v,
            self.assumed_voltage_v,
        );
        let (was, now) = (self.battery.source, next.source);
        let changed = std::mem::discriminant(&was) != std::mem::discriminant(&now);
        self.battery = next;
        if !changed {
            return;
        }
        let (lo, hi) = self.voltage_range_v;
        match now {
            VoltageSource::Implausible { reported_v } => tracing::warn!(
                "battery voltage: {reported_v:.2} V reported, outside the T200 tables' {lo}..{hi} V: \
                 treated as unknown, T200 curves at {:.1} V (the safe side: least thrust per µs \
                 unless output.nominal_battery_v says otherwise)",
                next.voltage_v
            ),
            VoltageSource::Reported => tracing::info!(
                "battery voltage: {:.2} V reported; T200 curves follow it",
                next.voltage_v
            ),
            VoltageSource::NoReport => {}
        }
    }

    /// Horizontal validity and frame changes while engaged.
    pub(super) fn watch_validity(&mut self, est: &Estimate, now_s: f64) {
        let valid = est.valid.horizontal_position();
        let engaged = self.supervisor.mode().drives_thrusters();
        if valid != self.horizontal_valid && engaged {
            let text = if valid {
                "rovctl: horizontal position valid again: holding it here"
            } else {
                "rovctl: no horizontal position: holding depth and heading only"
            };
            self.say(MavSeverity::MAV_SEVERITY_WARNING, text);
        }
        let reanchored = est.xy_resets != self.xy_resets;
        if engaged && valid && (!self.horizontal_valid || reanchored) {
            // The horizontal frame (re)appeared: hold x, y where the vehicle is now in it, instead of
            // lunging at a setpoint expressed in the old frame.
            if let Some(mut t) = self.target {
                let eta = est.eta();
                t.north_m = eta[0];
                t.east_m = eta[1];
                self.center = Some((eta[0], eta[1]));
                let sp = Setpoint {
                    x_m: t.north_m,
                    y_m: t.east_m,
                    z_m: t.down_m,
                    yaw_rad: t.yaw_rad,
                };
                if self.controllers.goto(&sp, now_s).is_ok() {
                    self.target = Some(t);
                }
            }
        }
        self.horizontal_valid = valid;
        self.xy_resets = est.xy_resets;
    }

    pub(super) fn on_mode_change(&mut self, before: Mode, after: Mode, now_s: f64) {
        let severity = match after {
            Mode::Faulted(_) => MavSeverity::MAV_SEVERITY_CRITICAL,
            Mode::OperatorLost { .. } | Mode::Yielded => MavSeverity::MAV_SEVERITY_WARNING,
            _ => MavSeverity::MAV_SEVERITY_INFO,
        };
        let text = match after {
            Mode::Engaged => format!(
                "rovctl: engaged ({})",
                controller_name(self.controllers.active())
            ),
            Mode::OperatorLost { .. } => format!(
                "rovctl: operator lost: holding {:.0} s, then neutral",
                self.supervisor.limits.operator_lost_hold_s
            ),
            other => format!("rovctl: {other}"),
        };
        match after {
            Mode::Faulted(_) => tracing::error!("{text} (was {before})"),
            Mode::Yielded | Mode::OperatorLost { .. } => tracing::warn!("{text} (was {before})"),
            _ => tracing::info!("{text} (was {before})"),
        }
        self.say(severity, &text);
        if !after.drives_thrusters() {
            self.target = None;
            if self.controllers.end_identification() {
                let text = "rovctl: identification run ended: the PID's disturbance observer as configured";
                tracing::info!("{text}");
                self.say(MavSeverity::MAV_SEVERITY_INFO, text);
            }
        }
        if after == Mode::Yielded {
            self.pending = None;
            match self.outputs {
                Outputs::Ours => {
                    self.outputs = Outputs::Changing(Job::RestoreMotorFunctions);
                    self.jobs.push(Job::RestoreMotorFunctions);
                }
                Outputs::Changing(_) | Outputs::Pilot => {}
            }
        }
        let _ = now_s;
    }

    /// Heartbeat, status values, the deadman report.
    pub(super) fn periodic(&mut self, now_s: f64, est: &Estimate) {
        if now_s >= self.next_heartbeat_s {
            self.next_heartbeat_s = now_s + 1.0;
            self.send(Dest::Everyone, status::heartbeat(self.daemon_state()));
        }
        if now_s >= self.next_status_s {
            self.next_status_s = now_s + 1.0 / self.cfg.status_rate_hz;
            self.status_values(now_s, est);
        }
        if self.cfg.output.mode == OutputMode::Deadman
            && now_s - self.start_s >= self.cfg.output.deadman_check_s
        {
            let verdict = self.deadman_verdict(now_s);
            let autopilot_up = self
                .ap
                .last_heartbeat_s
                .is_some_and(|t| now_s - t <= self.cfg.failsafe.autopilot_timeout_s);
            if let (Some(alive), true, Outputs::Ours) = (verdict, autopilot_up, self.outputs) {
                if self.deadman_reported == Some(alive) {
                    return;
                }
                self.deadman_reported = Some(alive);
                if alive {
                    tracing::info!("deadman script alive (thruster outputs pulse)");
                } else {
                    let text = "rovctl: deadman script not running: engage refused. Install \
                                config/ardusub/rovctl_deadman.lua, set SCR_ENABLE=1, reboot (hil/README.md)";
                    tracing::error!("{text}");
                    self.say(MavSeverity::MAV_SEVERITY_ERROR, text);
                }
            }
        }
    }

    pub(super) fn status_values(&mut self, now_s: f64, est: &Estimate) {
        let t_ms = self.time_boot_ms(now_s);
        let loop_ms = self.stats.step_ms.last().unwrap_or(0.0);
        let solve_ms = self.last_step.and_then(|s| s.solve_ms).unwrap_or(0.0);
        let err_m = self.last_step.map_or(0.0, |s| s.err_m);
        for (name, value) in [
            ("loop_ms", loop_ms),
            ("solve_ms", solve_ms),
            ("err_m", err_m),
        ] {
            if let Ok(m) = status::named_value_float(t_ms, name, value) {
                self.send(Dest::Everyone, m);
            }
        }
        if let Some(t) = self.target {
            if let Ok(m) = status::position_target(t_ms, &t) {
                self.send(Dest::Everyone, m);
            }
            // How far the estimate is from the target, for `rovctl goto --wait`'s progress line.
            let (dist_m, heading_err_deg) = target_error(&t, est);
            for (name, value) in [
                (status::VALUE_DIST_M, dist_m),
                (status::VALUE_HEADING_ERR_DEG, heading_err_deg),
            ] {
                if let Ok(m) = status::named_value_float(t_ms, name, value) {
                    self.send(Dest::Everyone, m);
                }
            }
        }
    }

    /// A line for the log: what the loop is doing.
    pub fn describe(&self, now_s: f64) -> String {
        let est = self.estimator.estimate(now_s);
        let eta = est.eta();
        let used = match self.last_step.map(|s| s.used) {
            Some(Used::Mpc) => "mpc",
            Some(Used::MpcShifted) => "mpc (shifted)",
            Some(Used::PidFallback) => "pid (mpc fallback)",
            Some(Used::Pid) if self.controllers.identification() => "pid (identification)",
            Some(Used::Pid) => "pid",
            None => controller_name(self.controllers.active()),
        };
        let mut line = format!(
            "{} | {used} | N{:.2} E{:.2} D{:.2} Y{:.0}° | {} V{:.1}",
            self.supervisor.mode(),
            eta[0],
            eta[1],
            eta[2],
            eta[5] * 180.0 / PI,
            if self.ap.armed { "armed" } else { "disarmed" },
            self.voltage_v(),
        );
        if let Some(d) = self
            .last_step
            .and_then(|s| self.controllers.disturbance(s.used))
        {
            // What the model does not explain, in the body: a current, a tether, a buoyancy error.
            line.push_str(&format!(
                " | disturbance: surge {:+.1} sway {:+.1} heave {:+.1} N",
                d[0], d[1], d[2]
            ));
        }
        let m = self.controllers.mpc().stats();
        if m.cycles > 0 {
            line.push_str(&format!(
                " | mpc {} cycles: {} fresh, {} shifted, {} fallback ({} late, {} not converged)",
                m.cycles, m.fresh, m.shifted, m.fallbacks, m.late, m.not_converged
            ));
        }
        // The estimate is the MPC's and, when its settings say so, the PID's too.
        if m.cycles > 0 || self.controllers.pid_settings().effectiveness {
            if let Some([xy, z, yaw]) = self.controllers.effectiveness() {
                line.push_str(&format!(
                    " | thrust per N: surge/sway ×{xy:.2} heave ×{z:.2} yaw ×{yaw:.2}"
                ));
            }
        }
        // A DOF the oscillation guard has backed off flies with its thrust divided: the pilot must see it.
        if let Some(backed_off) = self
            .controllers
            .chatter_factor()
            .and_then(|c| crate::control::chatter::backoff_summary(&c))
        {
            line.push_str(&format!(" | oscillation guard:{backed_off}"));
        }
        if self.gate.signing_required() {
            let c = self.gate.counters();
            line.push_str(&format!(
                " | signing: {} ok, {} unsigned, {} bad, {} replayed",
                c.accepted, c.unsigned, c.bad_signature, c.replayed
            ));
        }
        if self.rejected_telemetry > 0 {
            line.push_str(&format!(
                " | {} telemetry messages refused",
                self.rejected_telemetry
            ));
        }
        if self.stale_attitude > 0 {
            line.push_str(&format!(
                " | {} out-of-order ATTITUDE not fused",
                self.stale_attitude
            ));
        }
        if self.ignored_manual_control > 0 {
            line.push_str(&format!(
                " | {} MANUAL_CONTROL ignored (not the pilot's)",
                self.ignored_manual_control
            ));
        }
        line
    }

    /// A row for the CSV recorder.
    pub fn csv_row(&self, now_s: f64) -> [f64; CSV_COLUMNS.len()] {
        let est = self.estimator.estimate(now_s);
        let mut row = [f64::NAN; CSV_COLUMNS.len()];
        row[0] = now_s - self.start_s;
        row[1] = mode_code(self.supervisor.mode());
        for i in 0..12 {
            row[2 + i] = est.x[i];
        }
        if let Some(s) = &self.last_step {
            for i in 0..6 {
                row[14 + i] = s.reference.eta[i];
                row[20 + i] = s.tau[i];
            }
            for k in 0..8 {
                row[26 + k] = s.forces_n[k];
                row[34 + k] = f64::from(s.pwm_us[k]);
            }
            row[42] = s.solve_ms.unwrap_or(f64::NAN);
            row[43] = match s.used {
                Used::Pid => 0.0,
                Used::Mpc => 1.0,
                Used::MpcShifted => 2.0,
                Used::PidFallback => 3.0,
            };
        }
        row[44] = self.voltage_v();
        row[45] = self.stats.step_ms.last().unwrap_or(f64::NAN);
        row
    }
}
