//! Structural sparsity of the discrete Jacobians A_k = ∂x⁺/∂x and B_k = ∂x⁺/∂u.
//!
//! The QP's pattern must be fixed once, yet must hold every entry that can be non-zero at some
//! state, or a later cycle would silently drop it. The entries of A_k and B_k are (piecewise)
//! analytic functions of (x, τ): such a function that vanishes on a set of positive measure vanishes
//! identically. So the union of the non-zeros over a handful of random, generic linearisation points
//! is the structural pattern for this vehicle (with probability one), including the zeros that this
//! vehicle's symmetries make exact (e.g. r_G on the z axis) and excluding the numeric zeros of a
//! particular point (hover has C(ν) = 0 and level attitude, which would hide most couplings).
//!
//! For RK4 the position columns of A stay identity (nothing depends on x, y, z), yaw enters only
//! the horizontal kinematics, and the rest fills in; Euler keeps the one-step structure of ∂f/∂x.

use nalgebra::Vector6;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::model::{Environment, Integrator, State, Vehicle};

const NX: usize = 12;

/// Number of random linearisation points sampled (plus hover).
const SAMPLES: usize = 24;

/// Column-major masks of the entries of A = ∂x⁺/∂x (12×12) and B^τ = ∂x⁺/∂τ (12×6) that are
/// non-zero somewhere. (The input matrix of the QP is B^τ G for a constant G, whose pattern the
/// caller composes.)
pub fn structural_masks(
    vehicle: &Vehicle,
    dt_s: f64,
    integrator: Integrator,
) -> (Vec<bool>, Vec<bool>) {
    let mut a_mask = vec![false; NX * NX];
    let mut b_mask = vec![false; NX * 6];
    // Fixed seed: the pattern (and so the solver's ordering) is reproducible run to run.
    let mut rng = SmallRng::seed_from_u64(0x5eed_b10e_2026);
    for s in 0..=SAMPLES {
        let (x, tau, env) = if s == 0 {
            (State::zeros(), Vector6::zeros(), Environment::default())
        } else {
            random_point(&mut rng)
        };
        let (a, b_tau) = vehicle.discrete_jacobians(&x, &tau, &env, dt_s, integrator);
        for (m, v) in a_mask.iter_mut().zip(a.iter()) {
            *m |= *v != 0.0;
        }
        for (m, v) in b_mask.iter_mut().zip(b_tau.iter()) {
            *m |= *v != 0.0;
        }
    }
    (a_mask, b_mask)
}

/// A generic point well inside the operating envelope (|φ|, |θ| < 1.2 rad keeps clear of the Euler
/// singularity), with the disturbance wrench the MPC feeds as τ_ext. No current: the MPC's
/// prediction model has none (the disturbance estimate stands in for it).
fn random_point(rng: &mut SmallRng) -> (State, Vector6<f64>, Environment) {
    let mut x = State::zeros();
    for i in 0..6 {
        x[i] = rng.random_range(-1.5..1.5);
    }
    for i in 6..9 {
        x[i] = rng.random_range(-10.0..10.0);
    }
    x[9] = rng.random_range(-1.2..1.2);
    x[10] = rng.random_range(-1.2..1.2);
    x[11] = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let tau = Vector6::from_fn(|i, _| {
        let s = if i < 3 { 80.0 } else { 10.0 };
        rng.random_range(-s..s)
    });
    let tau_ext = Vector6::from_fn(|i, _| {
        let s = if i < 3 { 20.0 } else { 3.0 };
        rng.random_range(-s..s)
    });
    (
        x,
        tau,
        Environment {
            nu_c: Vector6::zeros(),
            tau_ext,
        },
    )
}
