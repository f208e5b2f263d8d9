//! [`ArduSubSession`]: the conversation with ArduSub that the daemon's start-up, loop and shutdown use:
//! wait for its heartbeat, read / set / confirm parameters, find the GCS system id overrides must come
//! from, set stream rates (COMMAND_ACK checked), and send RC_CHANNELS_OVERRIDE.
//!
//! Request/response pairs are matched on content (PARAM_VALUE by name, COMMAND_ACK by command id from
//! the autopilot), retried a configured number of times, and end in an error that names what did not
//! answer. Commands are sent one at a time, because COMMAND_ACK carries only the command id.
//!
//! RC_CHANNELS_OVERRIDE: the eight PWMs are given in output-channel order (index k = output k + 1, as
//! `actuation` produces them) and placed on the RC channels the [`ChannelMap`] names; every other
//! channel (1..18) carries 65535, which ArduPilot reads as "ignore this field" (for 9..18, 0 would also
//! do; 65535 is unambiguous on all of them). The frame is sent as (GCS system id, 191).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::types::CharArray;
use tokio::time::Instant;

use super::dialect::{
    MavCmd, MavParamType, MavResult, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    RC_CHANNELS_OVERRIDE_DATA,
};
use super::operator::command_long;
use super::params::{name_of, PARAM_NAME_LEN};
use super::status::{self, DaemonState};
use super::telemetry::Heartbeat;
use super::{Frame, Ident, Link, LinkError, MavMessage, COMPONENT_ID};

/// "Ignore this channel" in RC_CHANNELS_OVERRIDE.
pub const RC_IGNORE: u16 = u16::MAX;

/// Number of RC channels in RC_CHANNELS_OVERRIDE (MAVLink 2).
pub const RC_CHANNELS: u8 = 18;

/// PWM values accepted for an override, µs: the generic servo pulse range. Anything outside (in
/// particular 0 = release and 65535 = ignore) is a bug upstream and is refused, not sent.
pub const OVERRIDE_PWM_RANGE_US: std::ops::RangeInclusive<u16> = 800..=2200;

/// Timing and identity of the session.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionSettings {
    /// rovctl's system id (the vehicle's, default 1); rovctl is component 191 of it.
    pub vehicle_system_id: u8,
    /// Accept only this autopilot system id (`None`: the first ArduSub heartbeat).
    pub autopilot_system_id: Option<u8>,
    /// How long to wait for ArduSub's first heartbeat.
    pub heartbeat_timeout: Duration,
    /// How long to wait for one reply (PARAM_VALUE, COMMAND_ACK) before asking again.
    pub reply_timeout: Duration,
    /// How many times to ask before giving up.
    pub attempts: u32,
}

impl Default for SessionSettings {
    fn default() -> Self {
        Self {
            vehicle_system_id: 1,
            autopilot_system_id: None,
            heartbeat_timeout: Duration::from_secs(10),
            reply_timeout: Duration::from_secs(1),
            attempts: 3,
        }
    }
}

impl SessionSettings {
    /// rovctl's identity for heartbeats, status and requests.
    pub fn vehicle(&self) -> Ident {
        Ident::new(self.vehicle_system_id, COMPONENT_ID)
    }
}

/// A stream rate to request with MAV_CMD_SET_MESSAGE_INTERVAL.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StreamRequest {
    pub message_id: u32,
    /// Interval in µs; −1 disables, 0 restores the autopilot's default.
    pub interval_us: f32,
    /// Whether failing to set it is fatal (VISION_POSITION_DELTA comes from the DVL extension, not
    /// from ArduSub, and is answered with a failure: not required).
    pub required: bool,
}

impl StreamRequest {
    /// A request by message name at `rate_hz`, or `None` for an unknown name or a non-positive rate.
    pub fn at_hz(message: &str, rate_hz: f64, required: bool) -> Option<Self> {
        let message_id = message_id(message)?;
        (rate_hz.is_finite() && rate_hz > 0.0).then(|| Self {
            message_id,
            interval_us: (1e6 / rate_hz) as f32,
            required,
        })
    }
}

/// The id of a message of the dialect, by name (e.g. "ATTITUDE" → 30).
pub fn message_id(name: &str) -> Option<u32> {
    <MavMessage as mavlink::Message>::message_id_from_name(name)
}

/// One stream request's outcome.
#[derive(Debug)]
pub struct StreamOutcome {
    pub request: StreamRequest,
    pub result: Result<(), LinkError>,
}

/// Which RC channel carries each output's PWM. `rc_channels[k]` (1..=18) carries output k + 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChannelMap {
    rc_channels: [u8; 8],
}

