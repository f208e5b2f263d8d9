//! The surface pressure p₀ behind every depth: where it comes from and whether its sources agree.
//!
//! A daemon restarted under water (systemd after a crash, at 10 m) cannot calibrate p₀ from its first
//! samples: those are the water's pressure. The autopilot calibrated its barometers at boot, normally at
//! the surface, and keeps the result in BAROn_GND_PRESS (BARO2: the external depth sensor, SCALED_PRESSURE2);
//! the daemon also keeps the last good p₀ in a small file beside the state file. Sources, in order of
//! preference:
//!
//! 1. `estimate.surface_pressure_pa` configured: an explicit override, used as is (not cross-checked).
//! 2. The autopilot's BAROn_GND_PRESS of the depth sensor (`streams.depth_sensor`), read by name at start-up.
//! 3. The saved p₀ of an earlier run (younger than `surface.saved_max_age_h`).
//! 4. The mean of the first samples, only if it is an atmospheric pressure (the vehicle at the surface).
//!
//! Every other source present is a cross-check, and so is the autopilot's own depth (LOCAL_POSITION_NED
//! z, GLOBAL_POSITION_INT relative_alt, VFR_HUD alt). Two sources whose depths differ by more than
//! max(`surface.agree_min_m`, `surface.agree_fraction` × depth) are a refusal, not a guess: depth stays
//! invalid, so nothing engages, and the reason is in the log and in every refusal. The default fraction
//! (5 %) covers ArduSub's BARO_SPEC_GRAV (1.0, fresh water, by default) against sea water (ρ = 1025):
//! its depth is 2.5 % deeper than ours. A refusal is re-decided on every window of samples, so it
//! clears once the sources agree; a known p₀ is kept for the rest of the run.

use super::state_file::{unix_now_s, write_atomic};

/// Where p₀ came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Source {
    Config,
    /// The depth sensor's BAROn_GND_PRESS (the parameter's name).
    Autopilot {
        param: &'static str,
    },
    /// The file of an earlier run; its age (s).
    Saved {
        age_s: f64,
    },
    /// The mean of the first samples at the surface.
    Calibrated,
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Source::Config => write!(f, "estimate.surface_pressure_pa (configured)"),
            Source::Autopilot { param } => write!(f, "the autopilot's {param}"),
            Source::Saved { age_s } => {
                write!(f, "the saved p0 of an earlier run ({age_s:.0} s old)")
            }
            Source::Calibrated => write!(f, "the mean of the first samples (surface start)"),
        }
    }
}

/// A p₀ candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub source: Source,
    pub p0_pa: f64,
}

/// How close the sources must be, and how long to wait for the autopilot's depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    /// Smallest allowed depth disagreement (m).
    pub min_m: f64,
    /// Allowed disagreement as a fraction of depth.
    pub fraction: f64,
    /// Wait this long after the first sample for an autopilot depth to cross-check with (s).
    pub autopilot_depth_wait_s: f64,
}

impl Agreement {
    /// The allowed disagreement at `depth_m` (m).
    pub fn bound_m(&self, depth_m: f64) -> f64 {
        self.min_m.max(self.fraction * depth_m.abs())
    }
}

/// The autopilot's own depth and which message it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotDepth {
    pub message: &'static str,
    pub depth_m: f64,
}

/// What the decision is.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    Pending,
    Known(Candidate),
    Refused(String),
}

/// Fixed figures of the decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Physics {
    /// ρ g (Pa/m).
    pub rho_g: f64,
    /// The plausible atmospheric range (Pa): a candidate outside it is not a surface pressure.
    pub atmospheric_pa: (f64, f64),
    /// Samples averaged per decision.
    pub samples: u32,
}

