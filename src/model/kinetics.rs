//! Kinetics: the matrices of M ν̇ + C_RB(ν) ν + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = τ, one short
//! function per symbol (Fossen 2011, ch. 3, 4 and 6), plus the vector forms and partial derivatives the
//! right-hand side and its Jacobians use every control cycle (no 6×6 matrix is formed there).
//!
//! Coriolis–centripetal terms use the form that follows from the kinetic energy ½ νᵀMν alone
//! (Fossen 2011, Theorem 3.2, eq. 3.46):
//!
//! ```text
//! C(ν) = [ 0₃ₓ₃          −S(M₁₁ν₁ + M₁₂ν₂) ]
//!        [ −S(M₁₁ν₁ + M₁₂ν₂)  −S(M₂₁ν₁ + M₂₂ν₂) ]
//! ```
//!
//! It is skew-symmetric for every symmetric M, so it holds with a CG offset (M = M_RB from r_G) and
//! with a full symmetric added-mass matrix (M = M_A, Fossen 2011 ch. 6) alike. With p = [p₁; p₂] = M ν it gives
//! the Kirchhoff form C(ν) ν = [ν₂ × p₁; ν₁ × p₁ + ν₂ × p₂], which is what is evaluated.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::kinematics::{smtrx, EulerTrig};

/// Rigid-body mass matrix about the CO with the CG at r_G (Fossen 2011, eq. 3.44):
/// M_RB = [[m I₃, −m S(r_G)], [m S(r_G), I_b]], I_b the inertia about the CO. With principal axes this is
/// the design note's eq. (2).
pub fn m_rb(mass_kg: f64, inertia_co_kg_m2: &Matrix3<f64>, r_g_m: &Vector3<f64>) -> Matrix6<f64> {
    let ms = smtrx(r_g_m) * mass_kg;
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(Matrix3::identity() * mass_kg));
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-ms));
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&ms);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(inertia_co_kg_m2);
    m
}

/// Coriolis–centripetal matrix of a symmetric inertia matrix M at velocity ν (Fossen 2011, Theorem 3.2,
/// eq. 3.46; `m2c` in gnc.py). Skew-symmetric: νᵀ C(ν) ν = 0.
pub fn m2c(m: &Matrix6<f64>, nu: &Vector6<f64>) -> Matrix6<f64> {
    let p = m * nu;
    let s1 = smtrx(&Vector3::new(p[0], p[1], p[2]));
    let s2 = smtrx(&Vector3::new(p[3], p[4], p[5]));
    let mut c = Matrix6::zeros();
    c.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-s1));
    c.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-s1));
    c.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-s2));
    c
}

/// Rigid-body Coriolis–centripetal matrix C_RB(ν) = m2c(M_RB, ν) (Fossen 2011, eq. 3.46). Valid with the
/// CG away from the CO because M_RB carries r_G.
pub fn c_rb(m_rb: &Matrix6<f64>, nu: &Vector6<f64>) -> Matrix6<f64> {
    m2c(m_rb, nu)
}

/// Hydrodynamic Coriolis–centripetal matrix C_A(ν_r) = m2c(M_A, ν_r) (Fossen 2011, ch. 6): skew-symmetric
/// for any symmetric M_A, diagonal or full. (The design note's eq. 6 is not.)
pub fn c_a(m_a: &Matrix6<f64>, nu_r: &Vector6<f64>) -> Matrix6<f64> {
    m2c(m_a, nu_r)
}

/// C(ν) ν for a symmetric M without forming C: with p = M ν, [ν₂ × p₁; ν₁ × p₁ + ν₂ × p₂].
pub fn coriolis_wrench(m: &Matrix6<f64>, nu: &Vector6<f64>) -> Vector6<f64> {
    let p = m * nu;
    let (p1, p2) = split(&p);
    let (nu1, nu2) = split(nu);
    let top = nu2.cross(&p1);
    let bottom = nu1.cross(&p1) + nu2.cross(&p2);
    join(&top, &bottom)
}

