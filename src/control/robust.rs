//! Robust pole placement: PID gains that keep every plant of an uncertainty set well damped.
//!
//! Pole placement on the controller's model ([`super::gains`]) puts the *nominal* closed-loop poles
//! where asked, but a real vehicle is not the model: a payload, a tether, other thrusters or a 3S
//! battery change the thrust per newton asked by ×0.5..×5 (ArduSub SITL's heave and yaw answer 2-3×
//! harder than the design model), and the thrusters' lag is unknown (0-0.3 s). A loop placed at 4 rad/s
//! on the model then oscillates on the vehicle. So the natural frequency of each DOF is chosen here,
//! at start-up, as the fastest one whose closed loop stays damped on *every* plant of a set:
//!
//! ```text
//! plant     m ÿ + d ẏ + k y = b f,   τ_l ḟ = u − f       b ∈ gain_scale, τ_l ∈ thruster_lag_s
//! control   u_k = −K_p y_k − K_d ẏ_k + K_i Σ (−y_j) h      applied after `delay_samples` periods
//! ```
//!
//! discretised exactly (zero-order hold over the control period h, matrix exponential) so the sampling,
//! the computation/transport delay and the lag are all in the loop. Its worst damping ratio is
//! ζ_worst = min over the set and over the closed-loop eigenvalues z of −Re(s)/|s|, s = ln(z)/h
//! (−1 if any |z| ≥ 1). For each DOF the search walks ω_n down from the configured value (the ceiling)
//! over a geometric grid, with each candidate damping ratio ζ, and keeps the fastest (ω_n, ζ) with
//! ζ_worst ≥ `min_damping_ratio`; if none reaches it, the candidate with the best ζ_worst (and a
//! warning naming the DOF). A D-stability test of this kind is the discrete-time form of asking for
//! gain and phase margin over the set at once (Ackermann, *Robust Control*, 2nd ed., 2002, ch. 2): a
//! loop whose poles keep ζ ≥ 0.3 for b up to 5 has a gain margin beyond 5 on the nominal plant.
//!
//! Everything here runs once, at start-up; the 20 Hz loop only sees the resulting gains.

use nalgebra::{Complex, SMatrix, SVector};

use super::gains::{DofPlant, DOF_NAMES};

/// Grid points per DOF between the ceiling and ceiling / `FREQUENCY_SPAN`.
const FREQUENCY_STEPS: usize = 48;
/// The search goes down to this fraction of the configured natural frequency.
const FREQUENCY_SPAN: f64 = 20.0;

/// Most values in one list of [`RobustSpec`].
pub const MAX_SET: usize = 8;

/// Up to [`MAX_SET`] numbers, stored inline so the settings stay `Copy`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallSet {
    values: [f64; MAX_SET],
    len: usize,
}

impl SmallSet {
    /// The first [`MAX_SET`] of `values`.
    pub fn new(values: &[f64]) -> Self {
        let len = values.len().min(MAX_SET);
        let mut v = [0.0; MAX_SET];
        v[..len].copy_from_slice(&values[..len]);
        Self { values: v, len }
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }
}

/// The uncertainty set and the requirement (config `[pid.robust]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustSpec {
    /// Multipliers b on the thrust the plant gives per newton commanded (effectiveness / mass ratio).
    pub gain_scale: SmallSet,
    /// Thruster lags τ_l the loop must tolerate (s); 0 = instantaneous.
    pub thruster_lag_s: SmallSet,
    /// Control periods between measurement and actuation (0 or 1).
    pub delay_samples: usize,
    /// Control period h (s).
    pub period_s: f64,
    /// ζ_worst the chosen gains must reach.
    pub min_damping_ratio: f64,
    /// Damping ratios of the nominal pair tried at each frequency.
    pub damping_ratio_candidates: SmallSet,
    /// Fraction of the model's hydrodynamic damping the placement counts on (0..=1): the gains
    /// supply the rest, and the set is checked with the model's damping and with this fraction of it
    /// (the Wu 2018 set has a third of set A's).
    pub damping_credit: f64,
}