/// p₀'s state between samples. No allocation per sample.
#[derive(Debug, Clone)]
pub struct SurfaceRef {
    physics: Physics,
    agreement: Agreement,
    /// Config, autopilot, saved: the sources known before the first sample.
    candidates: [Option<Candidate>; 3],
    sum_pa: f64,
    n: u32,
    window_start_s: Option<f64>,
    autopilot_depth: Option<(f64, AutopilotDepth)>,
    verdict: Verdict,
}

/// A change of verdict, for the log (the core says it once, not per window).
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    Known(Candidate, String),
    Refused(String),
}

impl SurfaceRef {
    pub fn new(physics: Physics, agreement: Agreement, configured_pa: Option<f64>) -> Self {
        let config = configured_pa.map(|p0_pa| Candidate {
            source: Source::Config,
            p0_pa,
        });
        Self {
            physics,
            agreement,
            candidates: [config, None, None],
            sum_pa: 0.0,
            n: 0,
            window_start_s: None,
            autopilot_depth: None,
            verdict: Verdict::Pending,
        }
    }

    /// Adds the autopilot's ground pressure or the saved p₀ (before the first sample).
    pub fn add(&mut self, c: Candidate) {
        let slot = match c.source {
            Source::Config => 0,
            Source::Autopilot { .. } => 1,
            Source::Saved { .. } => 2,
            Source::Calibrated => return,
        };
        self.candidates[slot] = Some(c);
    }

    pub fn verdict(&self) -> &Verdict {
        &self.verdict
    }

    pub fn known_pa(&self) -> Option<f64> {
        match self.verdict {
            Verdict::Known(c) => Some(c.p0_pa),
            _ => None,
        }
    }

    /// The autopilot's latest depth (m).
    pub fn on_autopilot_depth(&mut self, d: AutopilotDepth, now_s: f64) {
        if d.depth_m.is_finite() {
            self.autopilot_depth = Some((now_s, d));
        }
    }

    /// One depth-sensor sample; returns a change of verdict when a window completes.
    pub fn on_pressure(&mut self, pressure_pa: f64, now_s: f64) -> Option<Change> {
        // Once known, p₀ stays: re-deciding under way would let a lagging autopilot depth during a
        // fast descent take the depth (and the thrusters) away mid-mission.
        if !pressure_pa.is_finite() || self.known_pa().is_some() {
            return None;
        }
        if let Some(
            c @ Candidate {
                source: Source::Config,
                ..
            },
        ) = self.candidates[0]
        {
            // An explicit override: known from the first sample.
            return self.set(Verdict::Known(c), String::new());
        }
        let start_s = *self.window_start_s.get_or_insert(now_s);
        self.sum_pa += pressure_pa;
        self.n = self.n.saturating_add(1);
        let fresh_depth = self
            .autopilot_depth
            .filter(|(t, _)| *t >= start_s)
            .map(|(_, d)| d);
        let waited = now_s - start_s >= self.agreement.autopilot_depth_wait_s;
        if self.n < self.physics.samples || (fresh_depth.is_none() && !waited) {
            return None;
        }
        let mean_pa = self.sum_pa / f64::from(self.n);
        self.sum_pa = 0.0;
        self.n = 0;
        self.window_start_s = None;
        match decide(
            &self.candidates,
            mean_pa,
            fresh_depth,
            &self.physics,
            &self.agreement,
        ) {
            Ok((c, note)) => self.set(Verdict::Known(c), note),
            Err(why) => self.set(Verdict::Refused(why), String::new()),
        }
    }

    fn set(&mut self, v: Verdict, note: String) -> Option<Change> {
        let changed = match (&self.verdict, &v) {
            (Verdict::Known(a), Verdict::Known(b)) => a.source != b.source,
            (Verdict::Refused(_), Verdict::Refused(_)) => false,
            _ => true,
        };
        let change = match &v {
            Verdict::Known(c) => Change::Known(*c, note),
            Verdict::Refused(why) => Change::Refused(why.clone()),
            Verdict::Pending => return None,
        };
        self.verdict = v;
        changed.then_some(change)
    }
}