impl ChannelMap {
    /// Validate a map: channels 1..=18, all different.
    pub fn new(rc_channels: [u8; 8]) -> Result<Self, LinkError> {
        for (k, &c) in rc_channels.iter().enumerate() {
            if !(1..=RC_CHANNELS).contains(&c) {
                return Err(LinkError::invalid(
                    format!("channel map output {}", k + 1),
                    format!("RC channel {c} outside 1..={RC_CHANNELS}"),
                ));
            }
            if rc_channels[..k].contains(&c) {
                return Err(LinkError::invalid(
                    format!("channel map output {}", k + 1),
                    format!("RC channel {c} is already used by another output"),
                ));
            }
        }
        Ok(Self { rc_channels })
    }

    /// Output k + 1 on RC channel k + 1.
    pub const fn identity() -> Self {
        Self {
            rc_channels: [1, 2, 3, 4, 5, 6, 7, 8],
        }
    }

    pub fn rc_channels(&self) -> [u8; 8] {
        self.rc_channels
    }
}

/// RC_CHANNELS_OVERRIDE to `target` with `pwm_us[k]` on RC channel `map[k]`, 65535 elsewhere.
pub fn rc_override(
    target: Ident,
    map: &ChannelMap,
    pwm_us: &[u16; 8],
) -> Result<MavMessage, LinkError> {
    let mut ch = [RC_IGNORE; RC_CHANNELS as usize];
    for (k, (&pwm, &c)) in pwm_us.iter().zip(map.rc_channels.iter()).enumerate() {
        if !OVERRIDE_PWM_RANGE_US.contains(&pwm) {
            return Err(LinkError::invalid(
                format!("override output {}", k + 1),
                format!(
                    "{pwm} µs outside {}..={} µs",
                    OVERRIDE_PWM_RANGE_US.start(),
                    OVERRIDE_PWM_RANGE_US.end()
                ),
            ));
        }
        ch[usize::from(c) - 1] = pwm;
    }
    Ok(MavMessage::RC_CHANNELS_OVERRIDE(
        RC_CHANNELS_OVERRIDE_DATA {
            chan1_raw: ch[0],
            chan2_raw: ch[1],
            chan3_raw: ch[2],
            chan4_raw: ch[3],
            chan5_raw: ch[4],
            chan6_raw: ch[5],
            chan7_raw: ch[6],
            chan8_raw: ch[7],
            target_system: target.system_id,
            target_component: target.component_id,
            chan9_raw: ch[8],
            chan10_raw: ch[9],
            chan11_raw: ch[10],
            chan12_raw: ch[11],
            chan13_raw: ch[12],
            chan14_raw: ch[13],
            chan15_raw: ch[14],
            chan16_raw: ch[15],
            chan17_raw: ch[16],
            chan18_raw: ch[17],
        },
    ))
}

/// Result of comparing SERVO_OUTPUT_RAW with what was commanded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputCheck {
    /// The outputs equal one of the recent commands (within tolerance).
    Match,
    /// Nothing has been commanded yet.
    NothingSent,
    /// An output emits no pulse (0): in deadman mode, the script is not running.
    NoPulse { output: u8 },
    /// An output differs from every recent command: someone else drives it. `sent` is the latest
    /// command's value.
    Mismatch {
        output: u8,
        sent_us: u16,
        seen_us: u16,
    },
}

/// Compare one observed output vector against one command.
pub fn compare_outputs(sent_us: &[u16; 8], seen_us: &[u16; 8], tolerance_us: u16) -> OutputCheck {
    for k in 0..8 {
        if seen_us[k] == 0 && sent_us[k] != 0 {
            return OutputCheck::NoPulse {
                output: k as u8 + 1,
            };
        }
    }
    for k in 0..8 {
        if sent_us[k].abs_diff(seen_us[k]) > tolerance_us {
            return OutputCheck::Mismatch {
                output: k as u8 + 1,
                sent_us: sent_us[k],
                seen_us: seen_us[k],
            };
        }
    }
    OutputCheck::Match
}

/// Number of recent commands an observation may match (SERVO_OUTPUT_RAW lags the command by one to a
/// few control cycles).
const OUTPUT_HISTORY: usize = 8;

/// Most reports the mismatch count can be taken over: the monitor keeps one bit per report in a `u64`.
pub const MISMATCH_WINDOW_MAX: u32 = u64::BITS;

