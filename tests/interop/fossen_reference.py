"""An independent numpy implementation of Fossen's 6-DOF marine-craft model, for cross-checking rovctl.

T. I. Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, Wiley 2011. Written from the
equations in the style of Fossen's PythonVehicleSimulator (``gnc.py``: ``Smtrx``, ``Rzyx``, ``Tzyx``,
``m2c``, ``gvect``), sharing nothing with the Rust code: the rotation is a product of the three
elementary rotations, the rigid-body Coriolis wrench comes from the Newton-Euler equations about the CO,
and the restoring wrench from the forces of weight and buoyancy rotated into the body.

Frames: body x forward, y starboard, z down; NED; eta = [x, y, z, phi, theta, psi] (zyx Euler angles),
nu = [u, v, w, p, q, r]. The equations of motion (Fossen 2011, ch. 2-4, 6 and 8, relative-velocity form):

    M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau,
    eta_dot = J(eta) nu,    nu_r = nu - nu_c,

with nu_c = [R^T v_c; 0] the body-frame velocity of an irrotational current v_c that is constant in NED.
Its body-frame derivative follows from R_dot = R S(omega): d(R^T v_c)/dt = -omega x (R^T v_c), so
nu_r_dot = nu_dot - nu_c_dot with nu_c_dot = [-omega x nu_c1; 0] = [nu_c1 x omega; 0].

Also here: loading a vehicle TOML the way its comments describe it (not the way rovctl's loader does), and
small helpers the interop tests share (running rovctl, comparing arrays).
"""

import json
import math
import os
import subprocess
import sys

try:
    import numpy as np
except ImportError:  # pragma: no cover
    print("crosscheck: numpy is not installed (pip install -r tests/interop/requirements-crosscheck.txt)",
          file=sys.stderr)
    sys.exit(2)

try:
    import tomllib  # Python >= 3.11
except ImportError:  # pragma: no cover
    print("crosscheck: needs Python >= 3.11 (tomllib)", file=sys.stderr)
    sys.exit(2)

REPO = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
CONFIG = os.path.join(REPO, "config")


# --------------------------------------------------------------------------------------------------
# Kinematics (Fossen 2011, ch. 2)
# --------------------------------------------------------------------------------------------------

def Smtrx(a):
    """Skew-symmetric S(a) with S(a) b = a x b."""
    a = np.asarray(a, dtype=float)
    return np.array([[0.0, -a[2], a[1]],
                     [a[2], 0.0, -a[0]],
                     [-a[1], a[0], 0.0]])


def Rx(phi):
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def Rzyx(phi, theta, psi):
    """Body -> NED rotation R = Rz(psi) Ry(theta) Rx(phi) (Fossen 2011, eq. 2.18)."""
    return Rz(psi) @ Ry(theta) @ Rx(phi)


def Tzyx(phi, theta):
    """Euler-angle rates Theta_dot = T(phi, theta) omega (Fossen 2011, eq. 2.28); singular at theta = +-90 deg."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    cth, tth = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sphi * tth, cphi * tth],
                     [0.0, cphi, -sphi],
                     [0.0, sphi / cth, cphi / cth]])


def Tzyx_inverse(phi, theta):
    """omega = T^-1 Theta_dot, the body rates of given Euler-angle rates (Fossen 2011, eq. 2.29)."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    return np.array([[1.0, 0.0, -sth],
                     [0.0, cphi, cth * sphi],
                     [0.0, -sphi, cth * cphi]])


def eta_dot(eta, nu):
    """eta_dot = J(eta) nu = [R nu_1; T nu_2]."""
    phi, theta, psi = eta[3], eta[4], eta[5]
    return np.concatenate([Rzyx(phi, theta, psi) @ nu[:3], Tzyx(phi, theta) @ nu[3:]])


# --------------------------------------------------------------------------------------------------
# Kinetics (Fossen 2011, ch. 3, 4 and 6)
# --------------------------------------------------------------------------------------------------

