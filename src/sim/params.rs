//! The ArduSub parameters the plant answers to, with ArduPilot's wire semantics.
//!
//! - `PARAM_VALUE.param_value` carries the value cast to a float (ArduPilot's C-cast encoding, not
//!   bytewise), `param_type` the parameter's storage type.
//! - A name the table does not hold gets no answer at all (ArduPilot sends nothing for unknown names).
//! - A value outside a parameter's range is refused: the reply is a `PARAM_VALUE` with the unchanged value,
//!   which is how a ground station learns the set failed. Integer parameters round to the nearest integer.
//! - Values persist across a reboot (ArduPilot writes them to storage on every set) unless the storage was
//!   erased (`MAV_CMD_PREFLIGHT_STORAGE` param1 = 2) or the plant is configured to reset them.
//!
//! The GCS system id answers to `MAV_GCS_SYSID` (newest master), `SYSID_MYGCS` (older firmware) or both
//! (one value, two names), per `persona.gcs_sysid_param`.

use crate::config::sim::{GcsSysidParam, SimConfig};
use mavlink::dialects::ardupilotmega::{MavParamType, PARAM_VALUE_DATA};
use std::collections::HashMap;

/// Number of servo outputs (SERVO1..16).
pub const N_SERVOS: usize = 16;
/// Number of motors in the Vectored_6DOF frame (MOT_1..8_DIRECTION).
pub const N_MOTORS: usize = 8;

/// Storage type of a parameter (what ArduPilot reports in `param_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Int8,
    Int16,
    Int32,
    Real32,
}

impl Kind {
    fn wire(self) -> MavParamType {
        match self {
            Kind::Int8 => MavParamType::MAV_PARAM_TYPE_INT8,
            Kind::Int16 => MavParamType::MAV_PARAM_TYPE_INT16,
            Kind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
            Kind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        }
    }
    fn is_integer(self) -> bool {
        !matches!(self, Kind::Real32)
    }
}

/// What values a parameter accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Allowed {
    Range(f32, f32),
    OneOf(&'static [f32]),
}

impl std::fmt::Display for Allowed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Allowed::Range(lo, hi) => write!(f, "the allowed range is [{lo}, {hi}]"),
            Allowed::OneOf(set) => {
                let values: Vec<String> = set.iter().map(f32::to_string).collect();
                write!(f, "the allowed values are {}", values.join(", "))
            }
        }
    }
}

impl Allowed {
    fn admits(&self, v: f32) -> bool {
        match *self {
            Allowed::Range(lo, hi) => v >= lo && v <= hi,
            Allowed::OneOf(set) => set.contains(&v),
        }
    }
}

/// One parameter's definition.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamDef {
    pub name: String,
    pub kind: Kind,
    /// Firmware default (for SIM_* knobs: the value from `sim.toml`).
    pub default: f32,
    pub allowed: Allowed,
    /// This name is a second name for another entry (same value).
    pub alias_of: Option<usize>,
    /// Flagged internal in ArduPilot: readable and settable by name, absent from PARAM_REQUEST_LIST
    /// (these entries sit after every listed one, so the listed indices stay contiguous).
    pub internal: bool,
}

/// Result of a `PARAM_SET`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SetOutcome {
    /// Stored; the new value.
    Set(f32),
    /// Out of range or not a number: the unchanged value.
    Refused(f32),
    /// No such parameter: no reply.
    Unknown,
}

/// Indices of the parameters the plant reads every step.
#[derive(Debug, Clone, PartialEq)]
pub struct Ix {
    pub servo_function: [usize; N_SERVOS],
    pub servo_min: [usize; N_SERVOS],
    pub servo_trim: [usize; N_SERVOS],
    pub servo_max: [usize; N_SERVOS],
    pub mot_direction: [usize; N_MOTORS],
    pub gcs_sysid: usize,
    pub rc_override_time: usize,
    pub scr_enable: usize,
    pub fs_pilot_input: usize,
    pub fs_pilot_timeout: usize,
    pub fs_gcs_enable: usize,
    pub fs_gcs_timeout: usize,
    pub arming_check: usize,
    pub sim_noise: usize,
    pub sim_cur_spd: usize,
    pub sim_cur_dir: usize,
    pub sim_cur_var: usize,
    pub sim_batt_volt: usize,
    pub sim_dvl_enable: usize,
    pub sim_dvl_rate: usize,
    pub sim_seabed_d: usize,
    pub sim_rc_fail: usize,
    pub sim_reboot: usize,
    /// BARO1_GND_PRESS, BARO2_GND_PRESS: the ground pressure each barometer calibrated at boot (Pa).
    pub baro_gnd_press: [usize; 2],
    pub baro_spec_grav: usize,
}