/// Checks SERVO_OUTPUT_RAW against the last few commands and counts the reports that matched none of
/// them among the last `window` reports (k of the last M), so an intruder that shows in only some of
/// the reports (it writes more often than rovctl, or in bursts) is counted as well as one that shows in
/// all of them; the daemon turns a count at its limit into a fault. A run of n mismatches in a row is n
/// in the window, so a persistent intruder trips as fast as a count of consecutive mismatches would.
/// Allocation-free: the window is a bit history, newest report in bit 0.
#[derive(Clone, Debug)]
pub struct OutputMonitor {
    recent: [[u16; 8]; OUTPUT_HISTORY],
    count: usize,
    next: usize,
    tolerance_us: u16,
    /// Reports the count is taken over, 1..=[`MISMATCH_WINDOW_MAX`].
    window: u32,
    /// One bit per report of the window, newest in bit 0: 1 = it matched no recent command.
    bad_bits: u64,
    consecutive_bad: u32,
}

impl OutputMonitor {
    /// A monitor comparing within `tolerance_us` and counting over the last `window` reports
    /// (clamped to 1..=[`MISMATCH_WINDOW_MAX`]; the daemon's configuration refuses anything outside).
    pub fn new(tolerance_us: u16, window: u32) -> Self {
        Self {
            recent: [[0; 8]; OUTPUT_HISTORY],
            count: 0,
            next: 0,
            tolerance_us,
            window: window.clamp(1, MISMATCH_WINDOW_MAX),
            bad_bits: 0,
            consecutive_bad: 0,
        }
    }

    /// Remember a command just sent.
    pub fn record_sent(&mut self, pwm_us: &[u16; 8]) {
        self.recent[self.next] = *pwm_us;
        self.next = (self.next + 1) % OUTPUT_HISTORY;
        self.count = (self.count + 1).min(OUTPUT_HISTORY);
    }

    /// Compare an observation; updates the window and the consecutive-mismatch count. A report before
    /// anything was sent ([`OutputCheck::NothingSent`]) is not counted either way.
    pub fn check(&mut self, seen_us: &[u16; 8]) -> OutputCheck {
        if self.count == 0 {
            return OutputCheck::NothingSent;
        }
        let latest = self.recent[(self.next + OUTPUT_HISTORY - 1) % OUTPUT_HISTORY];
        let any_match = self.recent[..self.count]
            .iter()
            .any(|sent| compare_outputs(sent, seen_us, self.tolerance_us) == OutputCheck::Match);
        let verdict = if any_match {
            OutputCheck::Match
        } else {
            compare_outputs(&latest, seen_us, self.tolerance_us)
        };
        let bad = verdict != OutputCheck::Match;
        self.bad_bits = ((self.bad_bits << 1) | u64::from(bad)) & self.window_mask();
        self.consecutive_bad = if bad {
            self.consecutive_bad.saturating_add(1)
        } else {
            0
        };
        verdict
    }

    /// Reports among the last [`Self::window`] that matched no recent command.
    pub fn mismatches_in_window(&self) -> u32 {
        self.bad_bits.count_ones()
    }

    /// Reports the mismatch count is taken over.
    pub fn window(&self) -> u32 {
        self.window
    }

    /// Observations in a row that matched no recent command.
    pub fn consecutive_mismatches(&self) -> u32 {
        self.consecutive_bad
    }

    /// Forget the commands and the window (e.g. after a mode change).
    pub fn reset(&mut self) {
        *self = Self::new(self.tolerance_us, self.window);
    }

    fn window_mask(&self) -> u64 {
        u64::MAX >> (MISMATCH_WINDOW_MAX - self.window)
    }
}

/// A parameter name as a 16-byte NUL-padded param_id.
pub fn param_id(name: &str) -> Result<CharArray<PARAM_NAME_LEN>, LinkError> {
    if name.is_empty() || name.len() > PARAM_NAME_LEN || !name.bytes().all(|b| b.is_ascii_graphic())
    {
        return Err(LinkError::Param {
            name: name.to_string(),
            reason: format!("a parameter name is 1..={PARAM_NAME_LEN} printable ASCII bytes"),
        });
    }
    Ok(CharArray::from(name))
}

/// Whether an echoed value confirms a set, for the parameter's type.
fn confirms(sent: f32, echoed: f32, kind: MavParamType) -> bool {
    match kind {
        MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64 => {
            (sent - echoed).abs() <= 1e-6 * sent.abs().max(1.0)
        }
        _ => sent.round() == echoed.round(),
    }
}

/// The session with one ArduSub autopilot.
pub struct ArduSubSession {
    link: Arc<Link>,
    settings: SessionSettings,
    autopilot: Ident,
    heartbeat: Heartbeat,
    gcs_system_id: Option<u8>,
    param_types: Mutex<HashMap<String, MavParamType>>,
    commands: tokio::sync::Mutex<()>,
}

