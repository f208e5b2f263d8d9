//! Reference generator: turns a pose setpoint, or a list of waypoints, into a smooth trajectory that the
//! vehicle can actually fly, and samples it at any time (the PID's current point, the MPC's horizon).
//!
//! Each move is a straight line in NED from rest to rest, with a trapezoidal speed profile s(t) (constant
//! acceleration, cruise, constant deceleration): position and velocity are continuous, acceleration is
//! bounded. The line's speed and acceleration limits are the tightest of the along-path limit and the
//! horizontal and vertical caps projected onto the line's direction. Yaw has its own trapezoid over the
//! shortest way round the circle; the faster of the two (translation, yaw) is stretched so both arrive
//! together. Roll and pitch references are level (zero).
//!
//! A new setpoint while moving does not jump the reference: the current motion is first braked to rest at
//! the acceleration limits (a short segment continuing the present velocity), then the new move starts.
//!
//! A streamed setpoint ([`ReferenceGenerator::stream`]: a pose with its velocity, sent several times a
//! second) is taken as it is: the reference is that pose now and moves on at that velocity for
//! [`STREAM_COAST_S`], then brakes to rest. Each new one replaces the plan, so a stream is followed
//! without the stop at every message a goto would make, and a stream that ends leaves the vehicle holding.
//!
//! Time comes in as a value (seconds on any monotonic clock); nothing here reads a clock. Sampling never
//! allocates: the plan lives in a `Vec` reserved for `max_segments` at construction.
//!
//! Yaw is continuous along a plan (it never jumps at ±π) and may therefore leave (−π, π] by less than π;
//! every consumer compares yaw on the circle ([`crate::model::wrap_pi`]).

use nalgebra::{Vector3, Vector6};

use super::{RefPoint, Setpoint};
use crate::model::wrap_pi;

/// How long a streamed setpoint's velocity is continued before the reference brakes (s): 2.5 periods of
/// a 5 Hz stream (what `rovctl identify --excite` sends), so one late message does not stop the move.
pub const STREAM_COAST_S: f64 = 0.5;

/// Speed and acceleration limits of the reference, and the plan's capacity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceSettings {
    /// Speed along the path, ‖ṗ‖ (m/s).
    pub speed_m_s: f64,
    /// Acceleration along the path (m/s²).
    pub accel_m_s2: f64,
    /// Cap on the horizontal speed √(ẋ² + ẏ²) (m/s).
    pub horizontal_speed_m_s: f64,
    /// Cap on the vertical speed |ż| (m/s).
    pub vertical_speed_m_s: f64,
    /// Cap on the horizontal acceleration (m/s²).
    pub horizontal_accel_m_s2: f64,
    /// Cap on the vertical acceleration (m/s²).
    pub vertical_accel_m_s2: f64,
    /// Yaw rate limit |ψ̇| (rad/s).
    pub yaw_rate_rad_s: f64,
    /// Yaw acceleration limit |ψ̈| (rad/s²).
    pub yaw_accel_rad_s2: f64,
    /// Most waypoints one plan may hold (the plan is preallocated for this many moves plus a brake).
    pub max_waypoints: usize,
}

impl Default for ReferenceSettings {
    fn default() -> Self {
        Self {
            speed_m_s: 0.5,
            accel_m_s2: 0.2,
            horizontal_speed_m_s: 0.5,
            vertical_speed_m_s: 0.3,
            horizontal_accel_m_s2: 0.2,
            vertical_accel_m_s2: 0.15,
            yaw_rate_rad_s: 0.5,
            yaw_accel_rad_s2: 0.5,
            max_waypoints: 64,
        }
    }
}

/// Errors of [`ReferenceGenerator::follow`] and [`ReferenceGenerator::goto`]; the plan is left unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    #[error("{given} waypoints: the plan holds at most {max} (reference.max_waypoints)")]
    TooManyWaypoints { given: usize, max: usize },
    #[error("waypoint {index} is not finite")]
    NotFinite { index: usize },
    #[error("time {t_s} s is not finite")]
    BadTime { t_s: f64 },
    #[error("{what} {value:.3} is above the reference's limit {max:.3} ({limit})")]
    TooFast {
        what: &'static str,
        value: f64,
        max: f64,
        limit: &'static str,
    },
}