/// The decision on one window: the preferred plausible candidate (else the window's mean if it is
/// atmospheric), checked against every other source. `Ok` carries a note on what it was checked with.
pub fn decide(
    candidates: &[Option<Candidate>],
    mean_pa: f64,
    autopilot_depth: Option<AutopilotDepth>,
    physics: &Physics,
    agreement: &Agreement,
) -> Result<(Candidate, String), String> {
    let (lo, hi) = physics.atmospheric_pa;
    let atmospheric = |p: f64| p.is_finite() && (lo..=hi).contains(&p);
    let mut plausible = candidates
        .iter()
        .flatten()
        .filter(|c| atmospheric(c.p0_pa))
        .copied();
    let chosen = match plausible.next() {
        Some(c) => c,
        None if atmospheric(mean_pa) => Candidate {
            source: Source::Calibrated,
            p0_pa: mean_pa,
        },
        None => {
            return Err(format!(
                "no surface pressure: the autopilot reported no ground pressure (BAROn_GND_PRESS) in {lo:.0}..{hi:.0} Pa, \
                 no saved p0, and the depth sensor reads {mean_pa:.0} Pa (under water?)"
            ))
        }
    };
    let depth_of = |p0_pa: f64| (mean_pa - p0_pa) / physics.rho_g;
    let ours_m = depth_of(chosen.p0_pa);
    let mut checked = Vec::new();
    for other in plausible {
        let theirs_m = depth_of(other.p0_pa);
        let bound_m = agreement.bound_m(ours_m.max(theirs_m));
        if (ours_m - theirs_m).abs() > bound_m {
            return Err(format!(
                "surface pressure sources disagree: {} p0 {:.0} Pa gives {ours_m:.2} m, {} p0 {:.0} Pa \
                 gives {theirs_m:.2} m (more than {bound_m:.2} m apart)",
                chosen.source, chosen.p0_pa, other.source, other.p0_pa
            ));
        }
        checked.push(other.source.to_string());
    }
    if let Some(d) = autopilot_depth {
        let bound_m = agreement.bound_m(ours_m.max(d.depth_m));
        if (ours_m - d.depth_m).abs() > bound_m {
            return Err(format!(
                "surface pressure disagrees with the autopilot's depth: {} p0 {:.0} Pa gives \
                 {ours_m:.2} m, the autopilot's {} says {:.2} m (more than {bound_m:.2} m apart)",
                chosen.source, chosen.p0_pa, d.message, d.depth_m
            ));
        }
        checked.push(format!(
            "the autopilot's {} ({:.2} m)",
            d.message, d.depth_m
        ));
    }
    let note = if checked.is_empty() {
        "nothing to cross-check it with".to_string()
    } else {
        format!("agrees with {}", checked.join(", "))
    };
    Ok((chosen, note))
}

/// The last good p₀, kept beside the state file. The state file itself is removed after every
/// clean restore, and a p₀ must outlive that (a `systemctl restart` at 10 m).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SavedSurface {
    pub version: u32,
    pub surface_pressure_pa: f64,
    /// What it came from (for the log).
    pub source: String,
    pub saved_unix_s: f64,
    /// The barometer message it is the surface pressure of (each barometer has its own offset: ArduSub
    /// SITL's two differ by 863 Pa, 9 cm); absent in files of version 1 (then SCALED_PRESSURE2).
    #[serde(default)]
    pub depth_sensor: Option<String>,
}

/// The file that keeps p₀ for a state file at `state_file`: `surface.json` in the same directory.
pub fn saved_path(state_file: &std::path::Path) -> std::path::PathBuf {
    state_file.with_file_name("surface.json")
}

