//! rovctl's own tunables as MAVLink parameters of component 191, so a ground station's parameter
//! editor lists and edits them (MAVLink parameter protocol, <https://mavlink.io/en/services/parameter.html>).
//!
//! Every parameter travels as MAV_PARAM_TYPE_REAL32 (integer-valued ones are checked to be whole
//! numbers), which avoids the int-encoding ambiguity between ground stations. A PARAM_SET outside the
//! parameter's range is refused: the value does not change, the reply is the unchanged PARAM_VALUE
//! (which is how the protocol reports failure) plus a STATUSTEXT naming the range.
//!
//! The table only stores values; what a change *means* (switch controller, new gains) is the daemon's
//! business, told through [`ParamAction::Changed`].

use std::borrow::Cow;

use mavlink::types::CharArray;

use super::dialect::{MavParamType, PARAM_VALUE_DATA};
use super::operator::{Refusal, RefusalReason};
use super::{Ident, LinkError, MavMessage};

/// Bytes in a parameter name on the wire.
pub const PARAM_NAME_LEN: usize = 16;

/// One parameter's definition and current value.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSpec {
    pub name: String,
    pub min: f32,
    pub max: f32,
    pub value: f32,
    /// Only whole numbers (controller choice, counts).
    pub integer: bool,
}

impl ParamSpec {
    pub fn real(name: &str, min: f32, max: f32, value: f32) -> Self {
        Self {
            name: name.to_string(),
            min,
            max,
            value,
            integer: false,
        }
    }

    pub fn integer(name: &str, min: f32, max: f32, value: f32) -> Self {
        Self {
            integer: true,
            ..Self::real(name, min, max, value)
        }
    }
}

/// What the daemon must do after a parameter-protocol message.
#[derive(Clone, Debug, PartialEq)]
pub enum ParamAction {
    /// PARAM_REQUEST_LIST: send [`ParamTable::param_value`] for every index.
    SendAll,
    /// PARAM_REQUEST_READ: send this index.
    Send(usize),
    /// PARAM_SET accepted and stored: apply it, then send this index.
    Changed { index: usize, old: f32, new: f32 },
    /// PARAM_SET refused: send this index (unchanged value) and the refusal as STATUSTEXT.
    Refused { index: usize, refusal: Refusal },
    /// A read or set for a name or index this table does not have (no reply, as ArduPilot does).
    Unknown(String),
}

/// A parameter table for component 191.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamTable {
    specs: Vec<ParamSpec>,
}

impl ParamTable {
    /// Validate the definitions: names 1..=16 printable ASCII and unique, finite ranges with
    /// min ≤ value ≤ max, whole numbers for integer parameters.
    pub fn new(specs: Vec<ParamSpec>) -> Result<Self, LinkError> {
        if specs.len() >= usize::from(u16::MAX) {
            return Err(LinkError::invalid("params", "too many parameters"));
        }
        for (i, s) in specs.iter().enumerate() {
            let field = || format!("param {}", s.name);
            if s.name.is_empty()
                || s.name.len() > PARAM_NAME_LEN
                || !s.name.bytes().all(|b| b.is_ascii_graphic())
            {
                return Err(LinkError::invalid(
                    field(),
                    format!("name must be 1..={PARAM_NAME_LEN} printable ASCII bytes"),
                ));
            }
            if specs[..i].iter().any(|o| o.name == s.name) {
                return Err(LinkError::invalid(field(), "defined twice"));
            }
            if !(s.min.is_finite() && s.max.is_finite() && s.min <= s.max) {
                return Err(LinkError::invalid(
                    field(),
                    format!("range {}..={} must be finite with min <= max", s.min, s.max),
                ));
            }
            if let Err(r) = check_value(s, s.value) {
                return Err(LinkError::invalid(field(), r.to_string()));
            }
        }
        Ok(Self { specs })
    }

    pub fn len(&self) -> usize {
        self.specs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.specs.is_empty()
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.specs.iter().position(|s| s.name == name)
    }

