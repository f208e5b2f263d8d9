//! The operator side of the protocol in [`super::operator`], for `rovctl goto / hold / release` (and
//! tests): send a setpoint or command to rovctl (vehicle system, component 191) and wait for its answer.
//!
//! - Commands wait for the COMMAND_ACK; a refusal also picks up the `rovctl: refused …` STATUSTEXT
//!   naming the limit, when it arrives within the reply timeout.
//! - Setpoints have no ACK in MAVLink: the answer is rovctl's `rovctl: accepted goto …` or
//!   `rovctl: refused goto: …` STATUSTEXT; for an absolute LOCAL_NED target a POSITION_TARGET_LOCAL_NED
//!   echo of the same target also counts as accepted.
//! - Silence is retried for commands (idempotent) and absolute setpoints, never for offset setpoints:
//!   a lost *answer* to an offset that was applied would otherwise move the vehicle twice.
//!
//! With signing configured on the client's [`Connection`](super::Connection) the frames go out
//! signed; the client itself has no signing logic.

use std::time::Duration;

use tokio::time::Instant;

use super::dialect::{MavCmd, MavResult, MavType};
use super::operator::{
    self, command_long, ControllerKind, Goto, GotoFrame, TargetNed, CMD_HOLD, CMD_RELEASE,
    CMD_SELECT_CONTROLLER, HOLD_PARAMS, RELEASE_PARAMS, TEXT_ACCEPTED, TEXT_REFUSED,
};
use super::params::name_of;
use super::status::DaemonState;
use super::telemetry::TextAssembler;
use super::{Frame, Ident, Link, LinkError, MavMessage, COMPONENT_ID};

/// Who the client is and how patient it is.
#[derive(Clone, Debug, PartialEq)]
pub struct ClientSettings {
    /// The operator tool's identity. Default (255, 25 = MAV_COMP_ID_USER1): the usual GCS system id,
    /// but not QGroundControl's component (190), so signed streams of the two never collide.
    pub me: Ident,
    /// rovctl: (vehicle system id, 191).
    pub daemon: Ident,
    pub reply_timeout: Duration,
    pub attempts: u32,
}

impl Default for ClientSettings {
    fn default() -> Self {
        Self {
            me: Ident::new(255, 25),
            daemon: Ident::new(1, COMPONENT_ID),
            reply_timeout: Duration::from_secs(1),
            attempts: 3,
        }
    }
}

/// An accepted request.
#[derive(Clone, Debug, PartialEq)]
pub struct Ack {
    /// rovctl's STATUSTEXT about it, if one arrived.
    pub text: Option<String>,
    /// The target rovctl echoed (POSITION_TARGET_LOCAL_NED), if that is what answered.
    pub target: Option<TargetNed>,
}

/// Why a request did not succeed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("{what} refused: {}", text.as_deref().unwrap_or("no reason given"))]
    Refused {
        what: String,
        /// COMMAND_ACK.result and result_param2, for commands.
        result: Option<MavResult>,
        code: i32,
        text: Option<String>,
    },
    #[error(
        "{what}: no answer from rovctl {daemon} after {attempts} attempt(s) {timeout_s:.1} s apart \
         (is `rovctl run` up, and the address right?)"
    )]
    NoAnswer {
        what: String,
        daemon: Ident,
        attempts: u32,
        timeout_s: f64,
    },
}

/// Operator tools' client.
pub struct OperatorClient<'a> {
    link: &'a Link,
    settings: ClientSettings,
    started: Instant,
}

impl<'a> OperatorClient<'a> {
    pub fn new(link: &'a Link, settings: ClientSettings) -> Self {
        Self {
            link,
            settings,
            started: Instant::now(),
        }
    }

    /// rovctl's identity (vehicle system, component 191).
    pub fn daemon(&self) -> Ident {
        self.settings.daemon
    }

    fn time_boot_ms(&self) -> u32 {
        self.started.elapsed().as_millis().min(u128::from(u32::MAX)) as u32
    }

    fn is_daemon(&self, f: &Frame) -> bool {
        f.source() == self.settings.daemon
    }

