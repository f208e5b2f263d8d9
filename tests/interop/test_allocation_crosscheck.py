#!/usr/bin/env python3
"""Cross-check rovctl's thruster allocation and T200 force -> PWM map against independent numpy code.

    python tests/interop/test_allocation_crosscheck.py --rovctl target/release/rovctl [--wrenches N]

Recomputed here, from config/thrusters.toml and config/t200/*.csv only:

* B (6x8), columns [d_i; r_i x d_i] in output-channel order (Fossen 2011, ch. 11 thrust configuration
  matrix), against `rovctl model params --json`'s `thruster_matrix`;
* the thrust limits at a voltage V: the most thrust each table reaches either way, interpolated linearly
  in V between the two neighbouring tables (the nearest table outside 10..20 V);
* force -> PWM: the blended table F_V(pwm) = (1 - t) F_lo(pwm) + t F_hi(pwm), linear between rows, inverted
  at its first crossing of the force going outwards from 1500 us.

For random wrenches and voltages, `rovctl model allocate --wrench ... --voltage V --json` must give

* `--strategy pseudo_inverse`: clip(B+ tau) (B+ from numpy's SVD pseudo-inverse), to 1e-9;
* `--strategy constrained`: the optimum of  min 1/2 (B f - tau)^T Q (B f - tau) + 1/2 lambda |f|^2,
  l <= f <= u  (Q, lambda from the file's [allocation]). Proved here without trusting any solver: f is
  within the limits and a Lagrangian dual bound computed from f's own gradient (weak duality, exact
  linear algebra) is within 1e-9 of J(f); and the objective equals clarabel-python's optimum of the
  same QP (a separate solver front end) to 1e-7;
* `achieved_wrench` = B f; `saturated` true exactly when tau is out of reach (checked where tau is at
  least 2 % inside or outside the attainable set, found with a clarabel LP);
* `pwm_us` within 4 us of the PWM recomputed from the T200 tables, for each force.

Exit 0 when everything holds, 1 with a FAIL line per mismatch otherwise, 2 for bad usage.
"""

import argparse
import csv
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fossen_reference as fr  # noqa: E402
from fossen_reference import np, tomllib  # noqa: E402

try:
    import clarabel
    import scipy.sparse as sp
except ImportError:  # pragma: no cover
    print("test_allocation_crosscheck.py: needs clarabel (pip install -r "
          "tests/interop/requirements-crosscheck.txt)", file=sys.stderr)
    sys.exit(2)

B_RTOL = 1e-12
PINV_RTOL = 1e-9
# J(f) - (dual lower bound) for the constrained result, relative to the size of the terms the bound sums
# (its round-off is ~1e-15 of that). lambda |f|^2 / 2 is ~5e-6 for the forces here (~1e-9 of the terms),
# so a wrong choice in B's null space shows far above this. Not 1e-11: for a wrench within reach rovctl
# returns the exact least-norm forces (the lambda -> 0 limit: B f = tau, then min |f|), whose J exceeds the
# lambda-regularised optimum by up to ~3e-11 of the terms when a force sits at its limit (the optimum
# trades an O(lambda) wrench error for a smaller |f|).
GAP_RTOL = 1e-10
# Force error against the SVD Tikhonov solution when the box is inactive, in units of the forward-error
# bound eps cond(H) |f| of any solve through H = B^T Q B + lambda I (cond(H) ~ 4e9 at lambda = 1e-9: the
# two null-space directions of B are weighted by lambda alone). Typically ~5e-6 N; the T200 tables
# resolve 0.1 N.
FREE_ERR_BOUNDS = 1.0
# clarabel-python's objective, solved to 1e-9 tolerances (relative to 1 + |J|).
CLARABEL_RTOL = 1e-8
LIMIT_ATOL_N = 1e-9
PWM_TOL_US = 4
NEUTRAL_US, PWM_MIN_US, PWM_MAX_US, ROW_STEP_US = 1500.0, 1100.0, 1900.0, 4.0


# ---------------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------------

def load_thrusters(path):
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    thrusters = sorted(doc["thrusters"], key=lambda t: t["channel"])
    if [t["channel"] for t in thrusters] != list(range(1, 9)):
        raise ValueError(f"{path}: channels are not 1..8")
    return doc, thrusters


def thrust_configuration_matrix(thrusters):
    """B = [d_i; r_i x d_i] column by column (force along d_i at r_i gives the moment r_i x d_i)."""
    cols = []
    for t in thrusters:
        d = np.asarray(t["direction"], dtype=float)
        r = np.asarray(t["position_m"], dtype=float)
        cols.append(np.concatenate([d, np.cross(r, d)]))
    return np.array(cols).T


