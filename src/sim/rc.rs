//! RC input as ArduPilot's `RC_Channel` keeps it: an override per channel with a timeout, and a raw
//! input value that is what every consumer (mixer, passthrough outputs) reads.
//!
//! Each update, channel by channel: an active override (value > 0, younger than RC_OVERRIDE_TIME, or
//! RC_OVERRIDE_TIME = -1) writes the raw input; otherwise a receiver, if there is one, writes it; otherwise
//! **nothing writes it and it keeps its last value**. A ROV has no receiver, so when the overrides stop (the
//! sender dies, the tether drops) or a channel is released, the input stays where the last override put it.
//! That is the passthrough hazard: an output copying this input keeps driving its thruster.
//!
//! RC_CHANNELS_OVERRIDE field rules: channels 1..8, 65535 = leave alone, 0 = release; channels 9..18,
//! 0 and 65535 = leave alone, 65534 = release. RC_OVERRIDE_TIME = 0 disables overrides.

/// Channels ArduPilot keeps (RC_CHANNELS_OVERRIDE carries 18).
pub const N_CHANNELS: usize = 18;

/// "Leave this channel alone" on channels 1..8 and 9..18.
pub const OVERRIDE_IGNORE: u16 = u16::MAX;
/// "Release this channel" on channels 9..18 (1..8 use 0).
pub const OVERRIDE_RELEASE_HIGH: u16 = u16::MAX - 1;

/// Raw values the sticks-centred receiver gives when SIM_RC_FAIL = 0 (µs).
pub const RECEIVER_CENTRED_US: u16 = 1500;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Channel {
    /// Raw input (µs); 0 = never had a value.
    radio_in: u16,
    /// Override value; 0 = none.
    override_us: u16,
    /// When the override was last set (sim µs).
    override_at_us: u64,
}

/// The 18 RC inputs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RcInput {
    channels: [Channel; N_CHANNELS],
}

impl RcInput {
    /// Raw input of channel `ch` (1-based), 0 if it never had one.
    pub fn radio_in(&self, ch: usize) -> u16 {
        self.channels
            .get(ch.wrapping_sub(1))
            .map_or(0, |c| c.radio_in)
    }

    /// All raw inputs, channel 1 first.
    pub fn radio_in_all(&self) -> [u16; N_CHANNELS] {
        self.channels.map(|c| c.radio_in)
    }

    /// Sets (or with 0, releases) the override of channel `ch` (1-based) at `now_us`.
    pub fn set_override(&mut self, ch: usize, value_us: u16, now_us: u64) {
        if let Some(c) = self.channels.get_mut(ch.wrapping_sub(1)) {
            c.override_us = value_us;
            c.override_at_us = now_us;
        }
    }

    /// Applies one RC_CHANNELS_OVERRIDE's 18 fields with ArduPilot's ignore/release rules.
    pub fn apply_override_message(&mut self, fields: &[u16; N_CHANNELS], now_us: u64) {
        for (i, &v) in fields.iter().enumerate() {
            let ch = i + 1;
            if ch <= 8 {
                match v {
                    OVERRIDE_IGNORE => {}
                    0 => self.set_override(ch, 0, now_us),
                    v => self.set_override(ch, v, now_us),
                }
            } else {
                match v {
                    0 | OVERRIDE_IGNORE => {}
                    OVERRIDE_RELEASE_HIGH => self.set_override(ch, 0, now_us),
                    v => self.set_override(ch, v, now_us),
                }
            }
        }
    }

    /// True when channel `ch`'s override is in force at `now_us`.
    pub fn has_override(&self, ch: usize, now_us: u64, override_time_s: f32) -> bool {
        self.channels
            .get(ch.wrapping_sub(1))
            .is_some_and(|c| override_active(c, now_us, override_time_s))
    }

    /// One `RC_Channels::read_input` pass: overrides, then the receiver, else the last value stays.
    pub fn update(&mut self, now_us: u64, override_time_s: f32, receiver: bool) {
        for c in &mut self.channels {
            if override_active(c, now_us, override_time_s) {
                c.radio_in = c.override_us;
            } else if receiver {
                c.radio_in = RECEIVER_CENTRED_US;
            }
        }
    }

    /// Power-on state: no input, no overrides.
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

fn override_active(c: &Channel, now_us: u64, override_time_s: f32) -> bool {
    if c.override_us == 0 {
        return false;
    }
    if override_time_s < 0.0 {
        return true;
    }
    let age_s = now_us.saturating_sub(c.override_at_us) as f64 * 1e-6;
    override_time_s > 0.0 && age_s < override_time_s as f64
}

/// Rebuilds the 18 fields of an RC_CHANNELS_OVERRIDE message in channel order.
pub fn override_fields(
    m: &mavlink::dialects::ardupilotmega::RC_CHANNELS_OVERRIDE_DATA,
) -> [u16; N_CHANNELS] {
    [
        m.chan1_raw,
        m.chan2_raw,
        m.chan3_raw,
        m.chan4_raw,
        m.chan5_raw,
        m.chan6_raw,
        m.chan7_raw,
        m.chan8_raw,
        m.chan9_raw,
        m.chan10_raw,
        m.chan11_raw,
        m.chan12_raw,
        m.chan13_raw,
        m.chan14_raw,
        m.chan15_raw,
        m.chan16_raw,
        m.chan17_raw,
        m.chan18_raw,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000;

    fn fields(first8: [u16; 8]) -> [u16; N_CHANNELS] {
        let mut f = [0u16; N_CHANNELS];
        f[..8].copy_from_slice(&first8);
        f
    }

    #[test]
    fn override_drives_input_and_expired_override_keeps_last_value() {
        let mut rc = RcInput::default();
        rc.apply_override_message(&fields([1700; 8]), 0);
        rc.update(S, 3.0, false);
        assert_eq!(rc.radio_in(1), 1700);
        // 3 s RC_OVERRIDE_TIME passed: no receiver writes the input, so it stays at 1700 (the hazard).
        rc.update(10 * S, 3.0, false);
        assert!(!rc.has_override(1, 10 * S, 3.0));
        assert_eq!(rc.radio_in(1), 1700);
        // With a receiver it returns to the sticks.
        rc.update(10 * S, 3.0, true);
        assert_eq!(rc.radio_in(1), RECEIVER_CENTRED_US);
    }

    #[test]
    fn release_and_ignore_rules() {
        let mut rc = RcInput::default();
        let mut f = [1600u16; N_CHANNELS];
        rc.apply_override_message(&f, 0);
        // ch1 ignore, ch2 release, ch9 "0" is ignore on 9..18, ch10 release.
        f[0] = OVERRIDE_IGNORE;
        f[1] = 0;
        f[8] = 0;
        f[9] = OVERRIDE_RELEASE_HIGH;
        rc.apply_override_message(&f, 10);
        assert!(rc.has_override(1, 20, 3.0));
        assert!(!rc.has_override(2, 20, 3.0));
        assert!(rc.has_override(9, 20, 3.0));
        assert!(!rc.has_override(10, 20, 3.0));
    }

    #[test]
    fn override_time_zero_disables_and_minus_one_never_expires() {
        let mut rc = RcInput::default();
        rc.apply_override_message(&fields([1700; 8]), 0);
        assert!(!rc.has_override(1, 1, 0.0));
        assert!(rc.has_override(1, 3600 * S, -1.0));
    }
}