    pub fn get(&self, name: &str) -> Option<f32> {
        self.index_of(name).map(|i| self.specs[i].value)
    }

    pub fn spec(&self, index: usize) -> Option<&ParamSpec> {
        self.specs.get(index)
    }

    /// Set by name with the range check; returns the old value.
    pub fn set(&mut self, name: &str, value: f32) -> Result<f32, Refusal> {
        let index = self.index_of(name).ok_or_else(|| {
            Refusal::new(
                name.to_string(),
                RefusalReason::Unsupported(Cow::Borrowed("no such parameter")),
            )
        })?;
        let spec = &mut self.specs[index];
        check_value(spec, value)?;
        Ok(std::mem::replace(&mut spec.value, value))
    }

    /// PARAM_VALUE for `index`.
    pub fn param_value(&self, index: usize) -> Option<MavMessage> {
        let s = self.specs.get(index)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: s.value,
            param_count: self.specs.len() as u16,
            param_index: index as u16,
            param_id: CharArray::from(s.name.as_str()),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }))
    }

    /// Handle a parameter-protocol message addressed to `us`; `None` for anything else.
    pub fn handle(&mut self, msg: &MavMessage, us: Ident) -> Option<ParamAction> {
        let to_us = |sys: u8, comp: u8| sys == us.system_id && comp == us.component_id;
        match msg {
            MavMessage::PARAM_REQUEST_LIST(d) if to_us(d.target_system, d.target_component) => {
                Some(ParamAction::SendAll)
            }
            MavMessage::PARAM_REQUEST_READ(d) if to_us(d.target_system, d.target_component) => {
                let found = if d.param_index >= 0 {
                    let i = d.param_index as usize;
                    (i < self.specs.len()).then_some(i)
                } else {
                    self.index_of(name_of(&d.param_id))
                };
                Some(match found {
                    Some(i) => ParamAction::Send(i),
                    None => ParamAction::Unknown(if d.param_index >= 0 {
                        format!("#{}", d.param_index)
                    } else {
                        name_of(&d.param_id).to_string()
                    }),
                })
            }
            MavMessage::PARAM_SET(d) if to_us(d.target_system, d.target_component) => {
                let name = name_of(&d.param_id);
                let Some(index) = self.index_of(name) else {
                    return Some(ParamAction::Unknown(name.to_string()));
                };
                Some(match self.set(name, d.param_value) {
                    Ok(old) => ParamAction::Changed {
                        index,
                        old,
                        new: d.param_value,
                    },
                    Err(refusal) => ParamAction::Refused { index, refusal },
                })
            }
            _ => None,
        }
    }
}

/// The name in a 16-byte, NUL-padded param_id (not NUL-terminated when exactly 16 bytes).
pub fn name_of(id: &CharArray<PARAM_NAME_LEN>) -> &str {
    let n = id.iter().position(|&b| b == 0).unwrap_or(PARAM_NAME_LEN);
    std::str::from_utf8(&id[..n]).unwrap_or("")
}