/// A rest-to-rest (or brake-to-rest) speed profile along one coordinate s ≥ 0:
/// from speed `v0` to cruise speed `vc` at acceleration `a` (t1), cruise (t2), down to rest at `a` (t3).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Trapezoid {
    pub v0: f64,
    pub vc: f64,
    pub a: f64,
    pub t1: f64,
    pub t2: f64,
    pub t3: f64,
}

impl Trapezoid {
    /// Time-optimal rest-to-rest profile over `distance` within speed `v_max` and acceleration `a_max`.
    pub fn rest_to_rest(distance: f64, v_max: f64, a_max: f64) -> Self {
        if distance <= 0.0 {
            return Self::default();
        }
        // Triangular when the cruise speed is never reached: d = vc²/a.
        let vc = v_max.min((distance * a_max).sqrt());
        let t_ramp = vc / a_max;
        let t2 = ((distance - vc * vc / a_max) / vc).max(0.0);
        Self {
            v0: 0.0,
            vc,
            a: a_max,
            t1: t_ramp,
            t2,
            t3: t_ramp,
        }
    }

    /// Rest-to-rest profile over `distance` that takes `duration_s` (≥ the time-optimal one) at the same
    /// acceleration `a_max`, by cruising slower: d = vc (T − vc/a) ⇒ vc = (aT − √(a²T² − 4ad)) / 2.
    pub fn stretched(distance: f64, a_max: f64, duration_s: f64) -> Self {
        if distance <= 0.0 {
            return Self {
                t2: duration_s.max(0.0),
                ..Self::default()
            };
        }
        let at = a_max * duration_s;
        let vc = 0.5 * (at - (at * at - 4.0 * a_max * distance).max(0.0).sqrt());
        let t_ramp = vc / a_max;
        Self {
            v0: 0.0,
            vc,
            a: a_max,
            t1: t_ramp,
            t2: (duration_s - 2.0 * t_ramp).max(0.0),
            t3: t_ramp,
        }
    }

    /// Braking from speed `v0` ≥ 0 to rest at deceleration `a_max`.
    pub fn brake(v0: f64, a_max: f64) -> Self {
        Self {
            v0,
            vc: v0,
            a: a_max,
            t1: 0.0,
            t2: 0.0,
            t3: if v0 > 0.0 { v0 / a_max } else { 0.0 },
        }
    }

    /// Speed `v` ≥ 0 held for [`STREAM_COAST_S`], then braked to rest at `a_max`.
    pub fn coast(v: f64, a_max: f64) -> Self {
        Self {
            t2: STREAM_COAST_S,
            ..Self::brake(v, a_max)
        }
    }

    /// Total duration (s).
    pub fn duration_s(&self) -> f64 {
        self.t1 + self.t2 + self.t3
    }

    /// Distance covered when at rest again.
    pub fn distance(&self) -> f64 {
        self.sample(self.duration_s()).0
    }

    /// (s, ṡ) at time `t_s` after the start; clamped to the ends.
    pub fn sample(&self, t_s: f64) -> (f64, f64) {
        let t = t_s.max(0.0);
        let a1 = if self.vc >= self.v0 { self.a } else { -self.a };
        let s1 = 0.5 * (self.v0 + self.vc) * self.t1;
        if t < self.t1 {
            return (self.v0 * t + 0.5 * a1 * t * t, self.v0 + a1 * t);
        }
        let t = t - self.t1;
        if t < self.t2 {
            return (s1 + self.vc * t, self.vc);
        }
        let s2 = s1 + self.vc * self.t2;
        let t = (t - self.t2).min(self.t3);
        (
            s2 + self.vc * t - 0.5 * self.a * t * t,
            (self.vc - self.a * t).max(0.0),
        )
    }
}

