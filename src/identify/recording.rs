//! Recordings as time series: rovctl's own CSV (one row per control cycle: the estimate, the PWMs, the
//! battery voltage) or a `.tlog` (rovctl's or a plain ArduSub one: ATTITUDE, LOCAL_POSITION_NED,
//! SERVO_OUTPUT_RAW, SYS_STATUS), read into the same [`Recording`].
// Column-indexed loops over parallel arrays.
#![allow(clippy::needless_range_loop)]

use std::collections::HashMap;
use std::path::Path;

use nalgebra::Vector6;

use super::{Dof, IdentifyError};
use crate::actuation::N_THRUSTERS;

/// Where a recording came from: decides how a missing signal is named in errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    Csv,
    Tlog,
}

/// Which signals the source carried at all.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Available {
    pub velocity: [bool; 6],
    pub attitude: bool,
    pub pwm: bool,
    pub voltage: bool,
    /// The pose's z (depth): without it every sample counts as submerged.
    pub depth: bool,
}

/// One recording on its own time base (rows in time order, every value finite).
#[derive(Debug, Clone)]
pub struct Recording {
    pub name: String,
    pub kind: SourceKind,
    pub t_s: Vec<f64>,
    /// Body velocity [u v w p q r] (m/s, rad/s).
    pub nu: Vec<Vector6<f64>>,
    /// Pose [x y z φ θ ψ] (m, rad).
    pub eta: Vec<Vector6<f64>>,
    /// PWM per output channel 1..8 (µs).
    pub pwm_us: Vec<[f64; N_THRUSTERS]>,
    pub voltage_v: Vec<f64>,
    pub available: Available,
}

impl Recording {
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// Duration covered (s).
    pub fn duration_s(&self) -> f64 {
        match (self.t_s.first(), self.t_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Everything `dof` needs is in this recording, or an error naming the DOF and the missing message.
    pub fn require(&self, dof: Dof) -> Result<(), IdentifyError> {
        let missing = |message: String, why: &str| IdentifyError::Missing {
            dof: dof.name(),
            source_name: self.name.clone(),
            message,
            why: why.to_owned(),
        };
        let csv = self.kind == SourceKind::Csv;
        if !self.available.velocity[dof.index()] {
            let message = match (csv, dof.is_translation()) {
                (true, _) => format!("column `{}`", dof.velocity_name()),
                (false, true) => "LOCAL_POSITION_NED".to_owned(),
                (false, false) => "ATTITUDE".to_owned(),
            };
            return Err(missing(
                message,
                "the body velocity the equation of motion is fitted to",
            ));
        }
        if !self.available.attitude {
            let message = if csv {
                "columns `phi`, `theta`"
            } else {
                "ATTITUDE"
            };
            return Err(missing(
                message.to_owned(),
                "roll and pitch for the restoring terms and the body frame",
            ));
        }
        if !self.available.pwm {
            let message = if csv {
                "columns `pwm1`..`pwm8`"
            } else {
                "SERVO_OUTPUT_RAW"
            };
            return Err(missing(message.to_owned(), "the thrust input"));
        }
        if !self.available.voltage {
            let message = if csv {
                "column `battery_v`"
            } else {
                "SYS_STATUS"
            };
            return Err(missing(
                message.to_owned(),
                "the battery voltage the T200 curves depend on",
            ));
        }
        Ok(())
    }

    /// Only the samples with `keep[k]`.
    pub fn select(&self, keep: &[bool]) -> Recording {
        let pick = |k: usize| keep.get(k).copied().unwrap_or(false);
        let mut out = Recording {
            t_s: Vec::new(),
            nu: Vec::new(),
            eta: Vec::new(),
            pwm_us: Vec::new(),
            voltage_v: Vec::new(),
            ..self.clone()
        };
        for k in (0..self.len()).filter(|&k| pick(k)) {
            out.t_s.push(self.t_s[k]);
            out.nu.push(self.nu[k]);
            out.eta.push(self.eta[k]);
            out.pwm_us.push(self.pwm_us[k]);
            out.voltage_v.push(self.voltage_v[k]);
        }
        out
    }
}

/// Reads a recording by its extension: `.csv` (rovctl's controller CSV) or `.tlog`.
pub fn read(path: &Path) -> Result<Recording, IdentifyError> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("csv") => read_csv(path),
        Some("tlog") => super::tlog::read_tlog(path),
        _ => Err(IdentifyError::Read {
            source_name: path.display().to_string(),
            message: "unknown recording type: give a rovctl .csv or a .tlog".to_owned(),
        }),
    }
}

/// Reads rovctl's controller CSV (`rovctl.csv`, see `daemon::core::CSV_COLUMNS`). Only rows with rovctl
/// engaged (`mode` 1) are kept: otherwise the PWMs are not what reached the thrusters.
pub fn read_csv(path: &Path) -> Result<Recording, IdentifyError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| IdentifyError::Read {
        source_name: name.clone(),
        message: e.to_string(),
    })?;
    parse_csv(&name, &text)
}