fn check_value(spec: &ParamSpec, value: f32) -> Result<(), Refusal> {
    let field = || Cow::Owned(spec.name.clone());
    if !value.is_finite() {
        return Err(Refusal::new(field(), RefusalReason::NonFinite));
    }
    if value > spec.max {
        return Err(Refusal::new(
            field(),
            RefusalReason::AboveMax {
                value: value.into(),
                max: spec.max.into(),
                limit: "max",
            },
        ));
    }
    if value < spec.min {
        return Err(Refusal::new(
            field(),
            RefusalReason::BelowMin {
                value: value.into(),
                min: spec.min.into(),
                limit: "min",
            },
        ));
    }
    if spec.integer && value.fract() != 0.0 {
        return Err(Refusal::new(
            field(),
            RefusalReason::Unsupported(Cow::Borrowed("must be a whole number")),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::dialect::{PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA};

    const US: Ident = Ident::new(1, 191);

    fn table() -> ParamTable {
        ParamTable::new(vec![
            ParamSpec::integer("RC_CTRL", 0.0, 1.0, 0.0),
            ParamSpec::real("RC_KP_Z", 0.0, 500.0, 80.0),
            ParamSpec::real("RC_SIXTEEN_CHARS", -1.0, 1.0, 0.5),
        ])
        .unwrap()
    }

    fn set(name: &str, v: f32, comp: u8) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: v,
            target_system: 1,
            target_component: comp,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    #[test]
    fn definitions_are_validated() {
        assert!(ParamTable::new(vec![ParamSpec::real("SIXTEEN_CHARS_OK", 0.0, 1.0, 0.0)]).is_ok());
        assert!(
            ParamTable::new(vec![ParamSpec::real("SEVENTEEN_CHARS_X", 0.0, 1.0, 0.0)]).is_err()
        );
        assert!(ParamTable::new(vec![ParamSpec::real("X", 0.0, 1.0, 2.0)]).is_err());
        assert!(ParamTable::new(vec![ParamSpec::real("X", 1.0, 0.0, 0.5)]).is_err());
        assert!(ParamTable::new(vec![ParamSpec::integer("X", 0.0, 2.0, 0.5)]).is_err());
        assert!(ParamTable::new(vec![
            ParamSpec::real("X", 0.0, 1.0, 0.5),
            ParamSpec::real("X", 0.0, 1.0, 0.5)
        ])
        .is_err());
    }

    #[test]
    fn set_in_range_changes_out_of_range_refuses() {
        let mut t = table();
        assert_eq!(
            t.handle(&set("RC_KP_Z", 120.0, 191), US),
            Some(ParamAction::Changed {
                index: 1,
                old: 80.0,
                new: 120.0
            })
        );
        assert_eq!(t.get("RC_KP_Z"), Some(120.0));
        let Some(ParamAction::Refused { index, refusal }) =
            t.handle(&set("RC_KP_Z", 900.0, 191), US)
        else {
            panic!()
        };
        assert_eq!(index, 1);
        assert_eq!(refusal.to_string(), "RC_KP_Z 900.00 > max 500.00");
        assert_eq!(t.get("RC_KP_Z"), Some(120.0), "refused set changes nothing");
        assert!(matches!(
            t.handle(&set("RC_CTRL", 0.5, 191), US),
            Some(ParamAction::Refused { .. })
        ));
        assert!(matches!(
            t.handle(&set("RC_KP_Z", f32::NAN, 191), US),
            Some(ParamAction::Refused { .. })
        ));
        // Addressed to the autopilot: not ours.
        assert_eq!(t.handle(&set("RC_KP_Z", 1.0, 1), US), None);
    }

    #[test]
    fn reads_by_name_index_and_list() {
        let mut t = table();
        let read = |name: &str, index: i16| {
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: index,
                target_system: 1,
                target_component: 191,
                param_id: name.into(),
            })
        };
        assert_eq!(
            t.handle(&read("RC_SIXTEEN_CHARS", -1), US),
            Some(ParamAction::Send(2))
        );
        assert_eq!(t.handle(&read("", 0), US), Some(ParamAction::Send(0)));
        assert_eq!(
            t.handle(&read("NOPE", -1), US),
            Some(ParamAction::Unknown("NOPE".into()))
        );
        let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 191,
        });
        assert_eq!(t.handle(&list, US), Some(ParamAction::SendAll));
        let Some(MavMessage::PARAM_VALUE(v)) = t.param_value(2) else {
            panic!()
        };
        assert_eq!((v.param_index, v.param_count), (2, 3));
        assert_eq!(&v.param_id[..], b"RC_SIXTEEN_CHARS", "16 bytes, no NUL");
        assert_eq!(name_of(&v.param_id), "RC_SIXTEEN_CHARS");
    }
}