/// The parameter table: definitions, values, and name lookup.
#[derive(Debug, Clone)]
pub struct ParamTable {
    defs: Vec<ParamDef>,
    values: Vec<f32>,
    by_name: HashMap<String, usize>,
    pub ix: Ix,
}

/// ArduSub's SERVOn_FUNCTION values the plant implements (see `outputs`).
pub mod function {
    pub const DISABLED: i32 = 0;
    pub const RC_PASSTHRU: i32 = 1;
    pub const MOTOR1: i32 = 33;
    pub const MOTOR8: i32 = 40;
    pub const RCIN1: i32 = 51;
    pub const RCIN16: i32 = 66;
    pub const SCRIPT1: i32 = 94;
    pub const SCRIPT16: i32 = 109;
    pub const SCRIPT8: i32 = 101;
    pub const MIN: i32 = 134;
    pub const TRIM: i32 = 135;
    pub const MAX: i32 = 136;
}

struct Builder {
    defs: Vec<ParamDef>,
}

impl Builder {
    fn add(&mut self, name: &str, kind: Kind, default: f32, allowed: Allowed) -> usize {
        self.defs.push(ParamDef {
            name: name.to_owned(),
            kind,
            default,
            allowed,
            alias_of: None,
            internal: false,
        });
        self.defs.len() - 1
    }
    fn add_internal(&mut self, name: &str, kind: Kind, default: f32, allowed: Allowed) -> usize {
        let i = self.add(name, kind, default, allowed);
        self.defs[i].internal = true;
        i
    }
    fn alias(&mut self, name: &str, of: usize) -> usize {
        let mut def = self.defs[of].clone();
        def.name = name.to_owned();
        def.alias_of = Some(of);
        self.defs.push(def);
        self.defs.len() - 1
    }
}

const ZERO_ONE: Allowed = Allowed::Range(0.0, 1.0);
const DIRECTIONS: &[f32] = &[-1.0, 1.0];