def M_rb(mass_kg, inertia_co, r_g):
    """Rigid-body mass matrix about the CO, CG at r_g (Fossen 2011, eq. 3.44); inertia_co about the CO."""
    mS = mass_kg * Smtrx(r_g)
    return np.block([[mass_kg * np.eye(3), -mS], [mS, np.asarray(inertia_co, dtype=float)]])


def m2c(M, nu):
    """Coriolis-centripetal matrix from a symmetric inertia matrix M (Fossen 2011, Theorem 3.2, eq. 3.46)."""
    M = 0.5 * (M + M.T)
    nu1, nu2 = nu[:3], nu[3:]
    a1 = M[:3, :3] @ nu1 + M[:3, 3:] @ nu2
    a2 = M[3:, :3] @ nu1 + M[3:, 3:] @ nu2
    C = np.zeros((6, 6))
    C[:3, 3:] = -Smtrx(a1)
    C[3:, :3] = -Smtrx(a1)
    C[3:, 3:] = -Smtrx(a2)
    return C


def rigid_body_coriolis_newton_euler(mass_kg, inertia_co, r_g, nu):
    """C_RB(nu) nu from the Newton-Euler equations about the CO (Fossen 2011, eqs. 3.19 and 3.29):

        m [v_dot + w x v + w_dot x r_g + w x (w x r_g)] = f
        I_o w_dot + w x I_o w + m r_g x (v_dot + w x v) = m_o

    the velocity-dependent part is [m (w x v + w x (w x r_g)); w x I_o w + m r_g x (w x v)].
    """
    v, w = nu[:3], nu[3:]
    r_g = np.asarray(r_g, dtype=float)
    I_o = np.asarray(inertia_co, dtype=float)
    force = mass_kg * (np.cross(w, v) + np.cross(w, np.cross(w, r_g)))
    moment = np.cross(w, I_o @ w) + mass_kg * np.cross(r_g, np.cross(w, v))
    return np.concatenate([force, moment])


def damping(d_lin, d_quad, nu_r):
    """D(nu_r) nu_r with D = diag(d_lin) + diag(d_quad |nu_r|) (Fossen 2011, ch. 6; magnitudes > 0)."""
    return (np.asarray(d_lin) + np.asarray(d_quad) * np.abs(nu_r)) * nu_r


