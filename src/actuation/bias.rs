//! Thrust biasing: keep each thruster off its dead band with forces B cannot see.
//!
//! A T200 gives no thrust within about ±30 µs of neutral and its ESC switches the propeller's direction
//! when the command crosses that band. A thruster asked for a force near zero (a horizontal thruster
//! holding station in still water, a vertical one holding a near-neutral vehicle level) then jumps
//! across the band on every sign change of a force of a few hundredths of a newton: the PWM swings by
//! 70 µs, the thrust reverses, and on a plant whose band is wider than the controller's curve (ArduSub
//! SITL: ±25 µs of quadratic thrust) the band becomes a dead zone inside the loop and the integrators
//! hunt around it. Dynamic-positioning systems meet the same problem on azimuth thrusters and answer
//! it with *thrust biasing*: thrusters that push against each other with a small preload that cancels
//! in the wrench (Sørdalen, "Optimal thrust allocation for marine vessels", Control Eng. Practice 5(9),
//! 1997; Fossen 2011, sec. 12.3).
//!
//! The Heavy's B (6×8, rank 6) has a two-dimensional null space, and each of its two thruster groups
//! carries one direction of it on its own: the four horizontals pushing equally (their forces cancel
//! pairwise in X, Y and N) and the four verticals in the pattern (+, −, −, +) (Z, K and M cancel). For
//! each such null direction n (B n = 0, support S) the thrusters get f ← f + c n with one scalar c.
//!
//! Each thruster of S keeps a **side** s_i = ±1, the bias's memory, and the preload is the smallest
//! one that keeps every thruster at least `f_min` on its own side:
//!
//! ```text
//! s_i (f_i + c n_i) ≥ f_min  for i ∈ S   ⇔   L ≤ c ≤ U,      c = clamp(0, L, U),   |c| ≤ c_max = f_bias_max / max|n_i|
//! ```
//!
//! A quiet group starts, and ends after any idle step, on the pattern's sides (s_i = sign n_i): then
//! every constraint is a lower bound and c is the least preload putting each thruster `f_min` on its
//! pattern side, whatever the noise on f, so no thruster of a quiet group ever changes direction.
//!
//! A thruster changes side only when it must. While the present sides can be met (some |c| ≤ c_max
//! within the limits puts every thruster `f_min` on its side) they stay. When they cannot (a demand
//! drives a thruster the other way harder than the cap can hold, or two thrusters' demands close in
//! on each other), every side assignment of the group (2⁴ for the Heavy's groups) is scored by the
//! best worst margin any preload gives it, max_c min_i s_i (f_i + c n_i) − f_min, less `f_min` per
//! thruster that would change side, and the best one is taken with its least preload (or, if even
//! it cannot meet every margin, the preload that maximises the worst one). The cost per change is the
//! hysteresis: a demand must move `f_min` further before a thruster crosses back, so a thruster
//! loaded near the crossing (station keeping in a current, holding a trim moment) crosses zero once
//! instead of on every wobble of its demand. An earlier stateless rule faded the preload out beyond
//! the cap and so parked such thrusters in the dead band: on the robustness grid they reversed ~0.5
//! times a second (0.01 with this rule). c is continuous in f between side changes; at a change the
//! thruster that changes side crosses zero as its demand asked. c is reduced further so no force
//! leaves its limits. The wrench is unchanged to round-off (B n = 0).
//!
//! A group whose forces are all exactly zero (nothing asked: the controller is not driving it) gets
//! no preload, so a zero wrench is exactly neutral, and its sides return to the pattern. The null
//! directions are found per group at construction (the null space of B restricted to the group's
//! columns); a geometry whose groups carry none leaves biasing off. No allocation per call.

use super::{Matrix6x8, ThrustLimits, Vector8, N_THRUSTERS};
use nalgebra::{DMatrix, SVD};

