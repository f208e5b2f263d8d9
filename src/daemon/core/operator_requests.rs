//! The operator: setpoints and commands decided against the envelope and the state, answered, and
//! turned into a plan; rovctl's own parameters set live.

use super::*;

impl Core {
    pub(super) fn on_operator(&mut self, link: LinkId, frame: &Frame, now_s: f64) {
        let msg = &frame.msg;
        let dest = Dest::Reply(link);
        let is_param = matches!(
            msg,
            MavMessage::PARAM_REQUEST_LIST(_)
                | MavMessage::PARAM_REQUEST_READ(_)
                | MavMessage::PARAM_SET(_)
        );
        let is_operator = operator::is_operator_message(msg, self.us);
        if !is_param && !is_operator {
            return;
        }
        if is_operator {
            if let Err(why) = self.gate.admit(frame.auth) {
                let refusal = Refusal::new("signing", RefusalReason::NotAuthenticated(why));
                tracing::warn!("operator {} refused: {refusal}", frame.source());
                match operator::decode(msg, frame.source(), self.us, None) {
                    Some(input) => self.answer(dest, &input, Err(&refusal)),
                    None => self.say_to(
                        dest,
                        MavSeverity::MAV_SEVERITY_WARNING,
                        &format!("{} {refusal}", operator::TEXT_REFUSED),
                    ),
                }
                return;
            }
        }
        if is_param {
            self.on_param(dest, msg);
            return;
        }
        // Global targets are converted from the EKF origin into ArduSub's local frame, which is the
        // estimate's only while it is anchored to LOCAL_POSITION_NED.
        let est = self.estimator.estimate(now_s);
        let origin = self
            .ap
            .origin
            .filter(|_| est.horizontal_frame == crate::estimate::HorizontalFrame::LocalPosition);
        let Some(input) = operator::decode(msg, frame.source(), self.us, origin.as_ref()) else {
            return;
        };
        self.operator_last_s = Some(now_s);
        let outcome = match &input.request {
            Ok(request) => self.decide(request, now_s),
            Err(refusal) => Err(refusal.clone()),
        };
        match &outcome {
            Ok(target) => {
                tracing::info!("operator {}: {:?} accepted", input.source, input.request);
                self.answer(dest, &input, Ok(target.as_ref()));
            }
            Err(refusal) => {
                tracing::warn!("operator {}: refused: {refusal}", input.source);
                self.answer(dest, &input, Err(refusal));
            }
        }
    }

    pub(super) fn answer(
        &mut self,
        dest: Dest,
        input: &OperatorInput,
        outcome: Result<Option<&TargetNed>, &Refusal>,
    ) {
        let reply = operator::reply(input, outcome);
        // The text first: a client returns on the COMMAND_ACK and shows the text it has by then.
        self.say_to(dest, reply.severity, &reply.text);
        if let Some(ack) = reply.ack {
            self.send(dest, ack);
        }
        if let Ok(Some(t)) = outcome {
            if let Ok(msg) = status::position_target(self.time_boot_ms_now(), t) {
                self.send(dest, msg);
            }
        }
    }

    pub(super) fn time_boot_ms_now(&self) -> u32 {
        self.time_boot_ms(self.last_tick_s.unwrap_or(self.start_s))
    }

    /// The present pose as a target (local NED).
    pub(super) fn pose_now(est: &Estimate) -> TargetNed {
        let eta = est.eta();
        TargetNed {
            north_m: eta[0],
            east_m: eta[1],
            down_m: eta[2],
            yaw_rad: model::wrap_pi(eta[5]),
        }
    }

