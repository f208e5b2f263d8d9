//! Kinematics of the zyx Euler-angle representation: η̇ = J(η) ν (Fossen 2011, §2.2.1).
//!
//! η = [x y z φ θ ψ] in NED, ν = [u v w p q r] in the body frame. The position rate is R_zyx ν₁ and the
//! Euler-angle rate is T_zyx ν₂. T_zyx is singular at θ = ±90° (gimbal lock): there |cos θ| is clamped
//! to [`COS_THETA_MIN`] with its sign kept, so every value stays finite (never NaN) and the Euler angles
//! merely spin fast while the vehicle passes through vertical.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Smallest |cos θ| used in T_zyx: within ≈0.057° of θ = ±90° the Euler-rate transform is evaluated as
/// if the pitch were that far from vertical. Entries of T_zyx are then bounded by 1 / `COS_THETA_MIN`.
pub const COS_THETA_MIN: f64 = 1e-3;

/// Skew-symmetric cross-product matrix S(a), S(a) b = a × b (Fossen 2011, ch. 2; `Smtrx` in gnc.py).
pub fn smtrx(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Rotation matrix R_zyx(φ, θ, ψ) = R_z(ψ) R_y(θ) R_x(φ): body → NED (Fossen 2011, eq. 2.18).
pub fn rotation_zyx(phi: f64, theta: f64, psi: f64) -> Matrix3<f64> {
    EulerTrig::new(phi, theta, psi).rotation()
}

/// Sines and cosines of the Euler angles, taken once per evaluation of f(x, τ) and shared by R, T and g.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EulerTrig {
    pub sphi: f64,
    pub cphi: f64,
    pub sth: f64,
    pub cth: f64,
    pub spsi: f64,
    pub cpsi: f64,
}

impl EulerTrig {
    pub fn new(phi: f64, theta: f64, psi: f64) -> Self {
        let (sphi, cphi) = phi.sin_cos();
        let (sth, cth) = theta.sin_cos();
        let (spsi, cpsi) = psi.sin_cos();
        Self {
            sphi,
            cphi,
            sth,
            cth,
            spsi,
            cpsi,
        }
    }

    pub fn of(eta: &Vector6<f64>) -> Self {
        Self::new(eta[3], eta[4], eta[5])
    }

    /// R_zyx (Fossen 2011, eq. 2.18).
    pub fn rotation(&self) -> Matrix3<f64> {
        let Self {
            sphi,
            cphi,
            sth,
            cth,
            spsi,
            cpsi,
        } = *self;
        Matrix3::new(
            cpsi * cth,
            -spsi * cphi + cpsi * sth * sphi,
            spsi * sphi + cpsi * cphi * sth,
            spsi * cth,
            cpsi * cphi + sphi * sth * spsi,
            -cpsi * sphi + sth * spsi * cphi,
            -sth,
            cth * sphi,
            cth * cphi,
        )
    }

    /// J(η) = diag(R_zyx, T_zyx).
    pub fn j(&self) -> Matrix6<f64> {
        let mut jm = Matrix6::zeros();
        jm.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation());
        jm.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&self.euler_rate_transform());
        jm
    }

    /// T_zyx with the guarded cos θ (see [`t_zyx`]).
    pub fn euler_rate_transform(&self) -> Matrix3<f64> {
        let (sphi, cphi) = (self.sphi, self.cphi);
        let (cth, _) = guard_cos(self.cth, self.sth);
        let tth = self.sth / cth;
        Matrix3::new(
            1.0,
            sphi * tth,
            cphi * tth,
            0.0,
            cphi,
            -sphi,
            0.0,
            sphi / cth,
            cphi / cth,
        )
    }
}

/// cos θ kept at least [`COS_THETA_MIN`] away from zero, sign kept (+ at exactly zero), and its
/// derivative with respect to θ (zero inside the clamp, where the guarded value is constant).
fn guard_cos(cth: f64, sth: f64) -> (f64, f64) {
    if cth.abs() >= COS_THETA_MIN {
        (cth, -sth)
    } else if cth.is_sign_negative() {
        (-COS_THETA_MIN, 0.0)
    } else {
        (COS_THETA_MIN, 0.0)
    }
}

/// Euler-rate transform T_zyx(φ, θ), Θ̇ = T ω (Fossen 2011, §2.2.1), with |cos θ| clamped to
/// [`COS_THETA_MIN`] near θ = ±90° so it is finite everywhere.
pub fn t_zyx(phi: f64, theta: f64) -> Matrix3<f64> {
    EulerTrig::new(phi, theta, 0.0).euler_rate_transform()
}

/// J(η) = diag(R_zyx, T_zyx), η̇ = J(η) ν (Fossen 2011, §2.2.1, 6-DOF kinematic equations).
pub fn j(eta: &Vector6<f64>) -> Matrix6<f64> {
    EulerTrig::of(eta).j()
}