/// The choice for one DOF.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustChoice {
    pub natural_frequency_rad_s: f64,
    pub damping_ratio: f64,
    /// (K_p, K_i, K_d) placed on the plant with the credited damping.
    pub gains: (f64, f64, f64),
    /// ζ_worst over the set at this choice.
    pub worst_damping_ratio: f64,
    /// False when no candidate reached `min_damping_ratio` (the best one was taken).
    pub meets_requirement: bool,
}

/// PID gains (K_p, K_i, K_d) of one DOF by nominal pole placement (see [`super::gains`]), or `None`
/// when K_d would be negative. Where the righting stiffness k alone is stiffer than asked, K_p keeps
/// half the spring it would have without k, so a tilt is always actively righted (not only by the
/// few centimetres of BG); the robustness test below judges the loop that results.
pub fn placed_gains(
    plant: &DofPlant,
    omega: f64,
    zeta: f64,
    alpha: f64,
) -> Option<(f64, f64, f64)> {
    let p = alpha * omega;
    let spring = plant.m * (omega * omega + 2.0 * zeta * omega * p);
    let kp = (spring - plant.k).max(0.5 * spring);
    let kd = plant.m * (2.0 * zeta * omega + p) - plant.d;
    let ki = plant.m * omega * omega * p;
    (kd >= 0.0).then_some((kp, ki, kd))
}

/// The fastest well-damped (ω_n, ζ) for `plant` at or below `ceiling_rad_s` (module doc).
pub fn choose(
    dof: usize,
    plant: &DofPlant,
    ceiling_rad_s: f64,
    alpha: f64,
    spec: &RobustSpec,
) -> RobustChoice {
    let design = DofPlant {
        d: plant.d * spec.damping_credit,
        ..*plant
    };
    let mut best: Option<RobustChoice> = None;
    for step in 0..FREQUENCY_STEPS {
        let omega =
            ceiling_rad_s * FREQUENCY_SPAN.powf(-(step as f64) / (FREQUENCY_STEPS - 1) as f64);
        for &zeta in spec.damping_ratio_candidates.as_slice() {
            let Some((kp, ki, kd)) = placed_gains(&design, omega, zeta, alpha) else {
                continue;
            };
            let worst = worst_damping_ratio(&design, kp, ki, kd, spec)
                .min(worst_damping_ratio(plant, kp, ki, kd, spec));
            let candidate = RobustChoice {
                natural_frequency_rad_s: omega,
                damping_ratio: zeta,
                gains: (kp, ki, kd),
                worst_damping_ratio: worst,
                meets_requirement: worst >= spec.min_damping_ratio,
            };
            if candidate.meets_requirement {
                // The grid runs from fast to slow: the first that meets it is the fastest; among the
                // damping ratios at this frequency keep the best-damped.
                let better = match best {
                    Some(b) if b.meets_requirement => {
                        b.natural_frequency_rad_s == omega && worst > b.worst_damping_ratio
                    }
                    _ => true,
                };
                if better {
                    best = Some(candidate);
                }
            } else if best.map_or(true, |b| {
                !b.meets_requirement && worst > b.worst_damping_ratio
            }) {
                best = Some(candidate);
            }
        }
        if best.is_some_and(|b| b.meets_requirement) {
            break;
        }
    }
    let choice = best.unwrap_or(RobustChoice {
        gains: placed_gains(&design, ceiling_rad_s, 0.9, alpha).unwrap_or((0.0, 0.0, 0.0)),
        natural_frequency_rad_s: ceiling_rad_s,
        damping_ratio: spec
            .damping_ratio_candidates
            .as_slice()
            .first()
            .copied()
            .unwrap_or(0.9),
        worst_damping_ratio: -1.0,
        meets_requirement: false,
    });
    tracing::debug!(
        "pid {}: ω_n {:.3} rad/s, ζ {:.2}, ζ_worst {:.3} over the robustness set",
        DOF_NAMES[dof],
        choice.natural_frequency_rad_s,
        choice.damping_ratio,
        choice.worst_damping_ratio
    );
    if !choice.meets_requirement {
        tracing::warn!(
            "pid {}: no gains keep ζ ≥ {} over the robustness set; best ζ_worst {:.2} at ω_n {:.2} rad/s",
            DOF_NAMES[dof],
            spec.min_damping_ratio,
            choice.worst_damping_ratio,
            choice.natural_frequency_rad_s
        );
    }
    choice
}

