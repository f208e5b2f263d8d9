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
//! each such null direction n (B n = 0, support S, sign pattern σ_i = sign n_i) the bias is
//!
//! ```text
//! f ← f + c n,   c = clamp( max_{i∈S} (f_min − σ_i f_i) / |n_i| ,  0,  c_max ),   c_max = f_bias_max / max|n_i|
//! ```
//!
//! the smallest preload that puts every thruster of the group at least `f_min` on its own side σ_i,
//! as long as that is at most `f_bias_max` per thruster; beyond, c fades out as c_max − 2 (c* − c_max)
//! (c* the preload needed), and it is reduced further so no force leaves its limits. c is a continuous
//! (piecewise-linear) function of f, so the bias adds no jump of its own; while the group's wrench is
//! small each of its thrusters keeps one sign, whatever the noise on f. The wrench is unchanged to
//! round-off (B n = 0). A demand that drives a thruster hard the other way (a current pushing two
//! horizontals backwards) gets its plain allocation back: holding a capped preload there would park
//! that thruster next to the band, where noise flips it.
//!
//! A group whose forces are all exactly zero (nothing asked: the controller is not driving it) gets
//! no preload, so a zero wrench is exactly neutral. The null directions are found per group at construction (the null space of B restricted to the
//! group's columns); a geometry whose groups carry none leaves biasing off. No allocation per call.

use super::{Matrix6x8, ThrustLimits, Vector8, N_THRUSTERS};
use nalgebra::{DMatrix, SVD};

/// At most this many bias directions (one per thruster group).
const MAX_DIRECTIONS: usize = 2;
/// A singular value below this (relative to the largest) counts as zero when looking for a group's
/// null direction.
const NULL_TOLERANCE: f64 = 1e-9;
/// Forces of at most this magnitude count as nothing asked (the T200 map's own zero, N).
const IDLE_FORCE_N: f64 = super::t200::ZERO_FORCE_N;
/// How fast the preload fades once the needed one exceeds the cap (per unit of excess).
const FADE_SLOPE: f64 = 2.0;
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

/// The bias stage: null directions of B, one per thruster group, and the settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ThrustBias {
    settings: BiasSettings,
    directions: [Vector8; MAX_DIRECTIONS],
    count: usize,
}

impl ThrustBias {
    /// No biasing.
    pub fn off() -> Self {
        Self {
            settings: BiasSettings::OFF,
            directions: [Vector8::zeros(); MAX_DIRECTIONS],
            count: 0,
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
        bias
    }

    pub fn settings(&self) -> &BiasSettings {
        &self.settings
    }

    /// The null directions in use (unit vectors, B n = 0).
    pub fn directions(&self) -> &[Vector8] {
        &self.directions[..self.count]
    }

    /// `forces_n` plus the preload of the module doc, within `limits`. Non-finite forces are returned
    /// unchanged (the chain after this turns them into neutral).
    pub fn apply(&self, forces_n: &Vector8, limits: &ThrustLimits) -> Vector8 {
        let mut f = *forces_n;
        if !f.iter().all(|x| x.is_finite()) {
            return f;
        }
        for n in self.directions() {
            // A group asked for nothing at all (exactly zero forces: not driving) stays neutral.
            let idle = (0..N_THRUSTERS)
                .all(|i| n[i].abs() <= SUPPORT_TOLERANCE || f[i].abs() <= IDLE_FORCE_N);
            if idle {
                continue;
            }
            let c = self.preload(&f, n, limits);
            f += n * c;
        }
        f
    }

    /// c for one direction: the smallest preload reaching `min_force_n`, capped, within the limits.
    fn preload(&self, f: &Vector8, n: &Vector8, limits: &ThrustLimits) -> f64 {
        let f_min = self.settings.min_force_n;
        let mut needed: f64 = 0.0;
        let mut largest: f64 = 0.0;
        let mut room = f64::INFINITY;
        for i in 0..N_THRUSTERS {
            let ni = n[i];
            if ni.abs() <= SUPPORT_TOLERANCE {
                continue;
            }
            largest = largest.max(ni.abs());
            needed = needed.max((f_min - ni.signum() * f[i]) / ni.abs());
            // f_i + c n_i must stay within [max_reverse, max_forward].
            let headroom = if ni > 0.0 {
                (limits.max_forward_n - f[i]) / ni
            } else {
                (limits.max_reverse_n - f[i]) / ni
            };
            room = room.min(headroom);
        }
        if largest == 0.0 {
            return 0.0;
        }
        let cap = self.settings.max_preload_n / largest;
        // Beyond the cap the preload fades out (slope FADE_SLOPE), so a thruster loaded the "wrong"
        // way is handed back its own force instead of being held next to the band by a capped
        // preload; the one crossing happens over a narrow range of demand.
        let c = if needed <= cap {
            needed
        } else {
            cap - FADE_SLOPE * (needed - cap)
        };
        c.min(room).max(0.0)
    }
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