impl ParamTable {
    /// ArduSub's parameters as this plant knows them, with the SIM_* knobs' defaults from `cfg` and the
    /// start values of `cfg.persona.params` applied (an unknown name or a refused value is an error).
    pub fn ardusub(cfg: &SimConfig) -> Result<Self, crate::config::ConfigError> {
        let mut b = Builder { defs: Vec::new() };
        use Kind::*;
        // The GCS system id under its new and/or old name.
        let gcs_range = Allowed::Range(1.0, 255.0);
        let gcs_sysid = match cfg.persona.gcs_sysid_param {
            GcsSysidParam::New => b.add("MAV_GCS_SYSID", Int16, 255.0, gcs_range),
            GcsSysidParam::Old => b.add("SYSID_MYGCS", Int16, 255.0, gcs_range),
            GcsSysidParam::Both => {
                let i = b.add("MAV_GCS_SYSID", Int16, 255.0, gcs_range);
                b.alias("SYSID_MYGCS", i);
                i
            }
        };
        let rc_override_time = b.add("RC_OVERRIDE_TIME", Real32, 3.0, Allowed::Range(-1.0, 120.0));
        // ArduSub ships with scripting off; the plant's default is on so the deadman script runs.
        let scr_enable = b.add("SCR_ENABLE", Int8, 1.0, ZERO_ONE);
        let fs_pilot_input = b.add("FS_PILOT_INPUT", Int8, 2.0, Allowed::Range(0.0, 2.0));
        let fs_pilot_timeout = b.add("FS_PILOT_TIMEOUT", Real32, 3.0, Allowed::Range(0.1, 3.0));
        let fs_gcs_enable = b.add("FS_GCS_ENABLE", Int8, 2.0, Allowed::Range(0.0, 5.0));
        let fs_gcs_timeout = b.add("FS_GCS_TIMEOUT", Real32, 5.0, Allowed::Range(0.1, 120.0));
        let arming_check = b.add("ARMING_CHECK", Int32, 1.0, Allowed::Range(0.0, 1_048_575.0));
        let mut mot_direction = [0; N_MOTORS];
        for (k, slot) in mot_direction.iter_mut().enumerate() {
            *slot = b.add(
                &format!("MOT_{}_DIRECTION", k + 1),
                Int8,
                1.0,
                Allowed::OneOf(DIRECTIONS),
            );
        }
        let mut servo_function = [0; N_SERVOS];
        let mut servo_min = [0; N_SERVOS];
        let mut servo_trim = [0; N_SERVOS];
        let mut servo_max = [0; N_SERVOS];
        let pwm = Allowed::Range(500.0, 2200.0);
        for n in 0..N_SERVOS {
            let motor = if n < N_MOTORS {
                (function::MOTOR1 + n as i32) as f32
            } else {
                function::DISABLED as f32
            };
            let s = n + 1;
            servo_function[n] = b.add(
                &format!("SERVO{s}_FUNCTION"),
                Int16,
                motor,
                Allowed::Range(-1.0, 199.0),
            );
            servo_min[n] = b.add(&format!("SERVO{s}_MIN"), Int16, 1100.0, pwm);
            servo_trim[n] = b.add(&format!("SERVO{s}_TRIM"), Int16, 1500.0, pwm);
            servo_max[n] = b.add(&format!("SERVO{s}_MAX"), Int16, 1900.0, pwm);
        }
        // The plant's own knobs; their defaults come from sim.toml.
        let env = &cfg.environment;
        let sim_noise = b.add("SIM_NOISE", Real32, 1.0, Allowed::Range(0.0, 10.0));
        let sim_cur_spd = b.add(
            "SIM_CUR_SPD",
            Real32,
            env.current_speed_m_s as f32,
            Allowed::Range(0.0, 3.0),
        );
        let sim_cur_dir = b.add(
            "SIM_CUR_DIR",
            Real32,
            env.current_direction_deg as f32,
            Allowed::Range(0.0, 360.0),
        );
        let sim_cur_var = b.add(
            "SIM_CUR_VAR",
            Real32,
            env.current_variation_m_s as f32,
            Allowed::Range(0.0, 1.0),
        );
        let sim_batt_volt = b.add("SIM_BATT_VOLT", Real32, 0.0, Allowed::Range(0.0, 25.2));
        let sim_dvl_enable = b.add(
            "SIM_DVL_ENABLE",
            Int8,
            if cfg.dvl.enabled { 1.0 } else { 0.0 },
            ZERO_ONE,
        );
        let sim_dvl_rate = b.add(
            "SIM_DVL_RATE",
            Real32,
            cfg.dvl.rate_hz as f32,
            Allowed::Range(0.5, 50.0),
        );
        let sim_seabed_d = b.add(
            "SIM_SEABED_D",
            Real32,
            env.seabed_depth_m as f32,
            Allowed::Range(0.5, 1000.0),
        );
        let sim_rc_fail = b.add(
            "SIM_RC_FAIL",
            Int8,
            if cfg.persona.rc_receiver { 0.0 } else { 1.0 },
            ZERO_ONE,
        );
        // Test hook: 1 = reboot now (armed or not, like a brown-out), 2 = reboot with every parameter back
        // to its default. Reads 0 again after the boot.
        let sim_reboot = b.add("SIM_REBOOT", Int8, 0.0, Allowed::Range(0.0, 2.0));
        // The barometers (1: the enclosure's, 2: the external depth sensor, SCALED_PRESSURE2) and how
        // ArduSub turns pressure into depth. Listed parameters first: the internal ones come last.
        b.add("BARO_PRIMARY", Int8, 0.0, Allowed::Range(0.0, 2.0));
        let baro_spec_grav = b.add("BARO_SPEC_GRAV", Real32, 1.0, Allowed::Range(0.98, 1.05));
        // ArduPilot calibrates these at every boot and flags them internal (absent from a full list).
        let gnd = Allowed::Range(0.0, 2_000_000.0);
        let baro_gnd_press = [
            b.add_internal("BARO1_GND_PRESS", Real32, 0.0, gnd),
            b.add_internal("BARO2_GND_PRESS", Real32, 0.0, gnd),
        ];
        let ix = Ix {
            servo_function,
            servo_min,
            servo_trim,
            servo_max,
            mot_direction,
            gcs_sysid,
            rc_override_time,
            scr_enable,
            fs_pilot_input,
            fs_pilot_timeout,
            fs_gcs_enable,
            fs_gcs_timeout,
            arming_check,
            sim_noise,
            sim_cur_spd,
            sim_cur_dir,
            sim_cur_var,
            sim_batt_volt,
            sim_dvl_enable,
            sim_dvl_rate,
            sim_seabed_d,
            sim_rc_fail,
            sim_reboot,
            baro_gnd_press,
            baro_spec_grav,
        };
        let values = b.defs.iter().map(|d| d.default).collect();
        let by_name = b
            .defs
            .iter()
            .enumerate()
            .map(|(i, d)| (d.name.clone(), i))
            .collect();
        let mut table = ParamTable {
            defs: b.defs,
            values,
            by_name,
            ix,
        };
        for (name, &value) in &cfg.persona.params {
            let field = format!("persona.params.{name}");
            match table.set(name, value as f32) {
                SetOutcome::Set(_) => {}
                SetOutcome::Refused(_) => {
                    let allowed = table
                        .index_of(name)
                        .map(|i| table.defs[i].allowed)
                        .unwrap_or(Allowed::Range(0.0, 0.0));
                    return Err(crate::config::ConfigError::new(
                        &cfg.origin,
                        field,
                        format!("{value} is refused: {allowed}"),
                    ));
                }
                SetOutcome::Unknown => {
                    return Err(crate::config::ConfigError::new(
                        &cfg.origin,
                        field,
                        "no such parameter in the plant's ArduSub parameter table",
                    ))
                }
            }
        }
        Ok(table)
    }