def gvect(W, B, theta, phi, r_bg, r_bb):
    """Restoring forces and moments in component form (Fossen 2011, eq. 4.6)."""
    sth, cth = math.sin(theta), math.cos(theta)
    sphi, cphi = math.sin(phi), math.cos(phi)
    xg, yg, zg = r_bg
    xb, yb, zb = r_bb
    return np.array([
        (W - B) * sth,
        -(W - B) * cth * sphi,
        -(W - B) * cth * cphi,
        -(yg * W - yb * B) * cth * cphi + (zg * W - zb * B) * cth * sphi,
        (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cphi,
        -(xg * W - xb * B) * cth * sphi - (yg * W - yb * B) * sth,
    ])


def g_from_forces(W, B, eta, r_g, r_b):
    """Restoring wrench from first principles (Fossen 2011, eq. 4.5): weight W (down, +z NED) acts at r_g,
    buoyancy B (up) at r_b; both rotated into the body with R^T; g(eta) is minus their wrench."""
    R = Rzyx(eta[3], eta[4], eta[5])
    f_g = R.T @ np.array([0.0, 0.0, W])
    f_b = R.T @ np.array([0.0, 0.0, -B])
    return -np.concatenate([f_g + f_b, np.cross(r_g, f_g) + np.cross(r_b, f_b)])


def nu_c_dot(nu_c, nu):
    """Body-frame rate of an irrotational current constant in NED: d(R^T v_c)/dt = -omega x nu_c1."""
    return np.concatenate([-np.cross(nu[3:], nu_c[:3]), np.zeros(3)])


def nu_c_dot_finite_difference(eta, nu, nu_c, h=1e-6):
    """The same rate by differentiating R(Theta(t))^T v_c numerically along Theta_dot = T omega: a check
    of the sign convention that uses nothing but Rzyx and Tzyx."""
    phi, theta, psi = eta[3], eta[4], eta[5]
    v_c = Rzyx(phi, theta, psi) @ nu_c[:3]
    rate = Tzyx(phi, theta) @ nu[3:]
    ang = np.array([phi, theta, psi])
    plus, minus = ang + h * rate, ang - h * rate
    d = (Rzyx(*plus).T @ v_c - Rzyx(*minus).T @ v_c) / (2 * h)
    return np.concatenate([d, np.zeros(3)])


class Vehicle:
    """Model parameters as numpy arrays: either from `rovctl model params --json` or from a vehicle TOML."""

    def __init__(self, m_rb, m_a, d_lin, d_quad, weight_n, buoyancy_n, r_g, r_b):
        self.m_rb = np.asarray(m_rb, dtype=float)
        self.m_a = np.asarray(m_a, dtype=float)
        self.d_lin = np.asarray(d_lin, dtype=float)
        self.d_quad = np.asarray(d_quad, dtype=float)
        self.W = float(weight_n)
        self.B = float(buoyancy_n)
        self.r_g = np.asarray(r_g, dtype=float)
        self.r_b = np.asarray(r_b, dtype=float)
        # Mass and inertia about the CO recovered from M_RB (eq. 3.44), for the Newton-Euler form.
        self.mass_kg = self.m_rb[0, 0]
        self.inertia_co = self.m_rb[3:, 3:]
        self.M = self.m_rb + self.m_a

    @classmethod
    def from_params_json(cls, p):
        return cls(p["m_rb"], p["m_a"], p["d_lin"], p["d_quad"], p["weight_n"], p["buoyancy_n"],
                   p["r_g"], p["r_b"])

    def restoring(self, eta):
        return g_from_forces(self.W, self.B, eta, self.r_g, self.r_b)

    def nu_dot(self, eta, nu, tau, nu_c):
        """nu_dot = M^-1 (tau - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g(eta) + M_A nu_c_dot)."""
        nu_r = nu - nu_c
        rhs = (tau
               - rigid_body_coriolis_newton_euler(self.mass_kg, self.inertia_co, self.r_g, nu)
               - m2c(self.m_a, nu_r) @ nu_r
               - damping(self.d_lin, self.d_quad, nu_r)
               - self.restoring(eta)
               + self.m_a @ nu_c_dot(nu_c, nu))
        return np.linalg.solve(self.M, rhs)

    def xdot(self, eta, nu, tau, nu_c):
        """(eta_dot, nu_dot)."""
        return eta_dot(eta, nu), self.nu_dot(eta, nu, tau, nu_c)


# --------------------------------------------------------------------------------------------------
# A vehicle TOML, read from its documented meaning (config/bluerov2-heavy.toml's comments)
# --------------------------------------------------------------------------------------------------

def vehicle_from_toml(path):
    """Vehicle and the raw TOML: M_RB from mass, inertia about the CO and r_g (eq. 3.44); W = m g and
    B = rho g V, or W and B as given; M_A, D_L and D_NL from the positive magnitudes."""
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    rb, hs = doc["rigid_body"], doc["hydrostatics"]
    mass = float(rb["mass_kg"])
    if "inertia_diag_kg_m2" in rb:
        inertia = np.diag(np.asarray(rb["inertia_diag_kg_m2"], dtype=float))
    else:
        inertia = np.asarray(rb["inertia_kg_m2"], dtype=float)
    r_g = np.asarray(rb["r_g_m"], dtype=float)
    r_b = np.asarray(hs["r_b_m"], dtype=float)
    if "weight_n" in hs:
        W, B = float(hs["weight_n"]), float(hs["buoyancy_n"])
    else:
        g = float(hs["gravity_m_s2"])
        W = mass * g
        B = float(hs["water_density_kg_m3"]) * g * float(hs["displaced_volume_m3"])
    am = doc["added_mass"]
    m_a = np.diag(np.asarray(am["diagonal"], dtype=float)) if "diagonal" in am \
        else np.asarray(am["full"], dtype=float)
    dmp = doc["damping"]
    v = Vehicle(M_rb(mass, inertia, r_g), m_a, dmp["linear"], dmp["quadratic"], W, B, r_g, r_b)
    return v, doc


# --------------------------------------------------------------------------------------------------
# Shared test helpers
# --------------------------------------------------------------------------------------------------

class Checks:
    """Counts passed and failed checks, prints failures with their numbers, and gives the exit code."""

    def __init__(self, name):
        self.name = name
        self.passed = 0
        self.failed = 0

    def check(self, ok, message):
        if ok:
            self.passed += 1
        else:
            self.failed += 1
            print(f"FAIL {self.name}: {message}", file=sys.stderr)
        return ok

    def close(self):
        print(f"{self.name}: {self.passed} passed, {self.failed} failed")
        return 0 if self.failed == 0 else 1


def rel_err(a, b, floor=1.0):
    """max |a - b| / max(max |b|, floor): a relative error that does not blow up near zero."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), floor))


def run_rovctl(rovctl, args, stdin=None, timeout=120):
    """(returncode, stdout, stderr) of `rovctl ARGS`."""
    p = subprocess.run([rovctl] + list(args), input=stdin, capture_output=True, text=True,
                       timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def rovctl_json(rovctl, args, stdin=None):
    """JSON output of a rovctl command that must succeed."""
    code, out, err = run_rovctl(rovctl, args, stdin)
    if code != 0:
        raise RuntimeError(f"`rovctl {' '.join(args)}` exited {code}: {err.strip()}")
    return json.loads(out)


def subcommand_available(rovctl, args):
    """False when `rovctl ARGS --help` fails (the subcommand is not in this build)."""
    code, out, _ = run_rovctl(rovctl, list(args) + ["--help"], timeout=30)
    return code == 0


def _self_test():
    """The reference's own consistency: eq. 4.6 against eq. 4.5, m2c(M_RB) against Newton-Euler, R
    orthonormal, T against its inverse, and the current's rate against a finite difference."""
    rng = np.random.default_rng(1)
    r_g, r_b = np.array([0.01, -0.02, 0.03]), np.array([-0.01, 0.005, -0.02])
    inertia = np.array([[0.3, 0.01, -0.02], [0.01, 0.25, 0.015], [-0.02, 0.015, 0.4]])
    for _ in range(50):
        eta = np.concatenate([rng.normal(size=3), rng.uniform(-3, 3), rng.uniform(-1.4, 1.4),
                              rng.uniform(-3, 3)], axis=None)
        nu = rng.normal(size=6)
        nu_c = np.concatenate([rng.normal(size=3), np.zeros(3)])
        g1 = gvect(120.0, 118.0, eta[4], eta[3], r_g, r_b)
        g2 = g_from_forces(120.0, 118.0, eta, r_g, r_b)
        assert np.allclose(g1, g2, rtol=0, atol=1e-12), (g1, g2)
        c1 = m2c(M_rb(12.0, inertia, r_g), nu) @ nu
        c2 = rigid_body_coriolis_newton_euler(12.0, inertia, r_g, nu)
        assert np.allclose(c1, c2, rtol=0, atol=1e-12), (c1, c2)
        R = Rzyx(*eta[3:])
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.allclose(Tzyx(*eta[3:5]) @ Tzyx_inverse(*eta[3:5]), np.eye(3), atol=1e-9)
        fd = nu_c_dot_finite_difference(eta, nu, nu_c)
        assert np.allclose(nu_c_dot(nu_c, nu), fd, rtol=0, atol=1e-7), (nu_c_dot(nu_c, nu), fd)
    print("fossen_reference self-test: ok")


if __name__ == "__main__":
    _self_test()