impl ArduSubSession {
    /// Wait for ArduSub's heartbeat (sending ours once a second meanwhile, so a UDP server on the
    /// other side learns where we are) and start the session.
    pub async fn connect(link: Arc<Link>, settings: SessionSettings) -> Result<Self, LinkError> {
        let (autopilot, heartbeat) = wait_for_autopilot(&link, &settings).await?;
        tracing::info!(
            "ArduSub {} on {}: mode {}, {}",
            autopilot,
            link.address(),
            heartbeat.mode_name(),
            if heartbeat.armed { "ARMED" } else { "disarmed" }
        );
        Ok(Self {
            link,
            settings,
            autopilot,
            heartbeat,
            gcs_system_id: None,
            param_types: Mutex::new(HashMap::new()),
            commands: tokio::sync::Mutex::new(()),
        })
    }

    pub fn link(&self) -> &Arc<Link> {
        &self.link
    }

    /// The autopilot's identity (system id, component id).
    pub fn autopilot(&self) -> Ident {
        self.autopilot
    }

    /// The heartbeat that started the session.
    pub fn first_heartbeat(&self) -> &Heartbeat {
        &self.heartbeat
    }

    /// rovctl's identity: (vehicle system id, 191).
    pub fn vehicle(&self) -> Ident {
        self.settings.vehicle()
    }

    pub fn settings(&self) -> &SessionSettings {
        &self.settings
    }

    /// Whether a frame comes from this autopilot.
    pub fn is_from_autopilot(&self, frame: &Frame) -> bool {
        frame.source() == self.autopilot
    }

    /// The identity overrides go out as: (GCS system id, 191), once [`Self::read_gcs_sysid`] ran.
    pub fn override_sender(&self) -> Option<Ident> {
        self.gcs_system_id.map(|s| Ident::new(s, COMPONENT_ID))
    }