    /// Number of names (aliases count: each is listed).
    pub fn len(&self) -> usize {
        self.defs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.defs.is_empty()
    }

    /// Number of entries PARAM_REQUEST_LIST sends (the internal ones are not listed).
    pub fn listed_len(&self) -> usize {
        self.defs.iter().filter(|d| !d.internal).count()
    }

    pub fn def(&self, index: usize) -> &ParamDef {
        &self.defs[index]
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.by_name.get(name).copied()
    }

    fn storage(&self, index: usize) -> usize {
        self.defs[index].alias_of.unwrap_or(index)
    }

    /// Value at `index` (through an alias).
    pub fn value(&self, index: usize) -> f32 {
        self.values[self.storage(index)]
    }

    /// Value of an integer parameter at `index`.
    pub fn int(&self, index: usize) -> i32 {
        self.value(index) as i32
    }

    pub fn get(&self, name: &str) -> Option<f32> {
        self.index_of(name).map(|i| self.value(i))
    }

    /// Sets `name` to `value` if allowed.
    pub fn set(&mut self, name: &str, value: f32) -> SetOutcome {
        let Some(index) = self.index_of(name) else {
            return SetOutcome::Unknown;
        };
        let def = &self.defs[index];
        let current = self.value(index);
        if !value.is_finite() {
            return SetOutcome::Refused(current);
        }
        let value = if def.kind.is_integer() {
            value.round()
        } else {
            value
        };
        if !def.allowed.admits(value) {
            return SetOutcome::Refused(current);
        }
        let slot = self.storage(index);
        self.values[slot] = value;
        SetOutcome::Set(value)
    }

    /// Every parameter back to its default (a storage erase followed by a boot).
    pub fn reset_defaults(&mut self) {
        for (value, def) in self.values.iter_mut().zip(&self.defs) {
            *value = def.default;
        }
    }