/// Body-frame current ν_c = [Rᵀ v_c; 0] for a current `v_c_ned` (m/s) given in NED. The current is
/// irrotational, so its angular part is zero (Fossen 2011, §8.3).
pub fn current_body(eta: &Vector6<f64>, v_c_ned: &Vector3<f64>) -> Vector6<f64> {
    let v_c_body = EulerTrig::of(eta).rotation().transpose() * v_c_ned;
    Vector6::new(v_c_body.x, v_c_body.y, v_c_body.z, 0.0, 0.0, 0.0)
}

/// Rate of the body-frame current ν̇_c = [ν_c1 × ω; 0] for a current constant in NED: ν_c1 = Rᵀ v_c
/// and Ṙ = R S(ω) give d(Rᵀ v_c)/dt = −ω × ν_c1 (Fossen 2011, §8.3, Property 8.1). The angular part of
/// `nu_c` is ignored (an irrotational current).
pub fn nu_c_dot(nu_c: &Vector6<f64>, nu: &Vector6<f64>) -> Vector6<f64> {
    let v = Vector3::new(nu_c[0], nu_c[1], nu_c[2]).cross(&Vector3::new(nu[3], nu[4], nu[5]));
    Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0)
}

/// ∂(J(η) ν)/∂η at fixed ν: the 6×6 Jacobian of η̇ with respect to η (columns x, y, z are zero).
///
/// Position rows: R = R_z R_y R_x, so ∂R/∂φ ν₁ = R (e₁ × ν₁), ∂R/∂θ ν₁ = R_z R_y (e₂ × R_x ν₁) and
/// ∂R/∂ψ ν₁ = e₃ × (R ν₁). Euler-rate rows: derivatives of φ̇ = p + (q sφ + r cφ) tθ,
/// θ̇ = q cφ − r sφ, ψ̇ = (q sφ + r cφ)/cθ, using the same guarded cos θ as [`t_zyx`].
pub(crate) fn eta_dot_jacobian_eta(trig: &EulerTrig, nu: &Vector6<f64>) -> Matrix6<f64> {
    let EulerTrig {
        sphi,
        cphi,
        sth,
        cth: cth_raw,
        spsi,
        cpsi,
    } = *trig;
    let nu1 = Vector3::new(nu[0], nu[1], nu[2]);
    let (q, r) = (nu[4], nu[5]);

    let r_x = Matrix3::new(1.0, 0.0, 0.0, 0.0, cphi, -sphi, 0.0, sphi, cphi);
    let r_y = Matrix3::new(cth_raw, 0.0, sth, 0.0, 1.0, 0.0, -sth, 0.0, cth_raw);
    let r_z = Matrix3::new(cpsi, -spsi, 0.0, spsi, cpsi, 0.0, 0.0, 0.0, 1.0);
    let rot = r_z * r_y * r_x;
    let d_phi = rot * Vector3::x().cross(&nu1);
    let d_theta = r_z * r_y * Vector3::y().cross(&(r_x * nu1));
    let d_psi = Vector3::z().cross(&(rot * nu1));

    let mut jac = Matrix6::zeros();
    jac.fixed_view_mut::<3, 1>(0, 3).copy_from(&d_phi);
    jac.fixed_view_mut::<3, 1>(0, 4).copy_from(&d_theta);
    jac.fixed_view_mut::<3, 1>(0, 5).copy_from(&d_psi);

    let (cth, dcth) = guard_cos(cth_raw, sth);
    let tth = sth / cth;
    let dtth = (cth_raw * cth - sth * dcth) / (cth * cth);
    let dsec = -dcth / (cth * cth);
    let a = q * sphi + r * cphi; // q sφ + r cφ
    let da = q * cphi - r * sphi; // ∂a/∂φ
    jac[(3, 3)] = da * tth;
    jac[(3, 4)] = a * dtth;
    jac[(4, 3)] = -q * sphi - r * cphi;
    jac[(5, 3)] = da / cth;
    jac[(5, 4)] = a * dsec;
    jac
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smtrx_is_the_cross_product() {
        let a = Vector3::new(0.3, -1.2, 2.5);
        let b = Vector3::new(-0.7, 0.4, 1.1);
        assert!((smtrx(&a) * b - a.cross(&b)).norm() < 1e-15);
        assert!((smtrx(&a) + smtrx(&a).transpose()).norm() == 0.0);
    }

    #[test]
    fn guard_keeps_the_sign_of_cos_theta() {
        let below = t_zyx(0.2, std::f64::consts::FRAC_PI_2 + 1e-6);
        let above = t_zyx(0.2, std::f64::consts::FRAC_PI_2 - 1e-6);
        // 1/cos θ changes sign through vertical, as the unguarded transform does.
        assert!(below[(2, 2)] < 0.0 && above[(2, 2)] > 0.0);
        assert!((below[(2, 2)].abs() - 0.2f64.cos() / COS_THETA_MIN).abs() < 1e-9);
    }
}