    /// Read one parameter (PARAM_REQUEST_READ → PARAM_VALUE), asking up to `attempts` times.
    /// A PARAM_ERROR from the autopilot (newer firmware) ends the wait at once.
    pub async fn read_param(&self, name: &str) -> Result<f32, LinkError> {
        let id = param_id(name)?;
        let request = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.autopilot.system_id,
            target_component: self.autopilot.component_id,
            param_id: id,
        });
        let mut sub = self.link.subscribe();
        for _ in 0..self.settings.attempts {
            self.link.send(self.vehicle(), &request).await?;
            let deadline = Instant::now() + self.settings.reply_timeout;
            let reply = sub
                .wait_for(deadline, |f| {
                    if f.source() != self.autopilot {
                        return None;
                    }
                    match &f.msg {
                        MavMessage::PARAM_VALUE(d) if name_of(&d.param_id) == name => {
                            Some(Ok((d.param_value, d.param_type)))
                        }
                        MavMessage::PARAM_ERROR(d) if name_of(&d.param_id) == name => {
                            Some(Err(d.error))
                        }
                        _ => None,
                    }
                })
                .await?;
            match reply {
                Some(Ok((value, kind))) => {
                    if !value.is_finite() {
                        return Err(LinkError::Param {
                            name: name.to_string(),
                            reason: format!("autopilot reports a non-finite value {value}"),
                        });
                    }
                    self.param_types
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .insert(name.to_string(), kind);
                    return Ok(value);
                }
                Some(Err(error)) => {
                    return Err(LinkError::Param {
                        name: name.to_string(),
                        reason: format!("autopilot answered {error:?}"),
                    })
                }
                None => {}
            }
        }
        Err(self.no_answer(name, "PARAM_VALUE"))
    }

    /// Read several parameters (to save them before changing anything).
    pub async fn read_params(&self, names: &[&str]) -> Result<Vec<(String, f32)>, LinkError> {
        let mut out = Vec::with_capacity(names.len());
        for name in names {
            out.push((name.to_string(), self.read_param(name).await?));
        }
        Ok(out)
    }

    /// Set a parameter and confirm it by the autopilot's PARAM_VALUE echo; retry, then fail with the
    /// value the autopilot last reported.
    pub async fn set_param_confirmed(&self, name: &str, value: f32) -> Result<(), LinkError> {
        let id = param_id(name)?;
        if !value.is_finite() {
            return Err(LinkError::Param {
                name: name.to_string(),
                reason: format!("refusing to set a non-finite value {value}"),
            });
        }
        // ArduPilot ignores param_type on PARAM_SET and uses its own; send the type it reported.
        let kind = self
            .param_types
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .get(name)
            .copied()
            .unwrap_or(MavParamType::MAV_PARAM_TYPE_REAL32);
        let request = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: self.autopilot.system_id,
            target_component: self.autopilot.component_id,
            param_id: id,
            param_type: kind,
        });
        let mut sub = self.link.subscribe();
        let mut last_echo: Option<f32> = None;
        for _ in 0..self.settings.attempts {
            self.link.send(self.vehicle(), &request).await?;
            let deadline = Instant::now() + self.settings.reply_timeout;
            // Keep waiting past a stale echo (another client may have asked for the old value).
            let confirmed = sub
                .wait_for(deadline, |f| match &f.msg {
                    MavMessage::PARAM_VALUE(d)
                        if f.source() == self.autopilot && name_of(&d.param_id) == name =>
                    {
                        last_echo = Some(d.param_value);
                        confirms(value, d.param_value, d.param_type).then_some(())
                    }
                    _ => None,
                })
                .await?;
            if confirmed.is_some() {
                return Ok(());
            }
        }
        Err(match last_echo {
            Some(echo) => LinkError::Param {
                name: name.to_string(),
                reason: format!(
                    "set to {value}, but the autopilot still reports {echo} after {} attempts",
                    self.settings.attempts
                ),
            },
            None => self.no_answer(name, "PARAM_VALUE echo"),
        })
    }

    /// Set several parameters, each confirmed; stops at the first failure (the caller restores).
    pub async fn set_params_confirmed<S: AsRef<str>>(
        &self,
        params: &[(S, f32)],
    ) -> Result<(), LinkError> {
        for (name, value) in params {
            self.set_param_confirmed(name.as_ref(), *value).await?;
        }
        Ok(())
    }

    /// Read the system id ArduSub accepts overrides from: MAV_GCS_SYSID, or SYSID_MYGCS on older
    /// firmware. Neither answering is an error: overrides from any other id are silently ignored.
    pub async fn read_gcs_sysid(&mut self) -> Result<u8, LinkError> {
        let (param, value) = match self.read_param("MAV_GCS_SYSID").await {
            Ok(v) => ("MAV_GCS_SYSID", v),
            Err(first) => match self.read_param("SYSID_MYGCS").await {
                Ok(v) => ("SYSID_MYGCS", v),
                Err(second) => {
                    return Err(LinkError::Param {
                        name: "MAV_GCS_SYSID / SYSID_MYGCS".to_string(),
                        reason: format!(
                            "neither answered ({first}; {second}); without it ArduSub ignores \
                             rovctl's overrides"
                        ),
                    })
                }
            },
        };
        if value.fract() != 0.0 || !(1.0..=255.0).contains(&value) {
            return Err(LinkError::Param {
                name: param.to_string(),
                reason: format!("{value} is not a system id in 1..=255"),
            });
        }
        let id = value as u8;
        tracing::info!("overrides go out as system {id} ({param})");
        self.gcs_system_id = Some(id);
        Ok(id)
    }

    /// Send COMMAND_LONG to the autopilot and wait for its COMMAND_ACK (ACCEPTED → Ok). Retries on
    /// silence and TEMPORARILY_REJECTED, waits through IN_PROGRESS, fails on any other result.
    pub async fn command(&self, command: MavCmd, params: [f32; 7]) -> Result<(), LinkError> {
        let _one_at_a_time = self.commands.lock().await;
        let me = self.vehicle();
        let mut sub = self.link.subscribe();
        let mut last = None;
        for attempt in 0..self.settings.attempts {
            let msg = command_long(self.autopilot, command, params, attempt.min(255) as u8);
            self.link.send(me, &msg).await?;
            let deadline = Instant::now() + self.settings.reply_timeout;
            let result = sub
                .wait_for(deadline, |f| match &f.msg {
                    MavMessage::COMMAND_ACK(d)
                        if f.source() == self.autopilot
                            && d.command == command
                            && (d.target_system == me.system_id || d.target_system == 0)
                            && d.result != MavResult::MAV_RESULT_IN_PROGRESS =>
                    {
                        Some(d.result)
                    }
                    _ => None,
                })
                .await?;
            match result {
                Some(MavResult::MAV_RESULT_ACCEPTED) => return Ok(()),
                Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED) => last = result,
                Some(other) => {
                    return Err(LinkError::Command {
                        command: format!("{command:?}"),
                        reason: format!("autopilot answered {other:?}"),
                    })
                }
                None => {}
            }
        }
        Err(LinkError::Command {
            command: format!("{command:?}"),
            reason: match last {
                Some(r) => format!("autopilot answered {r:?} {} times", self.settings.attempts),
                None => format!(
                    "no COMMAND_ACK from {} after {} attempts {:.1} s apart",
                    self.autopilot,
                    self.settings.attempts,
                    self.settings.reply_timeout.as_secs_f64()
                ),
            },
        })
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL for one message.
    pub async fn set_message_interval(
        &self,
        message_id: u32,
        interval_us: f32,
    ) -> Result<(), LinkError> {
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [message_id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    }

    /// Request every stream in turn. Fails if a *required* stream was refused; the outcomes of all
    /// are returned for logging. Call again periodically to re-assert the rates, since other clients
    /// on the link share them.
    pub async fn request_streams(
        &self,
        requests: &[StreamRequest],
    ) -> Result<Vec<StreamOutcome>, LinkError> {
        let mut outcomes = Vec::with_capacity(requests.len());
        for request in requests {
            let result = self
                .set_message_interval(request.message_id, request.interval_us)
                .await;
            if let (true, Err(e)) = (request.required, &result) {
                return Err(LinkError::Command {
                    command: format!("MAV_CMD_SET_MESSAGE_INTERVAL({})", request.message_id),
                    reason: format!("required stream: {e}"),
                });
            }
            outcomes.push(StreamOutcome {
                request: *request,
                result,
            });
        }
        Ok(outcomes)
    }

    /// Re-assert `requests` every `period` in a background task until the returned handle is
    /// aborted; failures are logged at warn level.
    pub fn spawn_stream_reassert(
        session: Arc<Self>,
        requests: Vec<StreamRequest>,
        period: Duration,
    ) -> tokio::task::JoinHandle<()> {
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            tick.tick().await;
            loop {
                tick.tick().await;
                match session.request_streams(&requests).await {
                    Ok(outcomes) => {
                        for o in outcomes.iter().filter(|o| o.result.is_err()) {
                            if let Err(e) = &o.result {
                                tracing::debug!("stream {}: {e}", o.request.message_id);
                            }
                        }
                    }
                    Err(e) => tracing::warn!("re-asserting stream rates: {e}"),
                }
            }
        })
    }

    /// Send the eight PWMs (output order) as RC_CHANNELS_OVERRIDE from (GCS system id, 191).
    pub async fn send_override(
        &self,
        map: &ChannelMap,
        pwm_us: &[u16; 8],
    ) -> Result<usize, LinkError> {
        let from = self.override_sender().ok_or_else(|| {
            LinkError::invalid(
                "RC_CHANNELS_OVERRIDE",
                "GCS system id unknown: call read_gcs_sysid first",
            )
        })?;
        let msg = rc_override(self.autopilot, map, pwm_us)?;
        self.link.send(from, &msg).await
    }

    /// Send rovctl's heartbeat.
    pub async fn send_heartbeat(&self, state: DaemonState) -> Result<usize, LinkError> {
        self.link
            .send(self.vehicle(), &status::heartbeat(state))
            .await
    }

    fn no_answer(&self, name: &str, what: &str) -> LinkError {
        LinkError::Param {
            name: name.to_string(),
            reason: format!(
                "no {what} from {} after {} requests {:.1} s apart",
                self.autopilot,
                self.settings.attempts,
                self.settings.reply_timeout.as_secs_f64()
            ),
        }
    }
}