/// ζ_worst of the sampled loop over every (b, τ_l) of the set (module doc); −1 if any is unstable.
pub fn worst_damping_ratio(plant: &DofPlant, kp: f64, ki: f64, kd: f64, spec: &RobustSpec) -> f64 {
    let mut worst = f64::INFINITY;
    for &b in spec.gain_scale.as_slice() {
        for &lag in spec.thruster_lag_s.as_slice() {
            let z = closed_loop_eigenvalues(plant, b, lag, (kp, ki, kd), spec);
            worst = worst.min(damping_of(&z, spec.period_s));
            if worst < 0.0 {
                return -1.0;
            }
        }
    }
    worst
}

type Matrix5 = SMatrix<f64, 5, 5>;
type Matrix4 = SMatrix<f64, 4, 4>;

/// Eigenvalues of the sampled closed loop, state [y, ẏ, f, Σe·h, u_delayed].
pub fn closed_loop_eigenvalues(
    plant: &DofPlant,
    b: f64,
    lag_s: f64,
    (kp, ki, kd): (f64, f64, f64),
    spec: &RobustSpec,
) -> SVector<Complex<f64>, 5> {
    let h = spec.period_s;
    let (ad, bd) = zoh(plant, b, lag_s, h);
    let mut a = Matrix5::zeros();
    // u = −K_p y − K_d ẏ + K_i I
    let gain = [-kp, -kd, 0.0];
    if spec.delay_samples == 0 {
        for r in 0..3 {
            for c in 0..3 {
                a[(r, c)] = ad[(r, c)] + bd[r] * gain[c];
            }
            a[(r, 3)] = bd[r] * ki;
        }
        // The delay state is unused: a zero row and column give one eigenvalue at 0.
    } else {
        for r in 0..3 {
            for c in 0..3 {
                a[(r, c)] = ad[(r, c)];
            }
            a[(r, 4)] = bd[r];
        }
        for c in 0..3 {
            a[(4, c)] = gain[c];
        }
        a[(4, 3)] = ki;
    }
    a[(3, 3)] = 1.0;
    a[(3, 0)] = -h;
    a.complex_eigenvalues()
}

/// Zero-order-hold discretisation of [y, ẏ, f] with input u over `h`: (A_d 3×3, B_d 3), by the matrix
/// exponential of the augmented matrix [[A, B], [0, 0]]. With no lag the input drives ẏ directly and
/// f is a dead state.
fn zoh(plant: &DofPlant, b: f64, lag_s: f64, h: f64) -> (SMatrix<f64, 3, 3>, SVector<f64, 3>) {
    let m = plant.m;
    let mut aug = Matrix4::zeros();
    aug[(0, 1)] = 1.0;
    aug[(1, 0)] = -plant.k / m;
    aug[(1, 1)] = -plant.d / m;
    if lag_s > 0.0 {
        aug[(1, 2)] = b / m;
        aug[(2, 2)] = -1.0 / lag_s;
        aug[(2, 3)] = 1.0 / lag_s;
    } else {
        aug[(1, 3)] = b / m;
    }
    let e = (aug * h).exp();
    let mut ad = e.fixed_view::<3, 3>(0, 0).into_owned();
    if lag_s <= 0.0 {
        // The dead f state: exp(0) would keep it at 1, an eigenvalue on the unit circle.
        ad[(2, 2)] = 0.0;
    }
    let bd = e.fixed_view::<3, 1>(0, 3).into_owned();
    (ad, bd)
}

/// min over eigenvalues of −Re(s)/|s|, s = ln(z)/h; −1 when some |z| ≥ 1. Eigenvalues at the origin
/// (pure delays) are infinitely fast and skipped.
fn damping_of(z: &SVector<Complex<f64>, 5>, h: f64) -> f64 {
    let mut worst = f64::INFINITY;
    for zi in z.iter() {
        let r = zi.norm();
        if r >= 1.0 {
            return -1.0;
        }
        if r < 1e-9 {
            continue;
        }
        let s = Complex::new(r.ln(), zi.im.atan2(zi.re)) / h;
        worst = worst.min(-s.re / s.norm());
    }
    worst
}
