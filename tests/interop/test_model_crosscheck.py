#!/usr/bin/env python3
"""Cross-check rovctl's 6-DOF model against an independent numpy implementation (fossen_reference.py).

    python tests/interop/test_model_crosscheck.py --rovctl target/release/rovctl [--states N] [--seed S]

For each shipped vehicle file (config/bluerov2-heavy.toml, config/bluerov2-heavy-wu2018.toml):

1. `rovctl model params --json --vehicle FILE` is compared with the file itself, read here from its
   documented meaning: M_RB rebuilt from mass, inertia about the CO and r_G (Fossen 2011, eq. 3.44),
   W = m g and B = rho g V (or W, B as given), M_A, D_L, D_NL, r_G, r_B. The default (no --vehicle) must
   be the same as config/bluerov2-heavy.toml (the embedded copy is that file).
2. N random states (fixed seed) go to `rovctl model xdot --vehicle FILE` as JSON lines; eta_dot and
   nu_dot are compared with the reference evaluated from the params JSON, to 1e-9 relative. The states
   cover every roll, pitch up to 85 deg either way, yaw all round, fast rotation, large thrust, and an
   irrotational NED current rotated into the body (nu_c = [R^T v_c; 0], the input rovctl documents).

The reference first checks itself (fossen_reference._self_test): eq. 4.6 against eq. 4.5, m2c(M_RB)
against Newton-Euler, and the current's rate against a finite difference of R^T v_c.

Exit 0 when everything holds, 1 with a FAIL line per mismatch otherwise, 2 for bad usage.
"""

import argparse
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fossen_reference as fr  # noqa: E402
from fossen_reference import np  # noqa: E402

VEHICLES = ["bluerov2-heavy.toml", "bluerov2-heavy-wu2018.toml"]
# Parameters are copied, not computed, apart from W = m g, B = rho g V and the products in M_RB.
PARAM_RTOL = 1e-12
# f(x, tau) is a short sum of products; both sides evaluate it in double precision.
XDOT_RTOL = 1e-9


def random_states(rng, n):
    """(eta, nu, tau, nu_c or None) tuples."""
    out = []
    for k in range(n):
        pos = rng.normal(scale=20.0, size=3)
        phi = rng.uniform(-math.pi, math.pi)
        # Pitch up to 85 deg (|cos theta| >= 0.087, far from rovctl's 1e-3 guard on T_zyx).
        theta = rng.uniform(-1.48, 1.48)
        psi = rng.uniform(-3 * math.pi, 3 * math.pi)  # not wrapped: the model must not care
        eta = np.array([*pos, phi, theta, psi])
        nu = np.concatenate([rng.normal(scale=1.0, size=3), rng.normal(scale=1.5, size=3)])
        tau = np.concatenate([rng.normal(scale=60.0, size=3), rng.normal(scale=8.0, size=3)])
        if k % 5 == 0:
            nu_c = None  # no current: the field is optional
        else:
            v_c_ned = rng.normal(scale=0.6, size=3)
            R = fr.Rzyx(phi, theta, psi)
            nu_c = np.concatenate([R.T @ v_c_ned, np.zeros(3)])
        out.append((eta, nu, tau, nu_c))
    # A few hand-picked ones: rest, upside down, nose straight up-ish, spinning in a strong current.
    out.append((np.zeros(6), np.zeros(6), np.zeros(6), None))
    out.append((np.array([0, 0, 5, math.pi, 0, 0]), np.zeros(6), np.zeros(6), None))
    out.append((np.array([1, 2, 3, 0.3, 1.48, -2.0]), np.array([0.5, 0, 0, 0, 0.2, 0]),
                np.zeros(6), np.array([0.3, -0.2, 0.1, 0, 0, 0])))
    out.append((np.array([0, 0, 10, -2.5, -1.2, 2.9]), np.array([0.2, -0.4, 0.3, 3.0, -2.0, 4.0]),
                np.array([80, -60, 40, 10, -12, 9.0]), np.array([1.5, -1.0, 0.5, 0, 0, 0])))
    return out


def check_params(checks, label, p, ref):
    """params JSON against the TOML read here."""
    fields = [("m_rb", ref.m_rb), ("m_a", ref.m_a), ("d_lin", ref.d_lin), ("d_quad", ref.d_quad),
              ("weight_n", ref.W), ("buoyancy_n", ref.B), ("r_g", ref.r_g), ("r_b", ref.r_b)]
    for name, want in fields:
        if name not in p:
            checks.check(False, f"{label}: params JSON has no field `{name}`")
            continue
        got = np.asarray(p[name], dtype=float)
        want = np.asarray(want, dtype=float)
        if got.shape != want.shape:
            checks.check(False, f"{label}: {name} has shape {got.shape}, expected {want.shape}")
            continue
        err = fr.rel_err(got, want, floor=1e-300)
        checks.check(err <= PARAM_RTOL,
                     f"{label}: {name} differs from the TOML (rel err {err:.2e}):\n"
                     f"  rovctl {got.tolist()}\n  TOML   {want.tolist()}")
    # Physical sanity of what the file describes (not of the code): M_RB and M symmetric positive definite.
    for name, m in [("M_RB", ref.m_rb), ("M", ref.M)]:
        sym = np.allclose(m, m.T, rtol=0, atol=1e-12)
        pd = sym and bool(np.all(np.linalg.eigvalsh(m) > 0))
        checks.check(pd, f"{label}: {name} from the TOML is not symmetric positive definite")