# ---------------------------------------------------------------------------------------------------
# T200 tables
# ---------------------------------------------------------------------------------------------------

def load_tables(doc, toml_dir):
    """{voltage: (pwm[], thrust[])}, as published (no smoothing)."""
    tables = {}
    for entry in doc["t200"]["tables"]:
        path = os.path.join(toml_dir, entry["file"])
        pwm, thrust = [], []
        with open(path, newline="") as f:
            rows = [line for line in f if line.strip() and not line.lstrip().startswith("#")]
        for row in csv.DictReader(rows):
            pwm.append(float(row["pwm_us"]))
            thrust.append(float(row["thrust_n"]))
        tables[float(entry["voltage_v"])] = (np.array(pwm), np.array(thrust))
    return tables


class T200:
    """The tables at one battery voltage."""

    def __init__(self, tables, voltage_v):
        volts = sorted(tables)
        v = min(max(voltage_v, volts[0]), volts[-1])  # nearest table outside the tabulated range
        hi = next((i for i, vk in enumerate(volts) if vk >= v), len(volts) - 1)
        lo = max(hi - 1, 0)
        if volts[hi] == v:
            lo = hi
        t = 0.0 if lo == hi else (v - volts[lo]) / (volts[hi] - volts[lo])
        (p_lo, f_lo), (p_hi, f_hi) = tables[volts[lo]], tables[volts[hi]]
        assert np.array_equal(p_lo, p_hi)
        self.pwm = p_lo
        self.thrust = (1 - t) * f_lo + t * f_hi
        # Limits: the most thrust each table reaches, blended the same way.
        self.max_forward_n = (1 - t) * f_lo.max() + t * f_hi.max()
        self.max_reverse_n = (1 - t) * f_lo.min() + t * f_hi.min()

    def force_n(self, pwm_us):
        return float(np.interp(pwm_us, self.pwm, self.thrust))

    def pwm_us(self, force_n):
        """First PWM, going outwards from neutral, at which the blended table reaches `force_n`."""
        if force_n == 0.0:
            return NEUTRAL_US
        if force_n >= self.max_forward_n:
            return PWM_MAX_US
        if force_n <= self.max_reverse_n:
            return PWM_MIN_US
        i0 = int(np.searchsorted(self.pwm, NEUTRAL_US))
        step = 1 if force_n > 0 else -1
        i = i0
        while 0 <= i + step < len(self.pwm):
            a, b = self.thrust[i], self.thrust[i + step]
            if (b - force_n) * step >= 0 > (a - force_n) * step:
                return self.pwm[i] + (self.pwm[i + step] - self.pwm[i]) * (force_n - a) / (b - a)
            i += step
        return PWM_MAX_US if step > 0 else PWM_MIN_US


# ---------------------------------------------------------------------------------------------------
# The constrained allocation problem
# ---------------------------------------------------------------------------------------------------