/// One piece of the plan: translation along a line and yaw along the circle, sharing a start time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Segment {
    t_start_s: f64,
    duration_s: f64,
    /// Start position (NED, m) and unit direction of travel.
    p0_m: Vector3<f64>,
    dir: Vector3<f64>,
    line: Trapezoid,
    /// Start yaw (continuous, rad) and direction of turn (±1).
    psi0_rad: f64,
    turn: f64,
    yaw: Trapezoid,
}

impl Segment {
    /// A segment that stays at (`p_m`, `psi_rad`) from `t_start_s` on.
    fn hold(t_start_s: f64, p_m: Vector3<f64>, psi_rad: f64) -> Self {
        Self {
            t_start_s,
            p0_m: p_m,
            psi0_rad: psi_rad,
            turn: 1.0,
            ..Self::default()
        }
    }

    /// (position, NED velocity, yaw, yaw rate) at absolute time `t_s`.
    fn sample(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>, f64, f64) {
        let tau = t_s - self.t_start_s;
        let (s, sdot) = self.line.sample(tau);
        let (a, adot) = self.yaw.sample(tau);
        (
            self.p0_m + self.dir * s,
            self.dir * sdot,
            self.psi0_rad + self.turn * a,
            self.turn * adot,
        )
    }

    fn end(&self) -> (Vector3<f64>, f64) {
        let (p, _, psi, _) = self.sample(self.t_start_s + self.duration_s);
        (p, psi)
    }
}

/// The reference generator. Holds the active plan; see the module doc.
#[derive(Debug, Clone)]
pub struct ReferenceGenerator {
    settings: ReferenceSettings,
    /// Segments in time order; after the last one the reference holds its end pose.
    plan: Vec<Segment>,
}

impl ReferenceGenerator {
    /// A generator holding the pose `eta` (roll and pitch are levelled) from time `t_s`.
    pub fn new(settings: ReferenceSettings, eta: &Vector6<f64>, t_s: f64) -> Self {
        let mut plan = Vec::with_capacity(settings.max_waypoints + 1);
        plan.push(Segment::hold(
            t_s,
            eta.fixed_rows::<3>(0).into_owned(),
            wrap_pi(eta[5]),
        ));
        Self { settings, plan }
    }

    pub fn settings(&self) -> &ReferenceSettings {
        &self.settings
    }

    /// Hold the pose `eta` from `t_s` on, dropping any plan (used when control engages: hold where you are).
    pub fn hold(&mut self, eta: &Vector6<f64>, t_s: f64) {
        self.plan.clear();
        self.plan.push(Segment::hold(
            t_s,
            eta.fixed_rows::<3>(0).into_owned(),
            wrap_pi(eta[5]),
        ));
    }

    /// Go to `target` from wherever the reference is at `t_s`.
    pub fn goto(&mut self, target: &Setpoint, t_s: f64) -> Result<(), ReferenceError> {
        self.follow(std::slice::from_ref(target), t_s)
    }

    /// Visit `waypoints` in order, stopping at each, starting from wherever the reference is at `t_s`.
    pub fn follow(&mut self, waypoints: &[Setpoint], t_s: f64) -> Result<(), ReferenceError> {
        if !t_s.is_finite() {
            return Err(ReferenceError::BadTime { t_s });
        }
        if waypoints.len() > self.settings.max_waypoints {
            return Err(ReferenceError::TooManyWaypoints {
                given: waypoints.len(),
                max: self.settings.max_waypoints,
            });
        }
        if let Some(index) = waypoints.iter().position(|w| {
            !(w.x_m.is_finite() && w.y_m.is_finite() && w.z_m.is_finite() && w.yaw_rad.is_finite())
        }) {
            return Err(ReferenceError::NotFinite { index });
        }
        let (p_now, v_now, psi_now, r_now) = self.segment_at(t_s).sample(t_s);
        self.plan.clear();
        let brake = self.brake(t_s, p_now, v_now, psi_now, r_now);
        let (mut p, mut psi) = brake.end();
        let mut t = brake.t_start_s + brake.duration_s;
        self.plan.push(brake);
        for w in waypoints {
            let target = Vector3::new(w.x_m, w.y_m, w.z_m);
            // Continuous yaw: the goal is the start plus the shortest signed turn.
            let psi_goal = psi + wrap_pi(w.yaw_rad - psi);
            let seg = self.move_segment(t, p, target, psi, psi_goal);
            t += seg.duration_s;
            p = target;
            psi = psi_goal;
            self.plan.push(seg);
        }
        Ok(())
    }