    /// Wait for rovctl's heartbeat; returns its state code (custom_mode, see [`DaemonState`]).
    pub async fn wait_for_daemon(&self, timeout: Duration) -> Result<u32, ClientError> {
        let mut sub = self.link.subscribe();
        let found = sub
            .wait_for(Instant::now() + timeout, |f| match &f.msg {
                MavMessage::HEARTBEAT(d)
                    if self.is_daemon(f) && d.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER =>
                {
                    Some(d.custom_mode)
                }
                _ => None,
            })
            .await?;
        found.ok_or_else(|| ClientError::NoAnswer {
            what: "heartbeat".into(),
            daemon: self.settings.daemon,
            attempts: 1,
            timeout_s: timeout.as_secs_f64(),
        })
    }

    /// Send a goto as SET_POSITION_TARGET_LOCAL_NED and wait for the answer.
    pub async fn send_goto(
        &self,
        frame: GotoFrame,
        x_m: Option<f64>,
        y_m: Option<f64>,
        z_m: Option<f64>,
        yaw_rad: Option<f64>,
    ) -> Result<Ack, ClientError> {
        self.send_setpoint(&Goto {
            frame,
            x_m,
            y_m,
            z_m,
            yaw_rad,
            rates: None,
        })
        .await
    }

    /// Send a goto or a streamed setpoint (with `rates`) and wait for the answer.
    pub async fn send_setpoint(&self, goto: &Goto) -> Result<Ack, ClientError> {
        let frame = goto.frame;
        let msg = operator::set_position_target(self.settings.daemon, self.time_boot_ms(), goto)?;
        let attempts = if frame == GotoFrame::LocalNed {
            self.settings.attempts
        } else {
            1
        };
        let mut sub = self.link.subscribe();
        let mut texts = TextAssembler::default();
        for _ in 0..attempts {
            self.link.send(self.settings.me, &msg).await?;
            let deadline = Instant::now() + self.settings.reply_timeout;
            let answer = sub
                .wait_for(deadline, |f| {
                    if !self.is_daemon(f) {
                        return None;
                    }
                    match &f.msg {
                        MavMessage::STATUSTEXT(d) => {
                            let text = texts.push(f.source(), d)?.text;
                            if text.starts_with(&format!("{TEXT_ACCEPTED} goto")) {
                                Some(Ok(Ack {
                                    text: Some(text),
                                    target: None,
                                }))
                            } else if text.starts_with(&format!("{TEXT_REFUSED} goto")) {
                                Some(Err(text))
                            } else {
                                None
                            }
                        }
                        MavMessage::POSITION_TARGET_LOCAL_NED(d)
                            if frame == GotoFrame::LocalNed =>
                        {
                            let echoed = TargetNed {
                                north_m: d.x.into(),
                                east_m: d.y.into(),
                                down_m: d.z.into(),
                                yaw_rad: d.yaw.into(),
                            };
                            echoes(goto, &echoed).then_some(Ok(Ack {
                                text: None,
                                target: Some(echoed),
                            }))
                        }
                        _ => None,
                    }
                })
                .await?;
            match answer {
                Some(Ok(ack)) => return Ok(ack),
                Some(Err(text)) => {
                    return Err(ClientError::Refused {
                        what: "goto".into(),
                        result: None,
                        code: 0,
                        text: Some(text),
                    })
                }
                None => {}
            }
        }
        Err(ClientError::NoAnswer {
            what: format!("goto ({})", frame.name()),
            daemon: self.settings.daemon,
            attempts,
            timeout_s: self.settings.reply_timeout.as_secs_f64(),
        })
    }

    /// Hold the current pose.
    pub async fn hold(&self) -> Result<Ack, ClientError> {
        self.command("hold", CMD_HOLD, HOLD_PARAMS).await
    }

    /// Release: neutral thrust, no setpoint.
    pub async fn release(&self) -> Result<Ack, ClientError> {
        self.command("release", CMD_RELEASE, RELEASE_PARAMS).await
    }

    /// Select the controller.
    pub async fn select_controller(&self, kind: ControllerKind) -> Result<Ack, ClientError> {
        self.command(
            "controller",
            CMD_SELECT_CONTROLLER,
            operator::select_controller_params(kind),
        )
        .await
    }

    /// Start an identification run: the PID without its disturbance observer, until the next
    /// selection or release.
    pub async fn select_for_identification(&self) -> Result<Ack, ClientError> {
        self.command(
            "identification",
            CMD_SELECT_CONTROLLER,
            operator::IDENTIFICATION_PARAMS,
        )
        .await
    }