class Problem:
    """J(f) = 1/2 (B f - tau)^T Q (B f - tau) + 1/2 lambda f^T f  on  l <= f <= u."""

    def __init__(self, B, q, lam, tau, lower, upper):
        self.B, self.Q, self.lam, self.tau = B, np.diag(q), lam, tau
        self.l, self.u = np.full(8, lower), np.full(8, upper)
        self.H = B.T @ self.Q @ B + lam * np.eye(8)
        self.g = -B.T @ self.Q @ tau
        self.c = 0.5 * tau @ self.Q @ tau

    def J(self, f):
        e = self.B @ f - self.tau
        return 0.5 * e @ self.Q @ e + 0.5 * self.lam * f @ f

    def dual_bound(self, f):
        """A lower bound on min J over the box, from multipliers read off f's gradient.

        For any mu >= 0 the Lagrangian dual d(mu_l, mu_u) = min_x J(x) - mu_l^T (x - l) - mu_u^T (u - x)
        is <= J* (weak duality). Returns (bound, the size of the terms it sums). Take mu_l = max(grad, 0) where f sits at its lower limit, mu_u =
        max(-grad, 0) where it sits at its upper limit. The inner minimum is an unconstrained strictly
        convex quadratic: J(x) = 1/2 x^T H x + g^T x + c with H = B^T Q B + lambda I, so with
        w = g - mu_l + mu_u it is c + mu_l^T l - mu_u^T u - 1/2 w^T H^-1 w. H^-1 is taken through the SVD
        of [Q^1/2 B; sqrt(lambda) I] (no squaring of the condition number)."""
        grad = self.H @ f + self.g
        scale = 1e-12 * (1 + np.abs(self.l).max())
        at_l = f <= self.l + scale
        at_u = f >= self.u - scale
        mu_l = np.where(at_l, np.maximum(grad, 0), 0.0)
        mu_u = np.where(at_u, np.maximum(-grad, 0), 0.0)
        w = self.g - mu_l + mu_u
        K = np.vstack([np.sqrt(self.Q) @ self.B, math.sqrt(self.lam) * np.eye(8)])
        _, s, vt = np.linalg.svd(K, full_matrices=False)  # H = V diag(s^2) V^T
        y = (vt @ w) / s
        terms = [self.c, mu_l @ self.l, -(mu_u @ self.u), -0.5 * y @ y]
        # What the sum can resolve in floating point: it cancels terms of this size.
        scale = 1.0 + sum(abs(t) for t in terms)
        return sum(terms), scale

    def unconstrained_minimiser(self):
        """argmin J without the box: the Tikhonov solution f = V diag(s / (s^2 + lambda)) U^T Q^1/2 tau of
        Q^1/2 B = U diag(s) V^T (SVD: no normal equations, so lambda = 1e-9 costs no accuracy)."""
        sq = np.sqrt(self.Q)
        u, s, vt = np.linalg.svd(sq @ self.B, full_matrices=False)
        return vt.T @ ((s / (s * s + self.lam)) * (u.T @ (sq @ self.tau)))

    def clarabel_optimum(self):
        """min 1/2 f^T H f + g^T f on the box, by clarabel-python; returns (status, f)."""
        P = sp.csc_matrix(np.triu(self.H))
        A = sp.csc_matrix(np.vstack([np.eye(8), -np.eye(8)]))
        b = np.concatenate([self.u, -self.l])
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-9
        s.max_iter = 200
        sol = clarabel.DefaultSolver(P, self.g, A, b, [clarabel.NonnegativeConeT(16)], s).solve()
        return str(sol.status), np.array(sol.x)


def reach_factor(B, tau, lower, upper):
    """The largest s with s tau = B f for some l <= f <= u (an LP: max s), or None if clarabel fails."""
    # variables [f (8), s]; minimise -s; B f - s tau = 0; f <= u; -f <= -l.
    P = sp.csc_matrix((9, 9))
    q = np.zeros(9)
    q[8] = -1.0
    A = np.zeros((6 + 16 + 1, 9))
    A[:6, :8], A[:6, 8] = B, -tau
    A[6:14, :8], A[14:22, :8] = np.eye(8), -np.eye(8)
    A[22, 8] = 1.0  # s <= 1e6 keeps the LP bounded for tau = 0
    b = np.concatenate([np.zeros(6), np.full(8, upper), np.full(8, -lower), [1e6]])
    st = clarabel.DefaultSettings()
    st.verbose = False
    sol = clarabel.DefaultSolver(P, q, sp.csc_matrix(A), b,
                                 [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(17)], st).solve()
    return float(sol.x[8]) if "Solved" in str(sol.status) else None


# ---------------------------------------------------------------------------------------------------