    /// Take a streamed setpoint at `t_s`: the reference is `target` with NED velocity `v_ned` (m/s) and
    /// yaw rate `yaw_rate_rad_s` now, continues so for [`STREAM_COAST_S`], then brakes to rest at the
    /// acceleration limits. Velocities beyond the speed limits are refused; the plan is then unchanged.
    pub fn stream(
        &mut self,
        target: &Setpoint,
        v_ned: &Vector3<f64>,
        yaw_rate_rad_s: f64,
        t_s: f64,
    ) -> Result<(), ReferenceError> {
        if !t_s.is_finite() {
            return Err(ReferenceError::BadTime { t_s });
        }
        let pose = [target.x_m, target.y_m, target.z_m, target.yaw_rad];
        if !(pose.iter().all(|v| v.is_finite())
            && v_ned.iter().all(|v| v.is_finite())
            && yaw_rate_rad_s.is_finite())
        {
            return Err(ReferenceError::NotFinite { index: 0 });
        }
        self.check_stream(v_ned, yaw_rate_rad_s)?;
        // Continuous yaw: the streamed heading on the same turn as the present reference.
        let (_, _, psi_now, _) = self.segment_at(t_s).sample(t_s);
        let psi0 = psi_now + wrap_pi(target.yaw_rad - psi_now);
        let mut seg = Segment::hold(t_s, Vector3::new(target.x_m, target.y_m, target.z_m), psi0);
        let speed = v_ned.norm();
        if speed > 1e-9 {
            seg.dir = v_ned / speed;
            seg.line = Trapezoid::coast(speed, self.line_limits(&seg.dir).1);
        }
        let rate = yaw_rate_rad_s.abs();
        if rate > 1e-12 {
            seg.turn = yaw_rate_rad_s.signum();
            seg.yaw = Trapezoid::coast(rate, self.settings.yaw_accel_rad_s2);
        }
        seg.duration_s = seg.line.duration_s().max(seg.yaw.duration_s());
        self.plan.clear();
        self.plan.push(seg);
        Ok(())
    }

    /// Whether [`Self::stream`] would take this velocity: within the speed limits along its direction
    /// and the yaw-rate limit.
    pub fn check_stream(
        &self,
        v_ned: &Vector3<f64>,
        yaw_rate_rad_s: f64,
    ) -> Result<(), ReferenceError> {
        let speed = v_ned.norm();
        if speed > 1e-9 {
            let (v_max, _) = self.line_limits(&(v_ned / speed));
            if speed > v_max * (1.0 + 1e-9) {
                return Err(ReferenceError::TooFast {
                    what: "speed",
                    value: speed,
                    max: v_max,
                    limit: "reference speed limits along that direction, m/s",
                });
            }
        }
        let max = self.settings.yaw_rate_rad_s;
        if yaw_rate_rad_s.abs() > max * (1.0 + 1e-9) {
            return Err(ReferenceError::TooFast {
                what: "yaw rate",
                value: yaw_rate_rad_s.abs(),
                max,
                limit: "reference.yaw_rate_rad_s, rad/s",
            });
        }
        Ok(())
    }

    /// The reference at time `t_s`: pose η_ref and body velocity ν_ref (in the reference's own body frame,
    /// level: ν_ref = [R_z(ψ_ref)ᵀ ṗ_ref; 0; 0; ψ̇_ref]).
    pub fn sample(&self, t_s: f64) -> RefPoint {
        let (p, v_ned, psi, r) = self.segment_at(t_s).sample(t_s);
        let (s, c) = psi.sin_cos();
        RefPoint {
            eta: Vector6::new(p.x, p.y, p.z, 0.0, 0.0, psi),
            nu: Vector6::new(
                c * v_ned.x + s * v_ned.y,
                -s * v_ned.x + c * v_ned.y,
                v_ned.z,
                0.0,
                0.0,
                r,
            ),
        }
    }