/// At most this many bias directions (one per thruster group).
const MAX_DIRECTIONS: usize = 2;
/// A singular value below this (relative to the largest) counts as zero when looking for a group's
/// null direction.
const NULL_TOLERANCE: f64 = 1e-9;
/// Forces of at most this magnitude count as nothing asked (the T200 map's own zero, N).
const IDLE_FORCE_N: f64 = super::t200::ZERO_FORCE_N;
/// Entries of a null direction below this magnitude are outside its support.
const SUPPORT_TOLERANCE: f64 = 1e-9;

/// Settings of the bias (config `[bias]` of `thrusters.toml`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasSettings {
    /// f_min: the force each thruster of a quiet group is kept at, on its own side (N); 0 = off.
    pub min_force_n: f64,
    /// f_bias_max: the largest preload added to one thruster (N).
    pub max_preload_n: f64,
}

impl BiasSettings {
    /// Biasing off.
    pub const OFF: BiasSettings = BiasSettings {
        min_force_n: 0.0,
        max_preload_n: 0.0,
    };
}

/// The bias stage: null directions of B, one per thruster group, the settings, and each thruster's
/// side (the stage's state: one `ThrustBias` per set of thrusters it drives).
#[derive(Debug, Clone, PartialEq)]
pub struct ThrustBias {
    settings: BiasSettings,
    directions: [Vector8; MAX_DIRECTIONS],
    count: usize,
    /// s_i = ±1 per thruster: the side of zero it is kept on (the pattern's side at start).
    sides: Vector8,
}

impl ThrustBias {
    /// No biasing.
    pub fn off() -> Self {
        Self {
            settings: BiasSettings::OFF,
            directions: [Vector8::zeros(); MAX_DIRECTIONS],
            count: 0,
            sides: Vector8::from_element(1.0),
        }
    }

    /// The bias for thruster matrix `b`, grouping the thrusters by `vertical[i]` (|d_z| > ½).
    pub fn new(b: &Matrix6x8, vertical: &[bool; N_THRUSTERS], settings: BiasSettings) -> Self {
        let mut bias = Self::off();
        if settings.min_force_n <= 0.0 || settings.max_preload_n <= 0.0 {
            return bias;
        }
        bias.settings = settings;
        for group in [true, false] {
            if let Some(n) = group_null_direction(b, vertical, group) {
                bias.directions[bias.count] = n;
                bias.count += 1;
            }
        }
        bias.reset();
        bias
    }

    /// Every thruster back on its pattern's side (neutral was sent, or a new session starts).
    pub fn reset(&mut self) {
        for k in 0..self.count {
            let n = self.directions[k];
            for i in 0..N_THRUSTERS {
                if n[i].abs() > SUPPORT_TOLERANCE {
                    self.sides[i] = n[i].signum();
                }
            }
        }
    }

    pub fn settings(&self) -> &BiasSettings {
        &self.settings
    }

    /// Each thruster's side (±1): where the bias keeps it (the pattern's side for a quiet group).
    pub fn sides(&self) -> &Vector8 {
        &self.sides
    }

    /// The null directions in use (unit vectors, B n = 0).
    pub fn directions(&self) -> &[Vector8] {
        &self.directions[..self.count]
    }

    /// `forces_n` plus the preload of the module doc, within `limits`; updates the sides. Non-finite
    /// forces are returned unchanged (the chain after this turns them into neutral).
    pub fn apply(&mut self, forces_n: &Vector8, limits: &ThrustLimits) -> Vector8 {
        let mut f = *forces_n;
        if !f.iter().all(|x| x.is_finite()) {
            return f;
        }
        for k in 0..self.count {
            let n = self.directions[k];
            // A group asked for nothing at all (exactly zero forces: not driving) stays neutral.
            let idle = (0..N_THRUSTERS)
                .all(|i| n[i].abs() <= SUPPORT_TOLERANCE || f[i].abs() <= IDLE_FORCE_N);
            if idle {
                self.reset_direction(&n);
                continue;
            }
            let c = self.preload(&f, &n, limits);
            f += n * c;
        }
        f
    }

