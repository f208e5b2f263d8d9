//! Raw TOML → validated, typed configuration. The only module that reads files.
//!
//! Every number that describes the world (vehicle parameters, thruster geometry, T200 curves, gains,
//! limits, link addresses) lives in the project's `config/` directory. The shipped files are also
//! embedded in the binary ([`builtin`]) so a fresh clone, the tests and an installed daemon all see the
//! same facts; a file given on the command line or in `/etc/rovctl/` replaces the embedded default.
//!
//! Each area has its own submodule with two layers, in the manner of ripgrep: a `Raw*` serde struct that
//! mirrors the file (`deny_unknown_fields`, so a typo is an error), and a `resolve` step that checks
//! every value against its allowed range and returns the typed value the rest of the program trusts.
//! Errors name the file, the field and the allowed range ([`ConfigError`]).

pub mod actuation;
pub mod bench;
pub mod control;
pub mod daemon;
pub mod identify;
pub mod mpc;
pub mod sim;
pub mod vehicle;

use std::fmt;
use std::path::{Path, PathBuf};

/// Where a configuration document came from: a file on disk or one of the embedded defaults.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    File(PathBuf),
    Builtin(&'static str),
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File(p) => write!(f, "{}", p.display()),
            Origin::Builtin(name) => write!(f, "builtin:{name}"),
        }
    }
}

/// A configuration error: which document, which field, what is wrong and what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{origin}: {field}: {message}")]
pub struct ConfigError {
    pub origin: String,
    /// Dotted path of the offending field (`thrusters[3].direction`), or `-` for the whole document.
    pub field: String,
    pub message: String,
}

impl ConfigError {
    pub fn new(origin: &Origin, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            origin: origin.to_string(),
            field: field.into(),
            message: message.into(),
        }
    }
}

/// The shipped `config/` files, embedded at build time so the binary is self-contained.
///
/// Each area's submodule lists its own files as `pub const BUILTIN: &[(&str, &str)]`
/// (`(path under config/, include_str!(...))`); this module only chains those lists.
pub mod builtin {
    const LISTS: &[&[(&str, &str)]] = &[
        super::vehicle::BUILTIN,
        super::actuation::BUILTIN,
        super::control::BUILTIN,
        super::sim::BUILTIN,
        super::daemon::BUILTIN,
        super::mpc::BUILTIN,
        super::bench::BUILTIN,
        super::identify::BUILTIN,
    ];

    /// Every embedded document as (path under `config/`, contents).
    pub fn files() -> impl Iterator<Item = (&'static str, &'static str)> {
        LISTS.iter().flat_map(|list| list.iter().copied())
    }

    /// Contents of the embedded document `name` (a path under `config/`), if there is one.
    pub fn get(name: &str) -> Option<&'static str> {
        files().find(|(n, _)| *n == name).map(|(_, text)| text)
    }
}

/// A document's text and where it came from.
#[derive(Debug, Clone)]
pub struct Document {
    pub origin: Origin,
    pub text: String,
}

impl Document {
    /// Reads `path` if given, else the embedded default `builtin_name`.
    pub fn load(path: Option<&Path>, builtin_name: &'static str) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::read(p),
            None => {
                let origin = Origin::Builtin(builtin_name);
                let text = builtin::get(builtin_name)
                    .ok_or_else(|| ConfigError::new(&origin, "-", "no such embedded document"))?;
                Ok(Self {
                    origin,
                    text: text.to_owned(),
                })
            }
        }
    }

    /// Reads a file from disk.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let origin = Origin::File(path.to_owned());
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::new(&origin, "-", format!("cannot read: {e}")))?;
        Ok(Self { origin, text })
    }

    /// Parses the document as TOML into `T`; unknown fields are errors when `T` says
    /// `#[serde(deny_unknown_fields)]`. The error names the field and the line.
    pub fn parse<T: serde::de::DeserializeOwned>(&self) -> Result<T, ConfigError> {
        toml::from_str(&self.text).map_err(|e| {
            let line = e
                .span()
                .map(|s| format!("line {}", self.text[..s.start].matches('\n').count() + 1))
                .unwrap_or_else(|| "-".to_owned());
            ConfigError::new(&self.origin, line, e.message().to_owned())
        })
    }
}

/// Checks that `value` is finite and within `[lo, hi]`, naming `field` and the range otherwise.
pub fn check_range(
    origin: &Origin,
    field: &str,
    value: f64,
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<f64, ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(value)
    } else {
        Err(ConfigError::new(
            origin,
            field,
            format!("{value} is outside the allowed range [{lo}, {hi}] {unit}"),
        ))
    }
}

/// Checks that an integer `value` is within `[lo, hi]`, naming `field` and the range otherwise.
pub fn check_int(
    origin: &Origin,
    field: &str,
    value: i64,
    lo: i64,
    hi: i64,
) -> Result<i64, ConfigError> {
    if (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(ConfigError::new(
            origin,
            field,
            format!("{value} is outside the allowed range [{lo}, {hi}]"),
        ))
    }
}