    /// Fills `out[k]` with the reference at `t_s + k·dt_s` (the MPC horizon: N + 1 samples). No allocation.
    pub fn sample_horizon(&self, t_s: f64, dt_s: f64, out: &mut [RefPoint]) {
        for (k, point) in out.iter_mut().enumerate() {
            *point = self.sample(t_s + k as f64 * dt_s);
        }
    }

    /// True when the plan is finished by `t_s` (the reference holds its final pose).
    pub fn is_done(&self, t_s: f64) -> bool {
        t_s >= self.end_time_s()
    }

    /// Time at which the plan ends (s).
    pub fn end_time_s(&self) -> f64 {
        self.plan
            .last()
            .map_or(f64::NEG_INFINITY, |s| s.t_start_s + s.duration_s)
    }

    /// The final pose of the plan as a setpoint.
    pub fn goal(&self) -> Setpoint {
        let (p, psi) = self
            .plan
            .last()
            .map_or((Vector3::zeros(), 0.0), Segment::end);
        Setpoint {
            x_m: p.x,
            y_m: p.y,
            z_m: p.z,
            yaw_rad: wrap_pi(psi),
        }
    }

    /// The segment active at `t_s`: the last one that has started (or the first, before the plan starts).
    fn segment_at(&self, t_s: f64) -> Segment {
        let i = self.plan.partition_point(|s| s.t_start_s <= t_s);
        self.plan[i.saturating_sub(1).min(self.plan.len().saturating_sub(1))]
    }

    /// Brings the present motion (velocity `v_ned`, yaw rate `r`) to rest at the acceleration limits.
    fn brake(&self, t_s: f64, p: Vector3<f64>, v_ned: Vector3<f64>, psi: f64, r: f64) -> Segment {
        let speed = v_ned.norm();
        let mut seg = Segment::hold(t_s, p, psi);
        if speed > 1e-9 {
            seg.dir = v_ned / speed;
            let (_, a_max) = self.line_limits(&seg.dir);
            seg.line = Trapezoid::brake(speed, a_max);
        }
        if r.abs() > 1e-12 {
            seg.turn = r.signum();
            seg.yaw = Trapezoid::brake(r.abs(), self.settings.yaw_accel_rad_s2);
        }
        seg.duration_s = seg.line.duration_s().max(seg.yaw.duration_s());
        seg
    }

    /// A rest-to-rest move from (p0, ψ0) to (p1, ψ1), translation and yaw arriving together.
    fn move_segment(
        &self,
        t_s: f64,
        p0: Vector3<f64>,
        p1: Vector3<f64>,
        psi0: f64,
        psi1: f64,
    ) -> Segment {
        let mut seg = Segment::hold(t_s, p0, psi0);
        let delta = p1 - p0;
        let distance = delta.norm();
        let turn = psi1 - psi0;
        let mut a_line = 1.0;
        if distance > 1e-9 {
            seg.dir = delta / distance;
            let (v_line, a) = self.line_limits(&seg.dir);
            a_line = a;
            seg.line = Trapezoid::rest_to_rest(distance, v_line, a_line);
        }
        let (v_yaw, a_yaw) = (self.settings.yaw_rate_rad_s, self.settings.yaw_accel_rad_s2);
        if turn.abs() > 1e-12 {
            seg.turn = turn.signum();
            seg.yaw = Trapezoid::rest_to_rest(turn.abs(), v_yaw, a_yaw);
        }
        let duration = seg.line.duration_s().max(seg.yaw.duration_s());
        if distance > 1e-9 && seg.line.duration_s() < duration {
            seg.line = Trapezoid::stretched(distance, a_line, duration);
        }
        if turn.abs() > 1e-12 && seg.yaw.duration_s() < duration {
            seg.yaw = Trapezoid::stretched(turn.abs(), a_yaw, duration);
        }
        seg.duration_s = duration;
        seg
    }