def random_cases(rng, n):
    """(wrench, voltage) pairs: directions of every kind, sizes from tiny to far out of reach."""
    typical = np.array([120.0, 120.0, 180.0, 25.0, 18.0, 30.0])
    volts = [10.0, 12.0, 16.0, 20.0, 13.7, 9.0, 24.0]
    cases = [(np.zeros(6), 16.0), (np.array([60.0, 0, 0, 0, 0, 0]), 16.0),
             (np.array([0, 0, -90.0, 0, 0, 0]), 12.0), (np.array([0, 0, 0, 0, 0, 15.0]), 18.0),
             (np.array([500.0, -400, 300, 60, -50, 80]), 14.0), (np.array([0.001, 0, 0, 0, 0, 0]), 16.0)]
    for k in range(n):
        direction = rng.normal(size=6) * typical
        if k % 4 == 0:  # sparse requests (one or two axes), as a pilot gives them
            direction[rng.permutation(6)[:4]] = 0.0
        size = 10 ** rng.uniform(-2.5, 0.6)
        v = volts[k] if k < len(volts) else rng.uniform(10.0, 20.0)
        cases.append((direction * size / np.abs(direction / typical).max(), v))
    return cases


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rovctl", default=os.path.join(fr.REPO, "target", "release", "rovctl"))
    ap.add_argument("--wrenches", type=int, default=200)
    ap.add_argument("--seed", type=int, default=200)
    ap.add_argument("--config", default=fr.CONFIG, help="the config/ directory (default: this checkout's)")
    args = ap.parse_args()
    if not os.access(args.rovctl, os.X_OK):
        print(f"test_allocation_crosscheck.py: no rovctl binary at {args.rovctl}", file=sys.stderr)
        return 2
    if not fr.subcommand_available(args.rovctl, ["model", "allocate"]):
        print("SKIP: rovctl model allocate not available in this build")
        return 0
    checks = fr.Checks("allocation_crosscheck")

    thrusters_toml = os.path.join(args.config, "thrusters.toml")
    if not os.path.exists(thrusters_toml):
        print(f"test_allocation_crosscheck.py: {thrusters_toml} is missing", file=sys.stderr)
        return 1
    doc, thrusters = load_thrusters(thrusters_toml)
    B = thrust_configuration_matrix(thrusters)
    tables = load_tables(doc, os.path.dirname(thrusters_toml))
    alloc = doc["allocation"]
    q = np.asarray(alloc["wrench_weights"], dtype=float)
    lam = float(alloc["force_regularisation"])

    p = fr.rovctl_json(args.rovctl, ["model", "params", "--json"])
    B_rov = np.asarray(p["thruster_matrix"], dtype=float)
    checks.check(B_rov.shape == (6, 8) and fr.rel_err(B_rov, B) <= B_RTOL,
                 f"thruster_matrix differs from [d; r x d] of thrusters.toml:\n  rovctl {B_rov.tolist()}\n"
                 f"  numpy  {B.tolist()}")
    names = [t["name"] for t in thrusters]
    checks.check(p.get("thruster_names") == names,
                 f"thruster_names {p.get('thruster_names')} are not the channel order {names}")
    checks.check(np.linalg.matrix_rank(B) == 6, "B from thrusters.toml has rank < 6")
    B_pinv = np.linalg.pinv(B)

    rng = np.random.default_rng(args.seed)
    stats = {"gap": 0.0, "clarabel": 0.0, "free": 0, "free_err": 0.0, "pwm": 0, "saturated": 0, "reach_checked": 0}
    for i, (tau, volts) in enumerate(random_cases(rng, args.wrenches)):
        t200 = T200(tables, volts)
        lo, hi = t200.max_reverse_n, t200.max_forward_n
        wrench = ",".join(repr(float(x)) for x in tau)
        label = f"case {i} (--wrench {wrench} --voltage {volts})"
        results = {}
        for strategy in ["pseudo_inverse", "constrained"]:
            try:
                results[strategy] = fr.rovctl_json(args.rovctl, [
                    "model", "allocate", f"--wrench={wrench}", "--voltage", repr(volts),
                    "--strategy", strategy, "--json"])
            except RuntimeError as e:
                checks.check(False, f"{label}: {e}")
        if len(results) != 2:
            continue

        for strategy, r in results.items():
            f = np.asarray(r["forces_n"], dtype=float)
            pwm = np.asarray(r["pwm_us"], dtype=float)
            achieved = np.asarray(r["achieved_wrench"], dtype=float)
            checks.check(bool(np.all(f >= lo - LIMIT_ATOL_N) and np.all(f <= hi + LIMIT_ATOL_N)),
                         f"{label} {strategy}: forces {f.tolist()} outside [{lo}, {hi}] N")
            checks.check(fr.rel_err(achieved, B @ f, floor=1e-9) <= 1e-12,
                         f"{label} {strategy}: achieved_wrench {achieved.tolist()} != B f {(B @ f).tolist()}")
            for k in range(8):
                want = t200.pwm_us(f[k]) if abs(f[k]) > 1e-6 else None
                if want is None:
                    # Round-off, not a request: neutral, or at most the first row outside the dead band.
                    ok = abs(t200.force_n(pwm[k])) <= 0.5
                    msg = f"force {f[k]} N (round-off) gave {pwm[k]:.0f} us, thrust {t200.force_n(pwm[k])} N"
                else:
                    ok = abs(pwm[k] - want) <= PWM_TOL_US
                    stats["pwm"] = max(stats["pwm"], abs(pwm[k] - want))
                    msg = f"channel {k + 1}: force {f[k]} N -> rovctl {pwm[k]:.0f} us, tables {want:.2f} us"
                checks.check(ok and PWM_MIN_US <= pwm[k] <= PWM_MAX_US, f"{label} {strategy}: {msg}")

        # pseudo-inverse: clip(B+ tau)
        f_pinv = np.clip(B_pinv @ tau, lo, hi)
        got = np.asarray(results["pseudo_inverse"]["forces_n"], dtype=float)
        checks.check(fr.rel_err(got, f_pinv, floor=1.0) <= PINV_RTOL,
                     f"{label} pseudo_inverse: forces {got.tolist()} != clip(B+ tau) {f_pinv.tolist()}")

        # constrained: optimal. (a) a solver-free certificate: J(f) minus a weak-duality lower bound.
        f = np.asarray(results["constrained"]["forces_n"], dtype=float)
        prob = Problem(B, q, lam, tau, lo, hi)
        J = prob.J(f)
        bound, scale = prob.dual_bound(np.clip(f, lo, hi))
        gap = (J - bound) / scale
        stats["gap"] = max(stats["gap"], gap)
        checks.check(gap <= GAP_RTOL,
                     f"{label} constrained: not optimal: J(f) = {J!r}, dual lower bound {bound!r} "
                     f"(gap {J - bound:.3e}, {gap:.2e} of the terms' size {scale:.3e}); f = {f.tolist()}, "
                     f"gradient {(prob.H @ f + prob.g).tolist()}")
        # (b) when the unconstrained minimiser is within the limits it is the answer: compare forces.
        f_free = prob.unconstrained_minimiser()
        if np.all(f_free > lo) and np.all(f_free < hi):
            stats["free"] += 1
            e = float(np.abs(f - f_free).max())
            stats["free_err"] = max(stats["free_err"], e)
            e_max = FREE_ERR_BOUNDS * np.finfo(float).eps * np.linalg.cond(prob.H) * (1 + np.abs(f_free).max())
            checks.check(e <= e_max,
                         f"{label} constrained: forces {f.tolist()} differ from the unconstrained "
                         f"minimiser {f_free.tolist()} (within the limits) by {e:.2e} N, more than "
                         f"eps cond(H) |f| = {e_max:.2e} N")
        # (c) an independent solver: clarabel-python on the same QP must not find a lower J.
        status, f_cl = prob.clarabel_optimum()
        if checks.check("Solved" in status, f"{label}: clarabel-python did not solve the QP ({status})"):
            J_cl = prob.J(np.clip(f_cl, lo, hi))
            d = (J - J_cl) / (1 + abs(J_cl))
            stats["clarabel"] = max(stats["clarabel"], abs(d) if results["constrained"]["saturated"] else 0)
            checks.check(d <= CLARABEL_RTOL,
                         f"{label} constrained: J = {J!r} above clarabel-python's {J_cl!r} (rel {d:.2e})")
            checks.check(J_cl >= bound - GAP_RTOL * scale,
                         f"{label}: clarabel-python's J = {J_cl!r} is below the dual bound {bound!r}: "
                         "the bound in this test is wrong")

        # saturated: exactly when tau is out of reach, where that is clear.
        s = reach_factor(B, tau, lo, hi)
        if s is not None and (s > 1.02 or s < 0.98):
            stats["reach_checked"] += 1
            sat = bool(results["constrained"]["saturated"])
            stats["saturated"] += sat
            checks.check(sat == (s < 1.0),
                         f"{label} constrained: saturated = {sat} but tau is {'out of' if s < 1 else 'within'} "
                         f"reach (largest attainable multiple {s:.4f})")

    # Limits: a request far beyond reach must drive some thruster to each limit the tables give.
    for volts in [10.0, 12.0, 15.0, 16.0, 20.0]:
        t200 = T200(tables, volts)
        r = fr.rovctl_json(args.rovctl, ["model", "allocate", "--wrench=1000,0,1000,0,0,0", "--voltage",
                                         repr(volts), "--strategy", "pseudo_inverse", "--json"])
        f = np.asarray(r["forces_n"], dtype=float)
        checks.check(abs(f.max() - t200.max_forward_n) <= LIMIT_ATOL_N
                     and abs(f.min() - t200.max_reverse_n) <= LIMIT_ATOL_N,
                     f"limits at {volts} V: rovctl clips to [{f.min()}, {f.max()}] N, tables give "
                     f"[{t200.max_reverse_n}, {t200.max_forward_n}] N")

    print(f"worst: constrained optimality gap {stats['gap']:.2e} (of the terms' size), saturated "
          f"|J - J_clarabel| {stats['clarabel']:.2e}, unconstrained-optimum force error "
          f"{stats['free_err']:.2e} N ({stats['free']} cases), "
          f"PWM {stats['pwm']:.2f} us; saturation checked on {stats['reach_checked']} cases "
          f"({stats['saturated']} out of reach)")
    return checks.close()


if __name__ == "__main__":
    sys.exit(main())