    /// Why the thrusters cannot be engaged now, if they cannot.
    pub(super) fn engage_blocked(&self, est: &Estimate, now_s: f64) -> Option<Cow<'static, str>> {
        if let Outputs::Changing(Job::Restart { .. }) = self.outputs {
            return Some("autopilot restart in progress".into());
        }
        if self.restart_due {
            return Some("autopilot restart pending".into());
        }
        match self.deadman_verdict(now_s) {
            Some(true) => {}
            Some(false) => {
                return Some(
                    "deadman script not running (outputs emit no pulse): install \
                     config/ardusub/rovctl_deadman.lua, set SCR_ENABLE=1, reboot (hil/README.md)"
                        .into(),
                )
            }
            None => {
                return Some(
                    "no SERVO_OUTPUT_RAW from the autopilot: cannot see the deadman script run"
                        .into(),
                )
            }
        }
        let mismatches = self.monitor.mismatches_in_window();
        if self.outputs == Outputs::Ours && mismatches >= self.cfg.output.servo_mismatch_limit {
            // Engaging now would fault again at the next tick: say why instead.
            return Some(
                format!(
                    "SERVO_OUTPUT_RAW disagreed with our overrides in {mismatches} of the last {} \
                     reports (someone else drives the outputs): wait until it agrees again",
                    self.monitor.window()
                )
                .into(),
            );
        }
        if !self.ap.armed {
            return Some("autopilot disarmed: arm it first".into());
        }
        if let surface::Verdict::Refused(why) = self.surface.verdict() {
            return Some(format!("no depth: {why}").into());
        }
        if !(est.valid.depth() && est.valid.attitude()) {
            return Some("no depth and attitude estimate yet".into());
        }
        None
    }

    /// Decide an operator request: `Ok(target)` (the resolved target of a goto or hold) or the refusal.
    pub(super) fn decide(
        &mut self,
        request: &OperatorRequest,
        now_s: f64,
    ) -> Result<Option<TargetNed>, Refusal> {
        let est = self.estimator.estimate(now_s);
        match request {
            OperatorRequest::Release => {
                self.intent = Some(OperatorIntent::Release);
                self.pending = None;
                self.target = None;
                Ok(None)
            }
            OperatorRequest::SelectController(kind) => {
                let kind = controller_of(*kind);
                self.controllers.select(kind);
                let _ = self.params.set(param::CONTROLLER, controller_code(kind));
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("rovctl: controller {}", controller_name(kind)),
                );
                Ok(None)
            }
            OperatorRequest::Identification => {
                self.controllers.select_for_identification();
                let _ = self
                    .params
                    .set(param::CONTROLLER, controller_code(ControllerKind::Pid));
                let text = "rovctl: identification run: PID without its disturbance observer";
                tracing::info!("{text}");
                self.say(MavSeverity::MAV_SEVERITY_INFO, text);
                Ok(None)
            }
            OperatorRequest::Hold => {
                let not_now =
                    |why: Cow<'static, str>| Refusal::new("hold", RefusalReason::NotNow(why));
                if let Some(why) = self.engage_blocked(&est, now_s) {
                    return Err(not_now(why));
                }
                let mut target = Self::pose_now(&est);
                target.down_m = target
                    .down_m
                    .clamp(self.envelope.min_depth_m, self.envelope.max_depth_m);
                self.check_target(&target, &est)?;
                self.engage(Pending::Goto(target, None), &est, now_s);
                Ok(Some(target))
            }
            OperatorRequest::Goto(goto) => {
                if let Some(why) = self.engage_blocked(&est, now_s) {
                    return Err(Refusal::new("goto", RefusalReason::NotNow(why)));
                }
                let moves_horizontally = goto.x_m.is_some() || goto.y_m.is_some();
                if moves_horizontally && !est.valid.horizontal_position() {
                    return Err(Refusal::new(
                        "position",
                        RefusalReason::NotNow(
                            "no horizontal position (no DVL or LOCAL_POSITION_NED): only depth and yaw"
                                .into(),
                        ),
                    ));
                }
                let now = Self::pose_now(&est);
                let active = if self.supervisor.mode().drives_thrusters() {
                    self.target
                } else {
                    None
                };
                let target = resolve(goto, &now, active.as_ref());
                self.check_target(&target, &est)?;
                if let Some(r) = &goto.rates {
                    if let Err(ReferenceError::TooFast {
                        what,
                        value,
                        max,
                        limit,
                    }) = self.controllers.check_stream(r)
                    {
                        return Err(Refusal::new(
                            what,
                            RefusalReason::AboveMax { value, max, limit },
                        ));
                    }
                }
                self.engage(Pending::Goto(target, goto.rates), &est, now_s);
                Ok(Some(target))
            }
        }
    }

    /// The envelope check; the centre is where the daemon first engaged with a horizontal position.
    pub(super) fn check_target(&self, target: &TargetNed, est: &Estimate) -> Result<(), Refusal> {
        let (center_north_m, center_east_m, max_radius_m) = if est.valid.horizontal_position() {
            let (n, e) = self.center.unwrap_or((est.eta()[0], est.eta()[1]));
            (n, e, self.envelope.max_radius_m)
        } else {
            // No horizontal frame: only depth and yaw are checked (x, y follow the estimate).
            (target.north_m, target.east_m, f64::INFINITY)
        };
        let envelope = operator::Envelope {
            min_depth_m: self.envelope.min_depth_m,
            max_depth_m: self.envelope.max_depth_m,
            max_radius_m,
            center_north_m,
            center_east_m,
        };
        check_envelope(&envelope, target)
    }

    /// Hand the thrusters to the controllers with `what` (re-applying the output functions first if
    /// the pilot has them).
    pub(super) fn engage(&mut self, what: Pending, est: &Estimate, now_s: f64) {
        if est.valid.horizontal_position() && self.center.is_none() {
            self.center = Some((est.eta()[0], est.eta()[1]));
        }
        match self.outputs {
            Outputs::Ours => self.engage_now(what, est, now_s),
            Outputs::Pilot => {
                self.pending = Some(what);
                self.outputs = Outputs::Changing(Job::ApplyOutputMode);
                self.jobs.push(Job::ApplyOutputMode);
                self.say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "rovctl: re-applying thruster output functions",
                );
            }
            Outputs::Changing(_) => self.pending = Some(what),
        }
    }

    pub(super) fn engage_now(&mut self, what: Pending, est: &Estimate, now_s: f64) {
        if !self.supervisor.mode().drives_thrusters() {
            self.controllers.engage(&est.eta(), now_s);
        }
        let Pending::Goto(target, rates) = what;
        let sp = Setpoint {
            x_m: target.north_m,
            y_m: target.east_m,
            z_m: target.down_m,
            yaw_rad: target.yaw_rad,
        };
        let planned = match &rates {
            Some(r) => self.controllers.stream(&sp, r, now_s),
            None => self.controllers.goto(&sp, now_s),
        };
        if let Err(e) = planned {
            tracing::error!("reference: {e}");
            return;
        }
        self.target = Some(target);
        self.intent = Some(OperatorIntent::Engage);
    }

    pub(super) fn on_param(&mut self, dest: Dest, msg: &MavMessage) {
        let Some(action) = self.params.handle(msg, self.us) else {
            return;
        };
        match action {
            ParamAction::SendAll => {
                for i in 0..self.params.len() {
                    if let Some(m) = self.params.param_value(i) {
                        self.send(dest, m);
                    }
                }
            }
            ParamAction::Send(i) => {
                if let Some(m) = self.params.param_value(i) {
                    self.send(dest, m);
                }
            }
            ParamAction::Changed { index, old, new } => {
                if let Err(why) = self.apply_param(index, new) {
                    if let Some(spec) = self.params.spec(index) {
                        let name = spec.name.clone();
                        let _ = self.params.set(&name, old);
                        self.say_to(
                            dest,
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("{} {name}: {why}", operator::TEXT_REFUSED),
                        );
                    }
                }
                if let Some(m) = self.params.param_value(index) {
                    self.send(dest, m);
                }
            }
            ParamAction::Refused { index, refusal } => {
                if let Some(m) = self.params.param_value(index) {
                    self.send(dest, m);
                }
                self.say_to(
                    dest,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("{} {refusal}", operator::TEXT_REFUSED),
                );
            }
            ParamAction::Unknown(name) => tracing::debug!("parameter {name}: not ours"),
        }
    }

    /// Apply a changed parameter; an error reverts it.
    pub(super) fn apply_param(&mut self, index: usize, value: f32) -> Result<(), String> {
        let Some(name) = self.params.spec(index).map(|s| s.name.clone()) else {
            return Ok(());
        };
        let v = f64::from(value);
        match name.as_str() {
            param::CONTROLLER => {
                let kind = if value >= 0.5 {
                    ControllerKind::Mpc
                } else {
                    ControllerKind::Pid
                };
                self.controllers.select(kind);
            }
            param::MAX_DEPTH | param::MIN_DEPTH => {
                let (min, max) = if name == param::MAX_DEPTH {
                    (self.envelope.min_depth_m, v)
                } else {
                    (v, self.envelope.max_depth_m)
                };
                if min > max {
                    return Err(format!(
                        "{} {min} would be deeper than {} {max}",
                        param::MIN_DEPTH,
                        param::MAX_DEPTH
                    ));
                }
                self.envelope.min_depth_m = min;
                self.envelope.max_depth_m = max;
            }
            param::MAX_RADIUS => self.envelope.max_radius_m = v,
            param::OP_TIMEOUT => self.supervisor.limits.operator_timeout_s = v,
            param::OP_HOLD => self.supervisor.limits.operator_lost_hold_s = v,
            _ => {
                let mut settings = *self.controllers.pid_settings();
                for dof in 0..6 {
                    if name == pid_param_name("KP", dof) {
                        settings.gains.kp[dof] = v;
                    } else if name == pid_param_name("KI", dof) {
                        settings.gains.ki[dof] = v;
                    } else if name == pid_param_name("KD", dof) {
                        settings.gains.kd[dof] = v;
                    }
                }
                self.controllers.set_pid(settings);
            }
        }
        tracing::info!("parameter {name} = {value}");
        Ok(())
    }
}