    /// The `PARAM_VALUE` for entry `index`.
    pub fn param_value(&self, index: usize) -> PARAM_VALUE_DATA {
        let def = &self.defs[index];
        PARAM_VALUE_DATA {
            param_value: self.value(index),
            param_count: self.listed_len() as u16,
            param_index: index as u16,
            param_id: def.name.as_str().into(),
            param_type: def.kind.wire(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::sim::SimConfig;

    fn table() -> ParamTable {
        ParamTable::ardusub(&SimConfig::builtin().unwrap()).unwrap()
    }

    #[test]
    fn ardusub_defaults() {
        let t = table();
        // Motor1..8 on outputs 1..8, nothing on 9..16 (ArduSub's Vectored_6DOF default).
        for n in 1..=8 {
            assert_eq!(t.get(&format!("SERVO{n}_FUNCTION")), Some(32.0 + n as f32));
        }
        for n in 9..=16 {
            assert_eq!(t.get(&format!("SERVO{n}_FUNCTION")), Some(0.0));
        }
        assert_eq!(t.get("SERVO5_TRIM"), Some(1500.0));
        assert_eq!(t.get("RC_OVERRIDE_TIME"), Some(3.0));
        assert_eq!(t.get("MAV_GCS_SYSID"), Some(255.0));
        assert_eq!(t.get("SYSID_MYGCS"), Some(255.0));
        assert_eq!(t.get("SCR_ENABLE"), Some(1.0));
    }

    #[test]
    fn aliases_share_one_value() {
        let mut t = table();
        assert_eq!(t.set("SYSID_MYGCS", 254.0), SetOutcome::Set(254.0));
        assert_eq!(t.get("MAV_GCS_SYSID"), Some(254.0));
    }

    #[test]
    fn refuses_out_of_range_and_keeps_value() {
        let mut t = table();
        assert_eq!(t.set("SCR_ENABLE", 2.0), SetOutcome::Refused(1.0));
        assert_eq!(t.set("MOT_3_DIRECTION", 0.0), SetOutcome::Refused(1.0));
        assert_eq!(
            t.set("RC_OVERRIDE_TIME", f32::NAN),
            SetOutcome::Refused(3.0)
        );
        assert_eq!(t.set("NO_SUCH_PARAM", 1.0), SetOutcome::Unknown);
        assert_eq!(t.set("SERVO1_FUNCTION", 94.4), SetOutcome::Set(94.0));
    }

    #[test]
    fn old_firmware_has_only_the_old_name() {
        let mut cfg = SimConfig::builtin().unwrap();
        cfg.persona.gcs_sysid_param = GcsSysidParam::Old;
        let t = ParamTable::ardusub(&cfg).unwrap();
        assert!(t.get("MAV_GCS_SYSID").is_none());
        assert_eq!(t.get("SYSID_MYGCS"), Some(255.0));
    }

    #[test]
    fn start_values_from_config_are_checked() {
        let mut cfg = SimConfig::builtin().unwrap();
        cfg.persona.params.insert("SCR_ENABLE".into(), 0.0);
        assert_eq!(
            ParamTable::ardusub(&cfg).unwrap().get("SCR_ENABLE"),
            Some(0.0)
        );
        cfg.persona.params.insert("SCR_ENABLEX".into(), 0.0);
        let e = ParamTable::ardusub(&cfg).unwrap_err();
        assert_eq!(e.field, "persona.params.SCR_ENABLEX");
        cfg.persona.params.remove("SCR_ENABLEX");
        cfg.persona.params.insert("RC_OVERRIDE_TIME".into(), 500.0);
        let e = ParamTable::ardusub(&cfg).unwrap_err();
        assert_eq!(e.field, "persona.params.RC_OVERRIDE_TIME");
        assert!(e.message.contains("[-1, 120]"), "{e}");
        cfg.persona.params.insert("RC_OVERRIDE_TIME".into(), 3.0);
        cfg.persona.params.insert("MOT_2_DIRECTION".into(), 0.0);
        let e = ParamTable::ardusub(&cfg).unwrap_err();
        assert!(e.message.contains("-1, 1"), "{e}");
    }

    #[test]
    fn reset_restores_defaults_but_not_config_start_values() {
        let mut cfg = SimConfig::builtin().unwrap();
        cfg.persona.params.insert("SERVO1_FUNCTION".into(), 94.0);
        let mut t = ParamTable::ardusub(&cfg).unwrap();
        assert_eq!(t.get("SERVO1_FUNCTION"), Some(94.0));
        t.reset_defaults();
        assert_eq!(t.get("SERVO1_FUNCTION"), Some(33.0));
    }

    #[test]
    fn param_value_encodes_type_and_index() {
        let t = table();
        let i = t.index_of("SERVO2_FUNCTION").unwrap();
        let pv = t.param_value(i);
        assert_eq!(pv.param_id.to_str().unwrap(), "SERVO2_FUNCTION");
        assert_eq!(pv.param_type, MavParamType::MAV_PARAM_TYPE_INT16);
        assert_eq!(pv.param_index as usize, i);
        assert_eq!(pv.param_count as usize, t.listed_len());
        assert_eq!(pv.param_value, 34.0);
    }
}
