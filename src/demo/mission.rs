//! The scripted mission: waypoints relative to the start pose, the "reached" test and the leg timeouts.
//!
//! A waypoint is reached when the position error ‖p − p_wp‖ stays below `tolerance_m` and the heading
//! error |wrap(ψ − ψ_wp)| below `tolerance_yaw_rad` for `hold_s` without a break. A leg that has not
//! been reached `timeout_s` after its setpoint was sent has failed. Times are the plant's clock (its
//! `time_boot_ms`), so a loaded host or `--speed` does not change what "2 s" means.

use crate::model::wrap_pi;
use std::f64::consts::FRAC_PI_2;

/// A pose target in the plant's local NED frame: metres from the EKF origin, yaw from north (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub north_m: f64,
    pub east_m: f64,
    pub down_m: f64,
    pub yaw_rad: f64,
}

impl Pose {
    pub const ORIGIN: Pose = Pose {
        north_m: 0.0,
        east_m: 0.0,
        down_m: 0.0,
        yaw_rad: 0.0,
    };

    fn position(&self) -> [f64; 3] {
        [self.north_m, self.east_m, self.down_m]
    }

    /// ‖p − other.p‖ (m).
    pub fn distance_m(&self, other: &Pose) -> f64 {
        let (a, b) = (self.position(), other.position());
        (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
    }

    /// |wrap(ψ − other.ψ)| (rad).
    pub fn yaw_error_rad(&self, other: &Pose) -> f64 {
        wrap_pi(self.yaw_rad - other.yaw_rad).abs()
    }
}

/// Distance (m) from `p` to the straight segment `a`–`b` (positions only): how far the vehicle is off
/// the path it was sent along.
pub fn path_error_m(p: &Pose, a: &Pose, b: &Pose) -> f64 {
    let (p, a, b) = (p.position(), a.position(), b.position());
    let ab: Vec<f64> = (0..3).map(|i| b[i] - a[i]).collect();
    let ap: Vec<f64> = (0..3).map(|i| p[i] - a[i]).collect();
    let len2: f64 = ab.iter().map(|v| v * v).sum();
    let s = if len2 > 0.0 {
        (ap.iter().zip(&ab).map(|(u, v)| u * v).sum::<f64>() / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (0..3)
        .map(|i| (ap[i] - s * ab[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Which scripted mission.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MissionKind {
    /// Dive, a square at constant depth with a 90° heading change at each corner, return, surface.
    Square,
    /// Dive and one straight leg: the quick end-to-end check.
    Short,
    /// A long lawnmower survey at constant depth and heading (`soak_s` of plant time), then surface:
    /// the daemon's memory, timing and telemetry rotation over an hour.
    Soak,
}

impl MissionKind {
    pub fn name(self) -> &'static str {
        match self {
            MissionKind::Square => "square",
            MissionKind::Short => "short",
            MissionKind::Soak => "soak",
        }
    }
}

/// The mission's geometry and its acceptance test. Defaults are the README's mission.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionSettings {
    pub kind: MissionKind,
    /// Working depth of the square (m); the short mission dives to half of it.
    pub depth_m: f64,
    /// Side of the square (m); the short mission's one leg is half of it.
    pub side_m: f64,
    /// Reached: position error below this (m) ...
    pub tolerance_m: f64,
    /// ... and heading error below this (rad) ...
    pub tolerance_yaw_rad: f64,
    /// ... held without a break for this long (s).
    pub hold_s: f64,
    /// Leg timeout = `timeout_factor` × the leg's travel time at the daemon's speed limits
    /// + `timeout_margin_s` + `hold_s`.
    pub timeout_factor: f64,
    pub timeout_margin_s: f64,
    /// The soak's survey lasts at least this long at the speed limits (plant time, s).
    pub soak_s: f64,
}

impl Default for MissionSettings {
    fn default() -> Self {
        MissionSettings {
            kind: MissionKind::Square,
            depth_m: 2.0,
            side_m: 4.0,
            tolerance_m: 0.2,
            tolerance_yaw_rad: 5f64.to_radians(),
            hold_s: 2.0,
            timeout_factor: 2.5,
            timeout_margin_s: 20.0,
            soak_s: 3600.0,
        }
    }
}

/// The speed limits the daemon's reference trajectory obeys (its config's `[envelope]`), which set
/// how long a leg should take.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedLimits {
    pub horizontal_m_s: f64,
    pub vertical_m_s: f64,
    pub yaw_rate_rad_s: f64,
}

/// One leg: fly from `from` to `to`.
#[derive(Debug, Clone, PartialEq)]
pub struct Leg {
    pub name: String,
    pub from: Pose,
    pub to: Pose,
    /// Give up on the leg this long after its setpoint was sent (s).
    pub timeout_s: f64,
}

impl Leg {
    /// Time to fly the leg at the speed limits, the slowest axis deciding (s).
    pub fn travel_s(&self, limits: &SpeedLimits) -> f64 {
        let horizontal =
            (self.to.north_m - self.from.north_m).hypot(self.to.east_m - self.from.east_m);
        let vertical = (self.to.down_m - self.from.down_m).abs();
        let yaw = self.to.yaw_error_rad(&self.from);
        (horizontal / limits.horizontal_m_s)
            .max(vertical / limits.vertical_m_s)
            .max(yaw / limits.yaw_rate_rad_s)
    }
}

/// Invalid mission settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("mission: {field}: {message}")]
pub struct MissionError {
    pub field: &'static str,
    pub message: String,
}

impl MissionSettings {
    /// Checks every field; the error names it and the allowed range.
    pub fn validate(&self) -> Result<(), MissionError> {
        let check = |field: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(MissionError {
                    field,
                    message: format!("{v} is outside the allowed range [{lo}, {hi}]"),
                })
            }
        };
        check("depth_m", self.depth_m, 0.2, 50.0)?;
        check("side_m", self.side_m, 0.5, 40.0)?;
        check("tolerance_m", self.tolerance_m, 0.01, 2.0)?;
        check("tolerance_yaw_rad", self.tolerance_yaw_rad, 0.001, 0.5)?;
        check("hold_s", self.hold_s, 0.0, 30.0)?;
        check("timeout_factor", self.timeout_factor, 1.0, 20.0)?;
        check("timeout_margin_s", self.timeout_margin_s, 0.0, 600.0)?;
        check("soak_s", self.soak_s, 30.0, 14_400.0)
    }

    /// The legs, starting from `start` (the plant's pose when the demo began). Offsets are in the
    /// start heading's frame (forward, right), so the square is drawn ahead of the vehicle; headings
    /// are the start heading plus a quarter turn per corner, so the vehicle always faces the way it goes.
    pub fn legs(&self, start: &Pose, limits: &SpeedLimits) -> Vec<Leg> {
        let (c, s) = (start.yaw_rad.cos(), start.yaw_rad.sin());
        // Forward f, right r and depth below the surface → NED pose, heading start + k quarter turns.
        let at = |f: f64, r: f64, depth: f64, quarter_turns: i32| Pose {
            north_m: start.north_m + c * f - s * r,
            east_m: start.east_m + s * f + c * r,
            down_m: depth,
            yaw_rad: wrap_pi(start.yaw_rad + f64::from(quarter_turns) * FRAC_PI_2),
        };
        let (d, a) = (self.depth_m, self.side_m);
        let waypoints: Vec<(&str, Pose)> = match self.kind {
            MissionKind::Square => vec![
                ("dive", at(0.0, 0.0, d, 0)),
                ("side 1", at(a, 0.0, d, 0)),
                ("turn 1", at(a, 0.0, d, 1)),
                ("side 2", at(a, a, d, 1)),
                ("turn 2", at(a, a, d, 2)),
                ("side 3", at(0.0, a, d, 2)),
                ("turn 3", at(0.0, a, d, 3)),
                ("side 4", at(0.0, 0.0, d, 3)),
                ("turn 4", at(0.0, 0.0, d, 4)),
                ("surface", at(0.0, 0.0, 0.0, 4)),
            ],
            MissionKind::Short => vec![
                ("dive", at(0.0, 0.0, 0.5 * d, 0)),
                ("leg", at(0.5 * a, 0.0, 0.5 * d, 0)),
            ],
            MissionKind::Soak => self.soak_waypoints(limits, &at),
        };
        let mut from = *start;
        waypoints
            .into_iter()
            .map(|(name, to)| {
                let mut leg = Leg {
                    name: name.to_owned(),
                    from,
                    to,
                    timeout_s: 0.0,
                };
                leg.timeout_s = self.timeout_factor * leg.travel_s(limits)
                    + self.timeout_margin_s
                    + self.hold_s;
                from = to;
                leg
            })
            .collect()
    }
}

/// What a soak leg takes beyond its travel at the speed limits and its hold (s, plant time): the
/// reference's acceleration and the settling into the tolerance, as flown on the built-in plant.
const SOAK_SETTLE_S: f64 = 4.0;

impl MissionSettings {
    /// The soak: dive, then survey passes (four lanes 2.5 × side long, side / 2 apart, at the start
    /// heading, and back to the first lane's start) until the travel time at the speed limits reaches
    /// `soak_s`, then surface.
    fn soak_waypoints(
        &self,
        limits: &SpeedLimits,
        at: &dyn Fn(f64, f64, f64, i32) -> Pose,
    ) -> Vec<(&'static str, Pose)> {
        let (d, lane, step) = (self.depth_m, 2.5 * self.side_m, 0.5 * self.side_m);
        let pass = [
            ("lane", at(lane, 0.0, d, 0)),
            ("step", at(lane, step, d, 0)),
            ("lane", at(0.0, step, d, 0)),
            ("step", at(0.0, 2.0 * step, d, 0)),
            ("lane", at(lane, 2.0 * step, d, 0)),
            ("step", at(lane, 3.0 * step, d, 0)),
            ("lane", at(0.0, 3.0 * step, d, 0)),
            ("return", at(0.0, 0.0, d, 0)),
        ];
        let mut out = vec![("dive", at(0.0, 0.0, d, 0))];
        let mut total_s = 0.0;
        let mut from = out[0].1;
        while total_s < self.soak_s {
            for &(name, to) in &pass {
                let leg = Leg {
                    name: String::new(),
                    from,
                    to,
                    timeout_s: 0.0,
                };
                // Travel at the limits, the hold, and a few seconds of acceleration and settling.
                total_s += leg.travel_s(limits) + self.hold_s + SOAK_SETTLE_S;
                from = to;
                out.push((name, to));
            }
        }
        out.push(("surface", at(0.0, 0.0, 0.0, 0)));
        out
    }
}

/// Where a leg stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LegStatus {
    /// Still flying (or holding, not long enough yet).
    Flying,
    /// Within tolerance for `hold_s`; the time the hold completed (s, plant clock).
    Reached { at_s: f64 },
    /// Not reached within the leg's timeout.
    TimedOut,
}

/// The reached test of one leg, fed one pose at a time.
#[derive(Debug, Clone)]
pub struct Judge {
    target: Pose,
    tolerance_m: f64,
    tolerance_yaw_rad: f64,
    hold_s: f64,
    started_s: f64,
    timeout_s: f64,
    inside_since_s: Option<f64>,
    status: LegStatus,
}

impl Judge {
    /// Starts judging `leg` at plant time `started_s` (when its setpoint went out).
    pub fn new(leg: &Leg, settings: &MissionSettings, started_s: f64) -> Self {
        Judge {
            target: leg.to,
            tolerance_m: settings.tolerance_m,
            tolerance_yaw_rad: settings.tolerance_yaw_rad,
            hold_s: settings.hold_s,
            started_s,
            timeout_s: leg.timeout_s,
            inside_since_s: None,
            status: LegStatus::Flying,
        }
    }