/// Reads the saved p₀ as a candidate if it is younger than `max_age_s`; a missing, unreadable or
/// stale file is no candidate (logged).
pub fn read_saved(path: &std::path::Path, max_age_s: f64, depth_sensor: &str) -> Option<Candidate> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
        Err(e) => {
            tracing::warn!("saved surface pressure {}: {e}; not used", path.display());
            return None;
        }
    };
    let saved: SavedSurface = match serde_json::from_str(&text) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("saved surface pressure {}: {e}; not used", path.display());
            return None;
        }
    };
    let saved_sensor = saved.depth_sensor.as_deref().unwrap_or("SCALED_PRESSURE2");
    if saved_sensor != depth_sensor {
        tracing::info!(
            "saved surface pressure {} is {saved_sensor}'s, the depth sensor is now {depth_sensor}: not used",
            path.display()
        );
        return None;
    }
    let age_s = unix_now_s() - saved.saved_unix_s;
    if !(saved.surface_pressure_pa.is_finite() && (0.0..=max_age_s).contains(&age_s)) {
        tracing::info!(
            "saved surface pressure {} ({:.0} Pa, {age_s:.0} s old): too old or invalid, not used",
            path.display(),
            saved.surface_pressure_pa
        );
        return None;
    }
    Some(Candidate {
        source: Source::Saved { age_s },
        p0_pa: saved.surface_pressure_pa,
    })
}