/// ∂(C(ν) ν)/∂ν for a symmetric M. With p = M ν and M = [M₁; M₂] split by rows:
/// top = S(ν₂) M₁ − [0 S(p₁)], bottom = S(ν₁) M₁ + S(ν₂) M₂ − [S(p₁) S(p₂)].
pub fn coriolis_jacobian(m: &Matrix6<f64>, nu: &Vector6<f64>) -> Matrix6<f64> {
    let p = m * nu;
    let (p1, p2) = split(&p);
    let (nu1, nu2) = split(nu);
    let m1 = m.fixed_rows::<3>(0);
    let m2 = m.fixed_rows::<3>(3);
    let s_nu1 = smtrx(&nu1);
    let s_nu2 = smtrx(&nu2);
    let s_p1 = smtrx(&p1);
    let s_p2 = smtrx(&p2);

    let mut jac = Matrix6::zeros();
    jac.fixed_rows_mut::<3>(0).copy_from(&(s_nu2 * m1));
    jac.fixed_rows_mut::<3>(3)
        .copy_from(&(s_nu1 * m1 + s_nu2 * m2));
    let mut top_right = jac.fixed_view_mut::<3, 3>(0, 3);
    top_right -= s_p1;
    let mut bottom_left = jac.fixed_view_mut::<3, 3>(3, 0);
    bottom_left -= s_p1;
    let mut bottom_right = jac.fixed_view_mut::<3, 3>(3, 3);
    bottom_right -= s_p2;
    jac
}

/// Damping matrix D(ν_r) = D_L + D_NL(ν_r) = diag(d_lin) + diag(d_quad ∘ |ν_r|) (Fossen 2011, ch. 6;
/// the design note's eqs. 7–8), from the positive magnitudes −X_u, −X_u|u|, ….
pub fn d(d_lin: &Vector6<f64>, d_quad: &Vector6<f64>, nu_r: &Vector6<f64>) -> Matrix6<f64> {
    Matrix6::from_diagonal(&(d_lin + d_quad.component_mul(&nu_r.abs())))
}

/// D(ν_r) ν_r without forming D.
pub fn damping_wrench(
    d_lin: &Vector6<f64>,
    d_quad: &Vector6<f64>,
    nu_r: &Vector6<f64>,
) -> Vector6<f64> {
    Vector6::from_fn(|i, _| (d_lin[i] + d_quad[i] * nu_r[i].abs()) * nu_r[i])
}

/// ∂(D(ν_r) ν_r)/∂ν_r = diag(d_lin + 2 d_quad ∘ |ν_r|), since d/dν (|ν| ν) = 2|ν| (continuous at 0).
pub fn damping_jacobian(
    d_lin: &Vector6<f64>,
    d_quad: &Vector6<f64>,
    nu_r: &Vector6<f64>,
) -> Matrix6<f64> {
    Matrix6::from_diagonal(&Vector6::from_fn(|i, _| {
        d_lin[i] + 2.0 * d_quad[i] * nu_r[i].abs()
    }))
}

/// Restoring forces and moments g(η) (Fossen 2011, eq. 4.6), full nonlinear form: weight W at r_G and
/// buoyancy B at r_B, z down. Depends on roll φ and pitch θ only.
pub fn g(
    weight_n: f64,
    buoyancy_n: f64,
    r_g: &Vector3<f64>,
    r_b: &Vector3<f64>,
    eta: &Vector6<f64>,
) -> Vector6<f64> {
    restoring(weight_n, buoyancy_n, r_g, r_b, &EulerTrig::of(eta))
}