    /// Whether `pose` is within tolerance of the target.
    pub fn within(&self, pose: &Pose) -> bool {
        pose.distance_m(&self.target) < self.tolerance_m
            && pose.yaw_error_rad(&self.target) < self.tolerance_yaw_rad
    }

    /// Since when (plant time, s) the pose has been within tolerance, if it is now.
    pub fn inside_since_s(&self) -> Option<f64> {
        self.inside_since_s
    }

    /// One pose at plant time `t_s` (non-decreasing). Once decided, the status no longer changes.
    pub fn update(&mut self, t_s: f64, pose: &Pose) -> LegStatus {
        if self.status != LegStatus::Flying {
            return self.status;
        }
        if self.within(pose) {
            let since = *self.inside_since_s.get_or_insert(t_s);
            if t_s - since >= self.hold_s {
                self.status = LegStatus::Reached { at_s: t_s };
                return self.status;
            }
        } else {
            self.inside_since_s = None;
        }
        if t_s - self.started_s > self.timeout_s {
            self.status = LegStatus::TimedOut;
        }
        self.status
    }

    pub fn status(&self) -> LegStatus {
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: SpeedLimits = SpeedLimits {
        horizontal_m_s: 0.5,
        vertical_m_s: 0.25,
        yaw_rate_rad_s: 0.5,
    };

    fn pose(n: f64, e: f64, d: f64, yaw_deg: f64) -> Pose {
        Pose {
            north_m: n,
            east_m: e,
            down_m: d,
            yaw_rad: yaw_deg.to_radians(),
        }
    }

    #[test]
    fn square_is_closed_flat_and_turns_a_quarter_at_each_corner() {
        let s = MissionSettings::default();
        let legs = s.legs(&Pose::ORIGIN, &LIMITS);
        assert_eq!(legs.len(), 10);
        // Dive straight down to the working depth.
        assert_eq!(legs[0].to, pose(0.0, 0.0, 2.0, 0.0));
        // Four sides of 4 m at 2 m, each followed by +90°.
        for k in 0..4 {
            let side = &legs[1 + 2 * k];
            let turn = &legs[2 + 2 * k];
            let len = side.from.distance_m(&side.to);
            assert!((len - 4.0).abs() < 1e-12, "side {k}: {len}");
            assert_eq!(side.to.down_m, 2.0);
            assert!(turn.from.distance_m(&turn.to) < 1e-12);
            let dpsi = wrap_pi(turn.to.yaw_rad - turn.from.yaw_rad);
            assert!((dpsi - FRAC_PI_2).abs() < 1e-12, "turn {k}: {dpsi}");
            // The vehicle faces the way the side goes.
            let course =
                (side.to.east_m - side.from.east_m).atan2(side.to.north_m - side.from.north_m);
            assert!(
                wrap_pi(course - side.from.yaw_rad).abs() < 1e-12,
                "side {k}"
            );
        }
        // Back over the start, at the start heading, then up.
        assert!(legs[8].to.distance_m(&pose(0.0, 0.0, 2.0, 0.0)) < 1e-12);
        assert!(legs[8].to.yaw_error_rad(&Pose::ORIGIN) < 1e-12);
        assert!(legs[9].to.distance_m(&Pose::ORIGIN) < 1e-12);
        // Legs chain.
        for w in legs.windows(2) {
            assert_eq!(w[0].to, w[1].from);
        }
    }

    #[test]
    fn square_follows_the_start_heading() {
        // Starting at (10, -3) facing east: "forward" is east, "right" is south.
        let start = pose(10.0, -3.0, 0.0, 90.0);
        let legs = MissionSettings::default().legs(&start, &LIMITS);
        let corner = legs[1].to;
        assert!(corner.distance_m(&pose(10.0, 1.0, 2.0, 90.0)) < 1e-12);
        let next = legs[3].to;
        assert!(next.distance_m(&pose(6.0, 1.0, 2.0, 180.0)) < 1e-12);
        assert!(next.yaw_error_rad(&pose(0.0, 0.0, 0.0, 180.0)) < 1e-12);
    }

    #[test]
    fn short_mission_is_a_dive_and_one_leg() {
        let s = MissionSettings {
            kind: MissionKind::Short,
            ..MissionSettings::default()
        };
        let legs = s.legs(&Pose::ORIGIN, &LIMITS);
        assert_eq!(legs.len(), 2);
        assert_eq!(legs[0].to, pose(0.0, 0.0, 1.0, 0.0));
        assert_eq!(legs[1].to, pose(2.0, 0.0, 1.0, 0.0));
    }

    #[test]
    fn travel_time_is_set_by_the_slowest_axis() {
        let leg = |to: Pose| Leg {
            name: String::new(),
            from: Pose::ORIGIN,
            to,
            timeout_s: 0.0,
        };
        // 4 m at 0.5 m/s = 8 s; 2 m down at 0.25 m/s = 8 s; 90° at 0.5 rad/s = π s.
        assert!((leg(pose(4.0, 0.0, 0.0, 0.0)).travel_s(&LIMITS) - 8.0).abs() < 1e-12);
        assert!((leg(pose(3.0, 4.0, 1.0, 0.0)).travel_s(&LIMITS) - 10.0).abs() < 1e-12);
        let turn = leg(pose(0.0, 0.0, 0.0, 90.0)).travel_s(&LIMITS);
        assert!((turn - std::f64::consts::PI).abs() < 1e-12);
        // The timeout adds the factor, the margin and the hold.
        let s = MissionSettings::default();
        let legs = s.legs(&Pose::ORIGIN, &LIMITS);
        assert!((legs[0].timeout_s - (2.5 * 8.0 + 20.0 + 2.0)).abs() < 1e-12);
    }

    #[test]
    fn path_error_is_the_distance_to_the_segment() {
        let a = pose(0.0, 0.0, 2.0, 0.0);
        let b = pose(4.0, 0.0, 2.0, 0.0);
        // Beside the middle: the lateral offset.
        assert!((path_error_m(&pose(2.0, 0.3, 2.0, 0.0), &a, &b) - 0.3).abs() < 1e-12);
        // Before the start and past the end: the distance to the nearer end.
        assert!((path_error_m(&pose(-3.0, 4.0, 2.0, 0.0), &a, &b) - 5.0).abs() < 1e-12);
        assert!((path_error_m(&pose(5.0, 0.0, 2.0, 0.0), &a, &b) - 1.0).abs() < 1e-12);
        // A turn on the spot: the distance to the point.
        assert!((path_error_m(&pose(0.0, 0.0, 1.0, 0.0), &a, &a) - 1.0).abs() < 1e-12);
    }

    fn judge_for(to: Pose) -> Judge {
        let leg = Leg {
            name: "t".into(),
            from: Pose::ORIGIN,
            to,
            timeout_s: 30.0,
        };
        Judge::new(&leg, &MissionSettings::default(), 100.0)
    }

    #[test]
    fn reached_after_an_unbroken_hold() {
        let target = pose(0.0, 0.0, 2.0, 0.0);
        let mut j = judge_for(target);
        // Inside at t = 101; a step outside at 102 restarts the hold; inside again from 102.5.
        assert_eq!(
            j.update(101.0, &pose(0.0, 0.1, 2.0, 1.0)),
            LegStatus::Flying
        );
        assert_eq!(
            j.update(102.0, &pose(0.0, 0.25, 2.0, 1.0)),
            LegStatus::Flying
        );
        assert_eq!(j.inside_since_s(), None);
        assert_eq!(
            j.update(102.5, &pose(0.0, 0.0, 2.1, -4.0)),
            LegStatus::Flying
        );
        assert_eq!(
            j.update(104.4, &pose(0.0, 0.0, 2.1, -4.0)),
            LegStatus::Flying
        );
        assert_eq!(
            j.update(104.5, &pose(0.1, 0.0, 2.0, 0.0)),
            LegStatus::Reached { at_s: 104.5 }
        );
        // Decided: later poses do not change it.
        assert_eq!(
            j.update(200.0, &pose(9.0, 9.0, 9.0, 0.0)),
            LegStatus::Reached { at_s: 104.5 }
        );
    }

    #[test]
    fn heading_counts_and_wraps() {
        let mut j = judge_for(pose(0.0, 0.0, 2.0, 179.0));
        // −179° is 2° from 179°: inside. 173° is 6° away: outside.
        assert!(j.within(&pose(0.0, 0.0, 2.0, -179.0)));
        assert!(!j.within(&pose(0.0, 0.0, 2.0, 173.0)));
        assert_eq!(
            j.update(101.0, &pose(0.0, 0.0, 2.0, 173.0)),
            LegStatus::Flying
        );
        assert_eq!(j.inside_since_s(), None);
    }

    #[test]
    fn timeout_when_never_held() {
        let mut j = judge_for(pose(0.0, 0.0, 2.0, 0.0));
        assert_eq!(j.update(129.9, &Pose::ORIGIN), LegStatus::Flying);
        assert_eq!(j.update(130.1, &Pose::ORIGIN), LegStatus::TimedOut);
    }

    #[test]
    fn bad_settings_name_the_field_and_range() {
        let s = MissionSettings {
            tolerance_m: 0.0,
            ..MissionSettings::default()
        };
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("tolerance_m") && e.contains("[0.01, 2]"), "{e}");
        assert!(MissionSettings::default().validate().is_ok());
    }
}