    fn reset_direction(&mut self, n: &Vector8) {
        for i in 0..N_THRUSTERS {
            if n[i].abs() > SUPPORT_TOLERANCE {
                self.sides[i] = n[i].signum();
            }
        }
    }

    /// c for one direction (module doc), after the side changes it needs.
    fn preload(&mut self, f: &Vector8, n: &Vector8, limits: &ThrustLimits) -> f64 {
        let largest = n.amax();
        if largest <= SUPPORT_TOLERANCE {
            return 0.0;
        }
        let cap = self.settings.max_preload_n / largest;
        let (room_lo, room_hi) = limit_room(f, n, limits);
        let (lo, hi) = (room_lo.max(-cap), room_hi.min(cap));
        if lo > hi {
            return 0.0;
        }
        let group = Group::new(n);
        let current = group.mask_of(&self.sides);
        let mut best = (current, self.fit(f, n, &group, current, lo, hi));
        if best.1.slack_n < 0.0 {
            // The present sides no longer fit: the assignment that fits best, each side change
            // costing `f_min` of slack (the hysteresis: a demand must go that much further before a
            // thruster crosses back).
            let change_cost = self.settings.min_force_n;
            let mut best_score = best.1.slack_n;
            for mask in 0..(1u32 << group.count) {
                if mask == current {
                    continue;
                }
                let fit = self.fit(f, n, &group, mask, lo, hi);
                let score = fit.slack_n - change_cost * f64::from((mask ^ current).count_ones());
                if score > best_score {
                    best_score = score;
                    best = (mask, fit);
                }
            }
            group.set_sides(best.0, &mut self.sides);
        }
        best.1.preload
    }

    /// How well the sides of `mask` fit f within [lo, hi]: the best worst margin and the preload.
    fn fit(&self, f: &Vector8, n: &Vector8, group: &Group, mask: u32, lo: f64, hi: f64) -> Fit {
        let f_min = self.settings.min_force_n;
        // Margins g_i(c) = a_i + b_i c = s_i (f_i + c n_i) − f_min.
        let mut a = [0.0; N_THRUSTERS];
        let mut b = [0.0; N_THRUSTERS];
        let (mut lower, mut upper) = (lo, hi);
        for k in 0..group.count {
            let i = group.members[k];
            let s = group.side(mask, k);
            a[k] = s * f[i] - f_min;
            b[k] = s * n[i];
            let root = -a[k] / b[k];
            if b[k] > 0.0 {
                lower = lower.max(root);
            } else {
                upper = upper.min(root);
            }
        }
        let worst = |c: f64| (0..group.count).fold(f64::INFINITY, |m, k| m.min(a[k] + b[k] * c));
        // The best worst margin over [lo, hi] (it scores the assignment): the worst margin is a
        // concave piecewise-linear function of c, so its maximum is at an end of [lo, hi] or where
        // a rising margin meets a falling one.
        let mut fit = Fit {
            slack_n: worst(lo),
            preload: lo,
        };
        let mut consider = |c: f64| {
            let w = worst(c);
            if w > fit.slack_n {
                fit = Fit {
                    slack_n: w,
                    preload: c,
                };
            }
        };
        consider(hi);
        for p in 0..group.count {
            for q in 0..group.count {
                if b[p] > 0.0 && b[q] < 0.0 {
                    let c = (a[q] - a[p]) / (b[p] - b[q]);
                    if c > lo && c < hi {
                        consider(c);
                    }
                }
            }
        }
        if lower <= upper {
            // Every margin can be met: the least preload that meets them (bias costs power).
            fit.preload = 0.0_f64.clamp(lower, upper);
        }
        fit
    }
}

/// The thrusters of one null direction (its support) and their pattern's signs.
struct Group {
    members: [usize; N_THRUSTERS],
    pattern: [f64; N_THRUSTERS],
    count: usize,
}