/// g(η) of eq. 4.6 from the precomputed sines and cosines.
pub(crate) fn restoring(
    w: f64,
    b: f64,
    r_g: &Vector3<f64>,
    r_b: &Vector3<f64>,
    trig: &EulerTrig,
) -> Vector6<f64> {
    let EulerTrig {
        sphi,
        cphi,
        sth,
        cth,
        ..
    } = *trig;
    Vector6::new(
        (w - b) * sth,
        -(w - b) * cth * sphi,
        -(w - b) * cth * cphi,
        -(r_g.y * w - r_b.y * b) * cth * cphi + (r_g.z * w - r_b.z * b) * cth * sphi,
        (r_g.z * w - r_b.z * b) * sth + (r_g.x * w - r_b.x * b) * cth * cphi,
        -(r_g.x * w - r_b.x * b) * cth * sphi - (r_g.y * w - r_b.y * b) * sth,
    )
}

/// ∂g/∂η (6×6): only the φ and θ columns are non-zero. Eq. 4.6 is g = −[(W − B) k; a × k] with
/// a = W r_G − B r_B and k = Rᵀ e₃ = [−sθ, cθ sφ, cθ cφ] (gravity's direction in the body), so
/// ∂g/∂φ and ∂g/∂θ follow from ∂k/∂φ = [0, cθ cφ, −cθ sφ] and ∂k/∂θ = [−cθ, −sθ sφ, −sθ cφ].
pub fn g_jacobian(
    weight_n: f64,
    buoyancy_n: f64,
    r_g: &Vector3<f64>,
    r_b: &Vector3<f64>,
    eta: &Vector6<f64>,
) -> Matrix6<f64> {
    let (sphi, cphi) = eta[3].sin_cos();
    let (sth, cth) = eta[4].sin_cos();
    let a = r_g * weight_n - r_b * buoyancy_n;
    let net = weight_n - buoyancy_n;
    let column = |dk: Vector3<f64>| join(&(-net * dk), &(-a.cross(&dk)));
    let mut jac = Matrix6::zeros();
    jac.set_column(3, &column(Vector3::new(0.0, cth * cphi, -cth * sphi)));
    jac.set_column(4, &column(Vector3::new(-cth, -sth * sphi, -sth * cphi)));
    jac
}

/// Potential energy V(η) of weight and buoyancy (J), zero at the CO's depth 0 and level attitude:
/// V = (B − W) z + e₃ᵀ R (B r_B − W r_G). It is the potential of eq. 4.6: d V/dt = νᵀ g(η) along
/// η̇ = J(η) ν, so without damping ½ νᵀMν + V(η) is conserved.
pub fn potential_energy_j(
    weight_n: f64,
    buoyancy_n: f64,
    r_g: &Vector3<f64>,
    r_b: &Vector3<f64>,
    eta: &Vector6<f64>,
) -> f64 {
    let (sphi, cphi) = eta[3].sin_cos();
    let (sth, cth) = eta[4].sin_cos();
    let k = Vector3::new(-sth, cth * sphi, cth * cphi);
    (buoyancy_n - weight_n) * eta[2] + k.dot(&(r_b * buoyancy_n - r_g * weight_n))
}

/// (ν₁, ν₂) of a 6-vector.
pub(crate) fn split(v: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        Vector3::new(v[0], v[1], v[2]),
        Vector3::new(v[3], v[4], v[5]),
    )
}

/// [a; b].
pub(crate) fn join(a: &Vector3<f64>, b: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_forms_match_the_matrices() {
        let mut m = Matrix6::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1);
        m = m + m.transpose() + Matrix6::identity() * 4.0;
        let nu = Vector6::new(0.4, -0.3, 0.2, 0.7, -0.5, 0.9);
        assert!((m2c(&m, &nu) * nu - coriolis_wrench(&m, &nu)).norm() < 1e-12);
        let dl = Vector6::new(1.0, 2.0, 3.0, 0.1, 0.2, 0.3);
        let dq = Vector6::new(10.0, 20.0, 30.0, 1.0, 2.0, 3.0);
        assert!((d(&dl, &dq, &nu) * nu - damping_wrench(&dl, &dq, &nu)).norm() < 1e-12);
    }
}