/// Parses CSV text with a header row (repeated headers of rotated files are skipped).
pub fn parse_csv(name: &str, text: &str) -> Result<Recording, IdentifyError> {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header = lines.next().ok_or_else(|| IdentifyError::Read {
        source_name: name.to_owned(),
        message: "empty file".to_owned(),
    })?;
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    let index: HashMap<&str, usize> = columns.iter().enumerate().map(|(i, c)| (*c, i)).collect();
    let col = |c: &str| index.get(c).copied();
    let t_col = col("t_s").ok_or_else(|| IdentifyError::Read {
        source_name: name.to_owned(),
        message: "no `t_s` column: not a rovctl CSV".to_owned(),
    })?;
    let nu_cols: Vec<Option<usize>> = ["u", "v", "w", "p", "q", "r"]
        .iter()
        .map(|c| col(c))
        .collect();
    let eta_cols: Vec<Option<usize>> = ["x", "y", "z", "phi", "theta", "psi"]
        .iter()
        .map(|c| col(c))
        .collect();
    let pwm_cols: Vec<Option<usize>> = (1..=N_THRUSTERS).map(|k| col(&format!("pwm{k}"))).collect();
    let volt_col = col("battery_v");
    let mode_col = col("mode");

    let mut rows: Vec<Vec<f64>> = Vec::new();
    for (n, line) in lines.enumerate() {
        if line.starts_with("t_s") {
            continue;
        }
        let values: Result<Vec<f64>, _> =
            line.split(',').map(|v| v.trim().parse::<f64>()).collect();
        let values = values.map_err(|e| IdentifyError::Read {
            source_name: name.to_owned(),
            message: format!("data row {}: {e}", n + 1),
        })?;
        rows.push(values);
    }
    let get =
        |row: &[f64], c: Option<usize>| c.and_then(|i| row.get(i).copied()).unwrap_or(f64::NAN);
    let any_finite = |c: Option<usize>| rows.iter().any(|r| get(r, c).is_finite());
    let mut available = Available {
        attitude: any_finite(eta_cols[3]) && any_finite(eta_cols[4]),
        pwm: pwm_cols.iter().all(|c| any_finite(*c)),
        voltage: any_finite(volt_col),
        depth: any_finite(eta_cols[2]),
        ..Available::default()
    };
    for i in 0..6 {
        available.velocity[i] = any_finite(nu_cols[i]);
    }

    let mut rec = empty(name, SourceKind::Csv, available);
    for row in &rows {
        if mode_col.is_some_and(|c| get(row, Some(c)) != 1.0) {
            continue;
        }
        let t = get(row, Some(t_col));
        // Absent signals are zero (the DOFs needing them are refused by `require`); a NaN in a present
        // one drops the row (e.g. the cycles before the first control step).
        let value = |c: Option<usize>, present: bool| if present { get(row, c) } else { 0.0 };
        let nu = Vector6::from_fn(|i, _| value(nu_cols[i], available.velocity[i]));
        // Position is not needed by the fit: a NaN there (no horizontal frame yet) keeps the row.
        let eta = Vector6::from_fn(|i, _| {
            let x = value(eta_cols[i], i < 3 || available.attitude);
            if i < 3 && !x.is_finite() {
                0.0
            } else {
                x
            }
        });
        let pwm: [f64; N_THRUSTERS] = std::array::from_fn(|k| value(pwm_cols[k], available.pwm));
        let volt = value(volt_col, available.voltage);
        let finite = t.is_finite()
            && nu.iter().all(|x| x.is_finite())
            && eta.iter().all(|x| x.is_finite())
            && pwm.iter().all(|x| x.is_finite())
            && volt.is_finite();
        if finite && rec.t_s.last().map_or(true, |&last| t > last) {
            rec.t_s.push(t);
            rec.nu.push(nu);
            rec.eta.push(eta);
            rec.pwm_us.push(pwm);
            rec.voltage_v.push(volt);
        }
    }
    Ok(rec)
}

/// An empty recording with these signals.
pub fn empty(name: &str, kind: SourceKind, available: Available) -> Recording {
    Recording {
        name: name.to_owned(),
        kind,
        t_s: Vec::new(),
        nu: Vec::new(),
        eta: Vec::new(),
        pwm_us: Vec::new(),
        voltage_v: Vec::new(),
        available,
    }
}

/// Writes a recording as a rovctl-style CSV (the columns [`parse_csv`] reads; `mode` 1 throughout).
pub fn to_csv(rec: &Recording) -> String {
    let mut out = String::from("t_s,mode,u,v,w,p,q,r,x,y,z,phi,theta,psi,pwm1,pwm2,pwm3,pwm4,pwm5,pwm6,pwm7,pwm8,battery_v\n");
    for k in 0..rec.len() {
        let mut row = vec![rec.t_s[k], 1.0];
        row.extend(rec.nu[k].iter());
        row.extend(rec.eta[k].iter());
        row.extend(rec.pwm_us[k].iter());
        row.push(rec.voltage_v[k]);
        let text: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
        out.push_str(&text.join(","));
        out.push('\n');
    }
    out
}