/// Writes the saved p₀ atomically (temporary file, fsync, rename).
pub fn write_saved(
    path: &std::path::Path,
    c: &Candidate,
    depth_sensor: &str,
) -> std::io::Result<()> {
    let saved = SavedSurface {
        version: 2,
        surface_pressure_pa: c.p0_pa,
        source: c.source.to_string(),
        saved_unix_s: unix_now_s(),
        depth_sensor: Some(depth_sensor.to_owned()),
    };
    let text = serde_json::to_string_pretty(&saved).map_err(std::io::Error::other)?;
    write_atomic(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The depth sensor SCALED_PRESSURE2's ground pressure from the autopilot.
    const AUTOPILOT: Source = Source::Autopilot {
        param: "BARO2_GND_PRESS",
    };

    const RHO_G: f64 = 1025.0 * 9.80665;

    fn physics() -> Physics {
        Physics {
            rho_g: RHO_G,
            atmospheric_pa: (60_000.0, 108_500.0),
            samples: 4,
        }
    }

    fn agreement() -> Agreement {
        Agreement {
            min_m: 0.3,
            fraction: 0.05,
            autopilot_depth_wait_s: 2.0,
        }
    }

    fn at(source: Source, p0_pa: f64) -> Option<Candidate> {
        Some(Candidate { source, p0_pa })
    }

    fn ap(depth_m: f64) -> Option<AutopilotDepth> {
        Some(AutopilotDepth {
            message: "VFR_HUD alt",
            depth_m,
        })
    }

    #[test]
    fn the_autopilot_ground_pressure_gives_depth_at_ten_metres() {
        let p_pa = 101_325.0 + RHO_G * 10.0;
        let c = [None, at(AUTOPILOT, 101_325.0), None];
        let (chosen, _) = decide(&c, p_pa, ap(10.0), &physics(), &agreement()).unwrap();
        assert_eq!(chosen.source, AUTOPILOT);
        assert!(((p_pa - chosen.p0_pa) / RHO_G - 10.0).abs() < 1e-9);
    }

    #[test]
    fn a_submerged_start_without_a_reference_is_refused() {
        let err = decide(
            &[None, None, None],
            201_000.0,
            None,
            &physics(),
            &agreement(),
        )
        .unwrap_err();
        assert!(err.contains("no surface pressure"), "{err}");
    }

    #[test]
    fn calibration_at_half_a_metre_is_caught_by_the_autopilot_depth() {
        // The silent case: started at 0.5 m, the first samples would read 0.5 m as 0 m.
        let p_pa = 101_325.0 + RHO_G * 0.5;
        let err = decide(&[None, None, None], p_pa, ap(0.5), &physics(), &agreement()).unwrap_err();
        assert!(err.contains("autopilot's depth"), "{err}");
        let (c, _) = decide(
            &[None, None, None],
            101_325.0,
            ap(0.0),
            &physics(),
            &agreement(),
        )
        .unwrap();
        assert_eq!(c.source, Source::Calibrated);
    }

    #[test]
    fn fresh_water_spec_grav_is_within_the_default_bound_but_a_rebooted_autopilot_is_not() {
        // ArduSub with BARO_SPEC_GRAV 1.0 in sea water: its depth is 2.5 % deeper than ours.
        let p_pa = 101_325.0 + RHO_G * 40.0;
        let c = [None, at(AUTOPILOT, 101_325.0), None];
        assert!(decide(&c, p_pa, ap(40.0 * 1.025), &physics(), &agreement()).is_ok());
        // An autopilot that rebooted at 10 m calibrated there; the saved p0 knows better. Refused.
        let p_pa = 101_325.0 + RHO_G * 10.0;
        let c = [
            None,
            at(AUTOPILOT, p_pa),
            at(Source::Saved { age_s: 60.0 }, 101_325.0),
        ];
        let err = decide(&c, p_pa, ap(0.0), &physics(), &agreement()).unwrap_err();
        assert!(err.contains("disagree"), "{err}");
    }

    #[test]
    fn an_implausible_autopilot_value_falls_back_to_the_saved_one() {
        // BARO2_GND_PRESS 0: no second barometer.
        let p_pa = 101_325.0 + RHO_G * 10.0;
        let c = [
            None,
            at(AUTOPILOT, 0.0),
            at(Source::Saved { age_s: 5.0 }, 101_300.0),
        ];
        let (chosen, _) = decide(&c, p_pa, None, &physics(), &agreement()).unwrap();
        assert!(matches!(chosen.source, Source::Saved { .. }));
    }

    #[test]
    fn the_window_waits_for_the_autopilot_depth_then_decides_without_it() {
        let mut s = SurfaceRef::new(physics(), agreement(), None);
        s.add(Candidate {
            source: AUTOPILOT,
            p0_pa: 101_325.0,
        });
        for k in 0..10 {
            assert_eq!(s.on_pressure(110_000.0, k as f64 * 0.05), None);
        }
        s.on_autopilot_depth(ap(0.86).unwrap(), 0.5);
        assert!(matches!(
            s.on_pressure(110_000.0, 0.55),
            Some(Change::Known(..))
        ));
        assert!(s.known_pa().is_some());
        // Without any autopilot depth: after the wait.
        let mut s = SurfaceRef::new(physics(), agreement(), None);
        s.add(Candidate {
            source: AUTOPILOT,
            p0_pa: 101_325.0,
        });
        let mut t = 0.0;
        while s.known_pa().is_none() {
            s.on_pressure(110_000.0, t);
            t += 0.05;
            assert!(t < 2.2, "never decided");
        }
        assert!(t >= 2.0);
    }

    #[test]
    fn saved_file_round_trip_and_age_limit() {
        let dir = std::env::temp_dir().join(format!("rovctl-surface-{}", std::process::id()));
        let path = saved_path(&dir.join("state.json"));
        assert_eq!(path, dir.join("surface.json"));
        assert_eq!(read_saved(&path, 3600.0, "SCALED_PRESSURE2"), None);
        let c = Candidate {
            source: AUTOPILOT,
            p0_pa: 101_000.0,
        };
        write_saved(&path, &c, "SCALED_PRESSURE2").unwrap();
        assert_eq!(
            read_saved(&path, 3600.0, "SCALED_PRESSURE"),
            None,
            "another barometer's p0"
        );
        let back = read_saved(&path, 3600.0, "SCALED_PRESSURE2").unwrap();
        assert_eq!(back.p0_pa, 101_000.0);
        assert!(matches!(back.source, Source::Saved { .. }));
        assert_eq!(read_saved(&path, -1.0, "SCALED_PRESSURE2"), None);
        std::fs::remove_dir_all(dir).ok();
    }
}