def check_xdot(checks, label, rovctl, vehicle_args, ref, states):
    lines = []
    for eta, nu, tau, nu_c in states:
        d = {"eta": eta.tolist(), "nu": nu.tolist(), "tau": tau.tolist()}
        if nu_c is not None:
            d["nu_c"] = nu_c.tolist()
        lines.append(json.dumps(d))
    code, out, err = fr.run_rovctl(rovctl, ["model", "xdot"] + vehicle_args, stdin="\n".join(lines) + "\n")
    if not checks.check(code == 0, f"{label}: `rovctl model xdot` exited {code}: {err.strip()}"):
        return
    outputs = [json.loads(l) for l in out.splitlines() if l.strip()]
    if not checks.check(len(outputs) == len(states),
                        f"{label}: {len(states)} input lines gave {len(outputs)} output lines"):
        return
    worst = (0.0, None)
    for i, ((eta, nu, tau, nu_c), o) in enumerate(zip(states, outputs)):
        nu_c_v = np.zeros(6) if nu_c is None else nu_c
        want_eta_dot, want_nu_dot = ref.xdot(eta, nu, tau, nu_c_v)
        got_eta_dot = np.asarray(o["eta_dot"], dtype=float)
        got_nu_dot = np.asarray(o["nu_dot"], dtype=float)
        e_eta = fr.rel_err(got_eta_dot, want_eta_dot, floor=1e-6)
        e_nu = fr.rel_err(got_nu_dot, want_nu_dot, floor=1e-6)
        worst = max(worst, (max(e_eta, e_nu), i), key=lambda t: t[0])
        checks.check(e_eta <= XDOT_RTOL and e_nu <= XDOT_RTOL,
                     f"{label}: state {i} differs (rel err eta_dot {e_eta:.2e}, nu_dot {e_nu:.2e})\n"
                     f"  input   {lines[i]}\n"
                     f"  rovctl  eta_dot {got_eta_dot.tolist()}\n          nu_dot  {got_nu_dot.tolist()}\n"
                     f"  numpy   eta_dot {want_eta_dot.tolist()}\n          nu_dot  {want_nu_dot.tolist()}")
    print(f"{label}: {len(states)} states, worst relative error {worst[0]:.2e} (state {worst[1]})")


def check_current_matters(checks, label, ref, states):
    """Guard against a vacuous pass: the current and its rate term change nu_dot by far more than the
    tolerance in the sampled states (so a model that ignored them would fail above)."""
    biggest_current, biggest_rate = 0.0, 0.0
    for eta, nu, tau, nu_c in states:
        if nu_c is None:
            continue
        with_c = ref.nu_dot(eta, nu, tau, nu_c)
        without = ref.nu_dot(eta, nu, tau, np.zeros(6))
        rate_term = np.linalg.solve(ref.M, ref.m_a @ fr.nu_c_dot(nu_c, nu))
        biggest_current = max(biggest_current, fr.rel_err(with_c, without, floor=1e-6))
        biggest_rate = max(biggest_rate, float(np.max(np.abs(rate_term))) / max(np.max(np.abs(with_c)), 1e-6))
    checks.check(biggest_current > 1e3 * XDOT_RTOL and biggest_rate > 1e3 * XDOT_RTOL,
                 f"{label}: the sampled currents barely change nu_dot ({biggest_current:.2e}, "
                 f"rate term {biggest_rate:.2e}): the test would not see a wrong current model")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rovctl", default=os.path.join(fr.REPO, "target", "release", "rovctl"))
    ap.add_argument("--states", type=int, default=400)
    ap.add_argument("--seed", type=int, default=20110401)
    args = ap.parse_args()
    if not os.access(args.rovctl, os.X_OK):
        print(f"test_model_crosscheck.py: no rovctl binary at {args.rovctl}", file=sys.stderr)
        return 2
    if not fr.subcommand_available(args.rovctl, ["model", "xdot"]):
        print("SKIP: rovctl model xdot not available in this build")
        return 0
    checks = fr.Checks("model_crosscheck")
    try:  # the reference's own consistency first (eq. 4.5 vs 4.6, Newton-Euler vs m2c, the current's rate)
        fr._self_test()
        checks.check(True, "")
    except AssertionError as e:
        checks.check(False, f"fossen_reference self-test: {e}")
    rng = np.random.default_rng(args.seed)
    states = random_states(rng, args.states)

    default_params = None
    for name in VEHICLES:
        path = os.path.join(fr.CONFIG, name)
        label = name
        vehicle_args = ["--vehicle", path]
        try:
            p = fr.rovctl_json(args.rovctl, ["model", "params", "--json"] + vehicle_args)
        except RuntimeError as e:
            checks.check(False, f"{label}: {e}")
            continue
        toml_ref, _ = fr.vehicle_from_toml(path)
        check_params(checks, label, p, toml_ref)
        # The reference evaluates the parameters rovctl reports, so a parameter error shows above and
        # a dynamics error here, each on its own.
        ref = fr.Vehicle.from_params_json(p)
        check_xdot(checks, label, args.rovctl, vehicle_args, ref, states)
        check_current_matters(checks, label, ref, states)
        if name == VEHICLES[0]:
            default_params = p

    try:
        p0 = fr.rovctl_json(args.rovctl, ["model", "params", "--json"])
        same = default_params is not None and all(
            np.array_equal(np.asarray(p0[k], dtype=float), np.asarray(default_params[k], dtype=float))
            for k in ["m_rb", "m_a", "d_lin", "d_quad", "weight_n", "buoyancy_n", "r_g", "r_b"])
        checks.check(same, "the embedded default vehicle differs from config/bluerov2-heavy.toml")
    except (RuntimeError, KeyError) as e:
        checks.check(False, f"default vehicle: {e}")
    return checks.close()


if __name__ == "__main__":
    sys.exit(main())