impl Group {
    fn new(n: &Vector8) -> Self {
        let mut g = Group {
            members: [0; N_THRUSTERS],
            pattern: [0.0; N_THRUSTERS],
            count: 0,
        };
        for i in 0..N_THRUSTERS {
            if n[i].abs() > SUPPORT_TOLERANCE {
                g.members[g.count] = i;
                g.pattern[g.count] = n[i].signum();
                g.count += 1;
            }
        }
        g
    }

    /// Bit k set: member k is off its pattern's side.
    fn mask_of(&self, sides: &Vector8) -> u32 {
        (0..self.count)
            .filter(|&k| sides[self.members[k]] != self.pattern[k])
            .fold(0, |m, k| m | (1 << k))
    }

    fn side(&self, mask: u32, k: usize) -> f64 {
        if mask & (1 << k) == 0 {
            self.pattern[k]
        } else {
            -self.pattern[k]
        }
    }

    fn set_sides(&self, mask: u32, sides: &mut Vector8) {
        for k in 0..self.count {
            sides[self.members[k]] = self.side(mask, k);
        }
    }
}

/// One side assignment's fit: its worst margin beyond `f_min` (N; < 0: some thruster is nearer zero
/// than `f_min`, or on the other side) and the preload c that gives it.
#[derive(Debug, Clone, Copy)]
struct Fit {
    slack_n: f64,
    preload: f64,
}

/// The preloads c that keep every f_i + c n_i within the limits: [lo, hi] (empty if f is outside).
fn limit_room(f: &Vector8, n: &Vector8, limits: &ThrustLimits) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for i in 0..N_THRUSTERS {
        let ni = n[i];
        if ni.abs() <= SUPPORT_TOLERANCE {
            continue;
        }
        let a = (limits.max_forward_n - f[i]) / ni;
        let b = (limits.max_reverse_n - f[i]) / ni;
        lo = lo.max(a.min(b));
        hi = hi.min(a.max(b));
    }
    (lo, hi)
}

/// The unit null direction of B supported on the thrusters of one group (`vertical[i] == group`),
/// if that group's columns of B have a one-dimensional null space in which every member takes part.
/// Its sign is fixed so that its first entry is positive (a deterministic pattern). Runs once, at
/// construction, so its small heap matrices are no concern.
fn group_null_direction(
    b: &Matrix6x8,
    vertical: &[bool; N_THRUSTERS],
    group: bool,
) -> Option<Vector8> {
    let members: Vec<usize> = (0..N_THRUSTERS).filter(|&i| vertical[i] == group).collect();
    let k = members.len();
    if k < 2 {
        return None;
    }
    // The group's columns, padded with zero rows to at least k rows so the SVD returns all k right
    // singular vectors.
    let rows = k.max(6);
    let mut bg = DMatrix::<f64>::zeros(rows, k);
    for (j, &c) in members.iter().enumerate() {
        for r in 0..6 {
            bg[(r, j)] = b[(r, c)];
        }
    }
    let svd = SVD::new(bg, false, true);
    let v_t = svd.v_t?;
    let sigma_max = svd.singular_values.max();
    if sigma_max <= 0.0 {
        return None;
    }
    let null: Vec<usize> = (0..k)
        .filter(|&j| svd.singular_values[j] <= NULL_TOLERANCE * sigma_max)
        .collect();
    // None: the group cannot cancel its own forces; two or more: no single pattern to bias along.
    let [j] = null.as_slice() else {
        return None;
    };
    let mut n = Vector8::zeros();
    for (col, &c) in members.iter().enumerate() {
        n[c] = v_t[(*j, col)];
    }
    // Every member must take part, or one of them would be left on its dead band.
    if members.iter().any(|&c| n[c].abs() <= SUPPORT_TOLERANCE) {
        return None;
    }
    if n[members[0]] < 0.0 {
        n = -n;
    }
    Some(n / n.norm())
}