/// Wait for an ArduSub heartbeat; see [`ArduSubSession::connect`].
pub async fn wait_for_autopilot(
    link: &Link,
    settings: &SessionSettings,
) -> Result<(Ident, Heartbeat), LinkError> {
    let mut sub = link.subscribe();
    let start = Instant::now();
    let deadline = start + settings.heartbeat_timeout;
    let mut next_beat = start;
    let mut others: Vec<String> = Vec::new();
    loop {
        let now = Instant::now();
        if now >= next_beat {
            link.send(
                settings.vehicle(),
                &status::heartbeat(DaemonState::Starting),
            )
            .await?;
            next_beat = now + Duration::from_secs(1);
        }
        let Some(frame) = sub.next_before(deadline.min(next_beat)).await? else {
            if Instant::now() >= deadline {
                break;
            }
            continue;
        };
        let MavMessage::HEARTBEAT(d) = &frame.msg else {
            continue;
        };
        let source = frame.source();
        let heartbeat = Heartbeat {
            mavtype: d.mavtype,
            autopilot: d.autopilot,
            armed: d
                .base_mode
                .contains(super::dialect::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode: d.custom_mode,
            system_status: d.system_status,
        };
        let wanted_system = settings
            .autopilot_system_id
            .map_or(true, |s| s == source.system_id);
        if heartbeat.is_ardusub() && wanted_system {
            return Ok((source, heartbeat));
        }
        if source != settings.vehicle() {
            let seen = format!("{source} {:?}/{:?}", d.mavtype, d.autopilot);
            if !others.contains(&seen) && others.len() < 8 {
                others.push(seen);
            }
        }
    }
    Err(LinkError::NoHeartbeat {
        address: link.address().to_string(),
        wanted: settings
            .autopilot_system_id
            .map(|s| format!(", system {s}"))
            .unwrap_or_default(),
        timeout_s: settings.heartbeat_timeout.as_secs_f64(),
        seen: if others.is_empty() {
            "no heartbeat at all: check the address, cable and the autopilot's output".to_string()
        } else {
            format!("heard only: {}", others.join(", "))
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn override_places_outputs_on_their_channels() {
        let map = ChannelMap::new([3, 1, 2, 4, 9, 10, 11, 18]).unwrap();
        let pwm = [1101, 1202, 1303, 1404, 1505, 1606, 1707, 1808];
        let MavMessage::RC_CHANNELS_OVERRIDE(d) =
            rc_override(Ident::new(1, 1), &map, &pwm).unwrap()
        else {
            panic!()
        };
        assert_eq!(
            (d.chan3_raw, d.chan1_raw, d.chan2_raw, d.chan4_raw),
            (1101, 1202, 1303, 1404)
        );
        assert_eq!(
            (d.chan9_raw, d.chan10_raw, d.chan11_raw, d.chan18_raw),
            (1505, 1606, 1707, 1808)
        );
        for ignored in [
            d.chan5_raw,
            d.chan6_raw,
            d.chan7_raw,
            d.chan8_raw,
            d.chan12_raw,
            d.chan13_raw,
            d.chan14_raw,
            d.chan15_raw,
            d.chan16_raw,
            d.chan17_raw,
        ] {
            assert_eq!(ignored, 65535);
        }
        assert_eq!((d.target_system, d.target_component), (1, 1));
    }

    #[test]
    fn override_refuses_sentinels() {
        let map = ChannelMap::identity();
        let mut pwm = [1500; 8];
        pwm[4] = 0;
        let e = rc_override(Ident::new(1, 1), &map, &pwm).unwrap_err();
        assert!(e.to_string().contains("override output 5"), "{e}");
        pwm[4] = 65535;
        assert!(rc_override(Ident::new(1, 1), &map, &pwm).is_err());
    }

    #[test]
    fn channel_map_validation() {
        assert!(ChannelMap::new([1, 2, 3, 4, 5, 6, 7, 7]).is_err());
        assert!(ChannelMap::new([0, 2, 3, 4, 5, 6, 7, 8]).is_err());
        assert!(ChannelMap::new([1, 2, 3, 4, 5, 6, 7, 19]).is_err());
    }

    #[test]
    fn output_monitor_tolerates_lag_and_flags_others() {
        let mut m = OutputMonitor::new(2, 40);
        assert_eq!(m.check(&[1500; 8]), OutputCheck::NothingSent);
        m.record_sent(&[1500; 8]);
        m.record_sent(&[1600; 8]);
        // The autopilot still shows the previous command: fine.
        assert_eq!(m.check(&[1500; 8]), OutputCheck::Match);
        assert_eq!(m.check(&[1601; 8]), OutputCheck::Match);
        let mut other = [1600; 8];
        other[6] = 1900;
        assert_eq!(
            m.check(&other),
            OutputCheck::Mismatch {
                output: 7,
                sent_us: 1600,
                seen_us: 1900
            }
        );
        assert_eq!(m.check(&[0; 8]), OutputCheck::NoPulse { output: 1 });
        assert_eq!(m.consecutive_mismatches(), 2);
        assert_eq!(m.check(&[1600; 8]), OutputCheck::Match);
        assert_eq!(m.consecutive_mismatches(), 0);
        // A match ends the run but not the window's memory of the two.
        assert_eq!(m.mismatches_in_window(), 2);
    }

    /// A daemon-like loop: two commands per report (rovctl at 20 Hz, SERVO_OUTPUT_RAW at 10 Hz), the
    /// commands changing every time; `intruded(i)` says whether report i (1-based) shows channel 1 at
    /// 1800 µs instead of rovctl's latest command. Returns the window's count after each report.
    fn counts(m: &mut OutputMonitor, reports: usize, intruded: impl Fn(usize) -> bool) -> Vec<u32> {
        let mut out = Vec::with_capacity(reports);
        for i in 1..=reports {
            let mut cmd = [1500; 8];
            for half in 0..2u16 {
                cmd = [1500 + ((i as u16 * 2 + half) % 7) * 20; 8];
                m.record_sent(&cmd);
            }
            let mut seen = cmd;
            if intruded(i) {
                seen[0] = 1800;
            }
            m.check(&seen);
            out.push(m.mismatches_in_window());
        }
        out
    }

    /// Index (1-based) of the first report at which the count reached `limit`.
    fn tripped_at(counts: &[u32], limit: u32) -> Option<usize> {
        counts.iter().position(|&n| n >= limit).map(|i| i + 1)
    }

    #[test]
    fn an_intruder_seen_in_one_report_of_three_trips_within_the_window() {
        let mut m = OutputMonitor::new(10, 40);
        let n = counts(&mut m, 200, |i| i % 3 == 0);
        // Reports 3, 6, ..., 30 are its tenth: inside the first window of 40, never two in a row.
        assert_eq!(tripped_at(&n, 10), Some(30));
        assert!(m.consecutive_mismatches() <= 1);
        // Once the window is full it holds 13 or 14 of its reports (40 / 3), above the limit for good.
        assert!(n[40..].iter().all(|&k| (13..=14).contains(&k)), "{n:?}");
    }

    #[test]
    fn ten_in_a_row_still_trip_at_the_tenth() {
        let mut m = OutputMonitor::new(10, 40);
        // 50 clean reports, then the intruder in every report from the 51st on.
        let n = counts(&mut m, 70, |i| i > 50);
        assert_eq!(tripped_at(&n, 10), Some(60));
        assert_eq!(m.consecutive_mismatches(), 20);
        // Nine in a row and a clean one: nine, one short.
        let mut m = OutputMonitor::new(10, 40);
        let n = counts(&mut m, 60, |i| (41..=49).contains(&i));
        assert_eq!(n.iter().max(), Some(&9));
        assert_eq!(m.consecutive_mismatches(), 0);
    }

    #[test]
    fn isolated_glitches_never_trip() {
        // One report in 20 off (a legitimate glitch rate): a window of 40 never holds more than two.
        let mut m = OutputMonitor::new(10, 40);
        let n = counts(&mut m, 2000, |i| i % 20 == 7);
        assert_eq!(n.iter().max(), Some(&2));
        assert_eq!(tripped_at(&n, 10), None);
        // At the widest window, 64: four at most.
        let mut m = OutputMonitor::new(10, 64);
        let n = counts(&mut m, 2000, |i| i % 20 == 7);
        assert_eq!(n.iter().max(), Some(&4));
    }

    #[test]
    fn mismatches_leave_the_window() {
        let mut m = OutputMonitor::new(10, 40);
        let n = counts(&mut m, 80, |i| i <= 40);
        assert_eq!(n[39], 40);
        // Report 41 pushes the first one out; after 40 clean ones none is left.
        assert_eq!(n[40], 39);
        assert_eq!(n[79], 0);
        // The widest window counts all 64; a window of one at most one; beyond 64 is clamped.
        for (window, full) in [(64, 64), (1, 1), (1000, 64), (0, 1)] {
            let mut m = OutputMonitor::new(10, window);
            let n = counts(&mut m, 100, |_| true);
            assert_eq!(n[99], full, "window {window}");
            assert_eq!(m.window(), full);
        }
    }

    #[test]
    fn reset_clears_the_window() {
        let mut m = OutputMonitor::new(10, 40);
        let n = counts(&mut m, 30, |i| i % 3 == 0);
        assert_eq!(n[29], 10);
        m.reset();
        assert_eq!(m.mismatches_in_window(), 0);
        assert_eq!(m.consecutive_mismatches(), 0);
        assert_eq!(m.window(), 40);
        // The commands are forgotten too: nothing to compare with until the next one is sent.
        assert_eq!(m.check(&[1800; 8]), OutputCheck::NothingSent);
        assert_eq!(m.mismatches_in_window(), 0);
        let n = counts(&mut m, 3, |i| i == 3);
        assert_eq!(n, [0u32, 0, 1]);
    }

    #[test]
    fn stream_request_by_name() {
        let r = StreamRequest::at_hz("ATTITUDE", 50.0, true).unwrap();
        assert_eq!(r.message_id, 30);
        assert_eq!(r.interval_us, 20_000.0);
        assert_eq!(message_id("SCALED_PRESSURE2"), Some(137));
        assert_eq!(message_id("VISION_POSITION_DELTA"), Some(11011));
        assert!(StreamRequest::at_hz("NOT_A_MESSAGE", 1.0, true).is_none());
        assert!(StreamRequest::at_hz("ATTITUDE", 0.0, true).is_none());
    }

    #[test]
    fn echo_confirmation_by_type() {
        assert!(confirms(94.0, 94.0, MavParamType::MAV_PARAM_TYPE_INT16));
        assert!(!confirms(94.0, 33.0, MavParamType::MAV_PARAM_TYPE_INT16));
        assert!(confirms(0.1, 0.1, MavParamType::MAV_PARAM_TYPE_REAL32));
        assert!(!confirms(0.1, 0.2, MavParamType::MAV_PARAM_TYPE_REAL32));
    }
}