    /// Send a COMMAND_LONG to rovctl and wait for the COMMAND_ACK (and the STATUSTEXT about it).
    pub async fn command(
        &self,
        what: &str,
        command: MavCmd,
        params: [f32; 7],
    ) -> Result<Ack, ClientError> {
        let mut sub = self.link.subscribe();
        let me = self.settings.me;
        let mut texts = TextAssembler::default();
        let mut text: Option<String> = None;
        for attempt in 0..self.settings.attempts {
            let msg = command_long(
                self.settings.daemon,
                command,
                params,
                attempt.min(255) as u8,
            );
            self.link.send(me, &msg).await?;
            let deadline = Instant::now() + self.settings.reply_timeout;
            let ack = sub
                .wait_for(deadline, |f| {
                    if !self.is_daemon(f) {
                        return None;
                    }
                    match &f.msg {
                        MavMessage::COMMAND_ACK(d)
                            if d.command == command
                                && d.target_system == me.system_id
                                && d.target_component == me.component_id =>
                        {
                            Some((d.result, d.result_param2))
                        }
                        MavMessage::STATUSTEXT(d) => {
                            let t = texts.push(f.source(), d)?.text;
                            if t.starts_with(TEXT_ACCEPTED) || t.starts_with(TEXT_REFUSED) {
                                text = Some(t);
                            }
                            None
                        }
                        _ => None,
                    }
                })
                .await?;
            let Some((result, code)) = ack else { continue };
            if result == MavResult::MAV_RESULT_ACCEPTED {
                return Ok(Ack { text, target: None });
            }
            if text.is_none() {
                // The reason usually follows the ACK; give it a moment.
                let deadline = Instant::now() + self.settings.reply_timeout;
                text = sub
                    .wait_for(deadline, |f| match &f.msg {
                        MavMessage::STATUSTEXT(d) if self.is_daemon(f) => {
                            let t = texts.push(f.source(), d)?.text;
                            t.starts_with(TEXT_REFUSED).then_some(t)
                        }
                        _ => None,
                    })
                    .await?;
            }
            return Err(ClientError::Refused {
                what: what.to_string(),
                result: Some(result),
                code,
                text: text.or_else(|| Some(format!("COMMAND_ACK {result:?} ({code})"))),
            });
        }
        Err(ClientError::NoAnswer {
            what: what.to_string(),
            daemon: self.settings.daemon,
            attempts: self.settings.attempts,
            timeout_s: self.settings.reply_timeout.as_secs_f64(),
        })
    }

    /// Read one of rovctl's parameters.
    pub async fn read_param(&self, name: &str) -> Result<f32, ClientError> {
        let request = MavMessage::PARAM_REQUEST_READ(super::dialect::PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.settings.daemon.system_id,
            target_component: self.settings.daemon.component_id,
            param_id: super::ardusub::param_id(name)?,
        });
        let mut sub = self.link.subscribe();
        for _ in 0..self.settings.attempts {
            self.link.send(self.settings.me, &request).await?;
            let deadline = Instant::now() + self.settings.reply_timeout;
            let value = sub
                .wait_for(deadline, |f| match &f.msg {
                    MavMessage::PARAM_VALUE(d)
                        if self.is_daemon(f) && name_of(&d.param_id) == name =>
                    {
                        Some(d.param_value)
                    }
                    _ => None,
                })
                .await?;
            if let Some(v) = value {
                return Ok(v);
            }
        }
        Err(ClientError::NoAnswer {
            what: format!("parameter {name}"),
            daemon: self.settings.daemon,
            attempts: self.settings.attempts,
            timeout_s: self.settings.reply_timeout.as_secs_f64(),
        })
    }
}

/// The daemon-state name for a heartbeat custom_mode.
pub fn daemon_state_name(custom_mode: u32) -> &'static str {
    [
        DaemonState::Starting,
        DaemonState::Idle,
        DaemonState::Engaged,
        DaemonState::HandedOver,
        DaemonState::Fault,
        DaemonState::Stopping,
    ]
    .into_iter()
    .find(|s| *s as u32 == custom_mode)
    .map_or("unknown", DaemonState::name)
}

/// Whether an echoed target equals an absolute goto on every axis the goto sets (f32 precision).
fn echoes(goto: &Goto, echoed: &TargetNed) -> bool {
    let near = |want: Option<f64>, got: f64| want.map_or(true, |w| (w - got).abs() <= 1e-3);
    near(goto.x_m, echoed.north_m)
        && near(goto.y_m, echoed.east_m)
        && near(goto.z_m, echoed.down_m)
        && near(goto.yaw_rad.map(operator::wrap_pi), echoed.yaw_rad)
}