    /// Speed and acceleration limits along the unit direction `dir`: the along-path limits and the
    /// horizontal/vertical caps divided by the direction's horizontal/vertical share.
    fn line_limits(&self, dir: &Vector3<f64>) -> (f64, f64) {
        let st = &self.settings;
        let h = dir.x.hypot(dir.y);
        let z = dir.z.abs();
        let cap = |limit: f64, share: f64| {
            if share > 1e-9 {
                limit / share
            } else {
                f64::INFINITY
            }
        };
        let v = st
            .speed_m_s
            .min(cap(st.horizontal_speed_m_s, h))
            .min(cap(st.vertical_speed_m_s, z));
        let a = st
            .accel_m_s2
            .min(cap(st.horizontal_accel_m_s2, h))
            .min(cap(st.vertical_accel_m_s2, z));
        (v, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn gen() -> ReferenceGenerator {
        ReferenceGenerator::new(ReferenceSettings::default(), &Vector6::zeros(), 0.0)
    }

    #[test]
    fn trapezoid_covers_its_distance_within_limits() {
        for (d, v, a) in [(2.0, 0.5, 0.2), (0.1, 0.5, 0.2), (10.0, 1.0, 2.0)] {
            let p = Trapezoid::rest_to_rest(d, v, a);
            assert!((p.distance() - d).abs() < 1e-9, "{d} {v} {a}: {p:?}");
            assert!(p.vc <= v + 1e-12);
            // Time-optimal: the triangular case meets d = a t², the trapezoid d = v(t − v/a).
            let t_opt = if d <= v * v / a {
                2.0 * (d / a).sqrt()
            } else {
                d / v + v / a
            };
            assert!((p.duration_s() - t_opt).abs() < 1e-9);
        }
    }

    #[test]
    fn stretched_trapezoid_takes_the_requested_time() {
        let p = Trapezoid::stretched(2.0, 0.2, 30.0);
        assert!((p.duration_s() - 30.0).abs() < 1e-9);
        assert!((p.distance() - 2.0).abs() < 1e-9);
    }

    #[test]
    fn goto_is_continuous_and_respects_limits() {
        let mut g = gen();
        let st = *g.settings();
        g.goto(
            &Setpoint {
                x_m: 2.0,
                y_m: 2.0,
                z_m: 2.0,
                yaw_rad: PI / 2.0,
            },
            0.0,
        )
        .unwrap();
        let dt = 0.01;
        let mut prev = g.sample(0.0);
        let mut t = dt;
        while t < g.end_time_s() + 1.0 {
            let r = g.sample(t);
            let dp = (r.eta.fixed_rows::<3>(0) - prev.eta.fixed_rows::<3>(0)) / dt;
            assert!(
                dp.norm() <= st.speed_m_s + 1e-6,
                "speed {} at {t}",
                dp.norm()
            );
            assert!(dp.z.abs() <= st.vertical_speed_m_s + 1e-6);
            assert!(
                (r.eta[5] - prev.eta[5]).abs() / dt <= st.yaw_rate_rad_s + 1e-6,
                "yaw rate at {t}"
            );
            let dv = (r.nu - prev.nu).abs() / dt;
            assert!(dv[2] <= st.vertical_accel_m_s2 + 1e-6);
            prev = r;
            t += dt;
        }
        let end = g.sample(g.end_time_s() + 5.0);
        assert!((end.eta - Vector6::new(2.0, 2.0, 2.0, 0.0, 0.0, PI / 2.0)).norm() < 1e-9);
        assert_eq!(end.nu, Vector6::zeros());
    }

    #[test]
    fn a_streamed_setpoint_moves_on_at_its_velocity_then_brakes_to_rest() {
        let mut g = gen();
        let st = *g.settings();
        let sp = Setpoint {
            x_m: 1.0,
            y_m: 2.0,
            z_m: 3.0,
            yaw_rad: 0.5,
        };
        let v = Vector3::new(0.3, 0.0, 0.0);
        g.stream(&sp, &v, 0.2, 10.0).unwrap();
        let r = g.sample(10.3);
        assert!((r.eta[0] - (1.0 + 0.3 * 0.3)).abs() < 1e-12, "{:?}", r.eta);
        assert!((r.eta[5] - (0.5 + 0.2 * 0.3)).abs() < 1e-12);
        assert!((r.nu[0] - 0.3 * (0.5 + 0.06_f64).cos()).abs() < 1e-12);
        // After the coast, braked at the acceleration limits: s = v T + v²/(2a).
        let end = g.sample(100.0);
        let want = 1.0 + 0.3 * STREAM_COAST_S + 0.09 / (2.0 * st.horizontal_accel_m_s2);
        assert!((end.eta[0] - want).abs() < 1e-9, "{} vs {want}", end.eta[0]);
        assert!(end.nu.norm() < 1e-12);
    }

    #[test]
    fn a_five_hertz_stream_of_a_sine_is_followed_between_its_messages() {
        let mut g = gen();
        let (amp, w) = (0.3, std::f64::consts::TAU * 0.25);
        let mut worst: f64 = 0.0;
        for k in 0..100 {
            let t = k as f64 * 0.2;
            let sp = Setpoint {
                x_m: amp * (w * t).sin(),
                y_m: 0.0,
                z_m: 1.0,
                yaw_rad: 0.0,
            };
            g.stream(
                &sp,
                &Vector3::new(amp * w * (w * t).cos(), 0.0, 0.0),
                0.0,
                t,
            )
            .unwrap();
            for j in 0..4 {
                let tj = t + j as f64 * 0.05;
                worst = worst.max((g.sample(tj).eta[0] - amp * (w * tj).sin()).abs());
            }
        }
        // Linear extrapolation over 0.15 s: at most A ω² (0.15 s)² / 2 = 8 mm.
        assert!(worst < 0.009, "{worst}");
    }

    #[test]
    fn a_stream_faster_than_the_limits_is_refused_and_the_plan_kept() {
        let mut g = gen();
        let st = *g.settings();
        let sp = Setpoint {
            x_m: 1.0,
            y_m: 0.0,
            z_m: 0.0,
            yaw_rad: 0.0,
        };
        let too_fast = Vector3::new(st.horizontal_speed_m_s * 1.1, 0.0, 0.0);
        let e = g.stream(&sp, &too_fast, 0.0, 1.0).unwrap_err();
        assert!(
            matches!(e, ReferenceError::TooFast { what: "speed", .. }),
            "{e}"
        );
        let e = g
            .stream(&sp, &Vector3::zeros(), st.yaw_rate_rad_s * 2.0, 1.0)
            .unwrap_err();
        assert!(
            matches!(
                e,
                ReferenceError::TooFast {
                    what: "yaw rate",
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(g.sample(5.0).eta, Vector6::zeros());
    }

    #[test]
    fn replan_while_moving_keeps_velocity_continuous() {
        let mut g = gen();
        let far = Setpoint {
            x_m: 20.0,
            y_m: 0.0,
            z_m: 0.0,
            yaw_rad: 0.0,
        };
        g.goto(&far, 0.0).unwrap();
        let before = g.sample(10.0);
        assert!(before.nu[0] > 0.4, "cruising: {:?}", before.nu);
        g.goto(
            &Setpoint {
                x_m: 0.0,
                y_m: 5.0,
                z_m: 0.0,
                yaw_rad: 0.0,
            },
            10.0,
        )
        .unwrap();
        let after = g.sample(10.0);
        assert!((after.eta - before.eta).norm() < 1e-9);
        assert!((after.nu - before.nu).norm() < 1e-9);
        let end = g.goal();
        assert!((end.y_m - 5.0).abs() < 1e-9 && end.x_m.abs() < 1e-9);
    }
}
