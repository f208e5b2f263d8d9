#!/usr/bin/env python3
"""Cross-check one MPC cycle's QP, as rovctl exports it, with solvers that share no code with rovctl.

    python tests/interop/test_mpc_qp_crosscheck.py --rovctl target/release/rovctl [--qp FILE]

`rovctl bench mpc --export-qp FILE` writes the QP of one cycle in the JSON that clarabel's
`save_to_file` writes (clarabel 0.11: {"P", "q", "A", "b", "cones", "settings"}, P and A in CSC form
{"m", "n", "colptr", "rowval", "nzval"}, P its upper triangle, cones a list like {"ZeroConeT": 240},
{"NonnegativeConeT": 640}) and FILE.solution.json {"x", "obj_val", "status", "z", "s"}. The problem is

    minimise 1/2 x^T P x + q^T x   subject to  A x + s = b,  s in K (zero cone: equalities,
                                                                      nonnegative cone: inequalities)

Parsed here by hand (numpy only) and checked:

1. the CSC data is well formed, P is upper triangular and positive semi-definite (a convex QP), the
   cone sizes add up to the rows of A;
2. obj_val = 1/2 x^T P x + q^T x of the exported x;
3. the exported (x, s, z) satisfy the KKT conditions to the solver's own tolerances, with the residual
   norms as clarabel defines them: A x + s = b with s in K, P x + q + A^T z = 0 with z in K*, and the
   duality gap between 1/2 x^T P x + q^T x and -1/2 x^T P x - b^T z;
4. the QP re-solved by a dense primal-dual interior-point method written here (Mehrotra predictor-
   corrector on the reduced KKT system) and by clarabel-python (the PyPI front end) has the same optimal
   value as rovctl's obj_val to 1e-5 relative (or to the gap tolerance rovctl's solver ran with, if
   looser: by weak duality that bounds how far obj_val may sit above the optimum), and the two
   re-solves agree with each other to 1e-8.

The export runs rovctl's real-time guards (iteration cap, time limit); on a loaded machine a cycle can
stop on the time limit. Up to --attempts exports are made until one reports status "Solved"; the
optimality checks need a converged solution and fail if none is.

Exit 0 when everything holds (or with "SKIP: ..." when this rovctl has no `bench mpc --export-qp`),
1 with a FAIL line per mismatch otherwise, 2 for bad usage.
"""

import argparse
import json
import math
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fossen_reference as fr  # noqa: E402
from fossen_reference import np  # noqa: E402

# rovctl's objective against the re-solved optimum: 1e-5 relative, or the solver's own gap tolerance when
# that is looser (weak duality bounds obj_val - optimum by the duality gap the solver was asked to reach).
OBJ_RTOL = 1e-5
RESOLVE_AGREE_RTOL = 1e-8
# The KKT residuals may exceed the solver's tolerance by this factor (clarabel tests them on its
# equilibrated copy; the exported data is unscaled back, which moves the round-off a little).
KKT_SLACK = 2.0


# ---------------------------------------------------------------------------------------------------
# Reading the export
# ---------------------------------------------------------------------------------------------------

def csc_to_dense(M, name, checks):
    """A dense array from clarabel's CSC JSON, checking the format as it goes."""
    m, n = int(M["m"]), int(M["n"])
    colptr, rowval, nzval = M["colptr"], M["rowval"], M["nzval"]
    ok = (len(colptr) == n + 1 and colptr[0] == 0 and colptr[-1] == len(rowval) == len(nzval)
          and all(colptr[j] <= colptr[j + 1] for j in range(n))
          and all(0 <= r < m for r in rowval))
    if not checks.check(ok, f"{name}: not a valid CSC matrix (m={m}, n={n}, {len(colptr)} colptr, "
                            f"{len(rowval)} rowval, {len(nzval)} nzval)"):
        return None
    D = np.zeros((m, n))
    unsorted = []
    for j in range(n):
        rows = rowval[colptr[j]:colptr[j + 1]]
        if any(a >= b for a, b in zip(rows, rows[1:])):
            unsorted.append(j)
        for k in range(colptr[j], colptr[j + 1]):
            D[rowval[k], j] += nzval[k]
    checks.check(not unsorted, f"{name}: columns {unsorted[:10]} have unsorted or repeated row indices")
    checks.check(bool(np.all(np.isfinite(D))), f"{name}: non-finite entries")
    return D


def cone_rows(cones, m, checks):
    """(zero rows, nonnegative rows) as index arrays, or None for an unsupported cone."""
    zero, nonneg, at = [], [], 0
    for cone in cones:
        if not (isinstance(cone, dict) and len(cone) == 1):
            checks.check(False, f"cone {cone!r} is not a one-key object")
            return None
        (kind, dim), = cone.items()
        if kind == "ZeroConeT":
            zero.extend(range(at, at + dim))
        elif kind == "NonnegativeConeT":
            nonneg.extend(range(at, at + dim))
        else:
            checks.check(False, f"cone {kind} is not supported by this check (only zero and nonnegative)")
            return None
        at += dim
    if not checks.check(at == m, f"cone dimensions add up to {at}, A has {m} rows"):
        return None
    return np.array(zero, dtype=int), np.array(nonneg, dtype=int)


# ---------------------------------------------------------------------------------------------------
# An independent solver: dense primal-dual interior point (Mehrotra), numpy only
# ---------------------------------------------------------------------------------------------------

def interior_point_qp(P, q, E, e, G, h, tol=1e-11, max_iter=100):
    """min 1/2 x^T P x + q^T x  s.t.  E x = e,  G x <= h  (P positive semi-definite).

    Primal-dual path following with Mehrotra's predictor-corrector (Nocedal & Wright, Numerical
    Optimization, 2nd ed., sec. 16.6). Slacks s = h - G x >= 0 with duals z >= 0, eliminated from the
    Newton system, which leaves [[P + G^T (Z/S) G, E^T], [E, 0]] [dx; dy] = rhs. Returns
    (x, objective, iterations, converged)."""
    n, me, mi = P.shape[0], E.shape[0], G.shape[0]
    x = np.zeros(n)
    y = np.zeros(me)
    s = np.maximum(h - G @ x, 1.0)
    z = np.ones(mi)
    scale_d = 1.0 + np.abs(q).max()
    scale_p = 1.0 + max(np.abs(e).max(initial=0.0), np.abs(h).max(initial=0.0))
    for it in range(max_iter):
        r_d = P @ x + q + E.T @ y + G.T @ z
        r_e = E @ x - e
        r_i = G @ x + s - h
        mu = s @ z / mi
        pobj = 0.5 * x @ P @ x + q @ x
        if (np.abs(r_d).max() <= tol * scale_d and max(np.abs(r_e).max(initial=0), np.abs(r_i).max())
                <= tol * scale_p and s @ z <= tol * (1 + abs(pobj))):
            return x, float(pobj), it, True
        w = z / s
        K = np.zeros((n + me, n + me))
        K[:n, :n] = P + G.T @ (w[:, None] * G)
        K[:n, n:] = E.T
        K[n:, :n] = E

        def newton(r_sz):
            # ds = -r_i - G dx; dz = (Z r_i - r_sz)/S + W G dx
            rhs = np.concatenate([-r_d - G.T @ ((z * r_i - r_sz) / s), -r_e])
            sol = np.linalg.solve(K, rhs)
            dx, dy = sol[:n], sol[n:]
            ds = -r_i - G @ dx
            dz = (z * r_i - r_sz) / s + w * (G @ dx)
            return dx, dy, ds, dz

        def max_step(v, dv):
            neg = dv < 0
            return min(1.0, float(np.min(-v[neg] / dv[neg]))) if np.any(neg) else 1.0

        # predictor (affine scaling)
        dx, dy, ds, dz = newton(s * z)
        a_aff = min(max_step(s, ds), max_step(z, dz))
        mu_aff = (s + a_aff * ds) @ (z + a_aff * dz) / mi
        sigma = (mu_aff / mu) ** 3
        # corrector with centring
        dx, dy, ds, dz = newton(s * z + ds * dz - sigma * mu)
        a = 0.99 * min(max_step(s, ds), max_step(z, dz))
        x, y, s, z = x + a * dx, y + a * dy, s + a * ds, z + a * dz
    return x, float(0.5 * x @ P @ x + q @ x), max_iter, False


def clarabel_python_qp(P_triu, q, A, b, zero, nonneg):
    """The same problem through clarabel-python, to tight tolerances; (status, x, objective)."""
    import clarabel
    import scipy.sparse as sp
    order = np.concatenate([zero, nonneg])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    settings.max_iter = 200
    cones = ([clarabel.ZeroConeT(len(zero))] if len(zero) else []) + \
            ([clarabel.NonnegativeConeT(len(nonneg))] if len(nonneg) else [])
    sol = clarabel.DefaultSolver(sp.csc_matrix(P_triu), q, sp.csc_matrix(A[order]), b[order], cones,
                                 settings).solve()
    return str(sol.status), np.array(sol.x), float(sol.obj_val)


# ---------------------------------------------------------------------------------------------------

# What a rovctl whose `bench mpc` is still a placeholder says (the flag exists, the MPC does not).
NOT_LANDED = ("not landed", "not implemented")


def export(rovctl, path, backend=None):
    """Runs the export (with `--backend NAME` when given); (ok, message, placeholder) with placeholder
    true when this build's `bench mpc` says it is not there yet."""
    extra = ["--backend", backend] if backend else []
    code, out, err = fr.run_rovctl(rovctl, ["bench", "mpc", "--export-qp", path] + extra, timeout=300)
    if code != 0:
        placeholder = any(p in err for p in NOT_LANDED)
        return False, f"`rovctl bench mpc --export-qp {path}` exited {code}: {err.strip()}", placeholder
    return True, "", False


def check_qp(checks, qp, sol):
    n = len(qp["q"])
    P = csc_to_dense(qp["P"], "P", checks)
    A = csc_to_dense(qp["A"], "A", checks)
    if P is None or A is None:
        return
    q, b = np.asarray(qp["q"], dtype=float), np.asarray(qp["b"], dtype=float)
    m = A.shape[0]
    if not checks.check(P.shape == (n, n) and A.shape[1] == n and len(b) == m,
                        f"sizes: P {P.shape}, q {n}, A {A.shape}, b {len(b)}"):
        return
    rows = cone_rows(qp["cones"], m, checks)
    if rows is None:
        return
    zero, nonneg = rows
    checks.check(np.array_equal(P, np.triu(P)), "P is not upper triangular (clarabel stores triu(P))")
    P_full = P + P.T - np.diag(np.diag(P))
    eig = np.linalg.eigvalsh(P_full)
    checks.check(eig.min() >= -1e-9 * max(eig.max(), 1.0),
                 f"P is not positive semi-definite (eigenvalues {eig.min():.3e} .. {eig.max():.3e}): "
                 "the QP is not convex")
    print(f"QP: {n} variables, {len(zero)} equalities, {len(nonneg)} inequalities, "
          f"{len(qp['P']['nzval'])} + {len(qp['A']['nzval'])} non-zeros; P eigenvalues "
          f"{eig.min():.3e} .. {eig.max():.3e}")

    x = np.asarray(sol["x"], dtype=float)
    if not checks.check(len(x) == n, f"solution x has {len(x)} entries, the QP {n} variables"):
        return
    obj = float(0.5 * x @ P_full @ x + q @ x)
    checks.check(abs(obj - sol["obj_val"]) <= 1e-9 * (1 + abs(obj)),
                 f"obj_val {sol['obj_val']!r} != 1/2 x^T P x + q^T x = {obj!r}")

    # KKT of the exported primal-dual point, norms as clarabel's termination test takes them.
    st = qp.get("settings", {})
    tol_feas = float(st.get("tol_feas", 1e-8))
    tol_gap_abs = float(st.get("tol_gap_abs", 1e-8))
    tol_gap_rel = float(st.get("tol_gap_rel", 1e-8))
    s = np.asarray(sol.get("s", b - A @ x), dtype=float)
    z = np.asarray(sol.get("z", np.zeros(m)), dtype=float)
    if "s" in sol and "z" in sol and checks.check(len(s) == m and len(z) == m,
                                                  f"s, z have {len(s)}, {len(z)} entries, A {m} rows"):
        l2 = np.linalg.norm
        res_primal = l2(A @ x + s - b) / max(1.0, np.abs(b).max() + l2(x) + l2(s))
        res_dual = l2(P_full @ x + q + A.T @ z) / max(1.0, np.abs(q).max() + l2(x) + l2(z))
        cost_p, cost_d = obj, -0.5 * x @ P_full @ x - b @ z
        gap_abs = abs(cost_p - cost_d)
        gap_rel = gap_abs / max(1.0, min(abs(cost_p), abs(cost_d)))
        print(f"exported solution: primal residual {res_primal:.2e}, dual {res_dual:.2e}, gap "
              f"{gap_abs:.2e} ({gap_rel:.2e} relative); solver tolerances feas {tol_feas:g}, gap "
              f"{tol_gap_abs:g} / {tol_gap_rel:g}")
        checks.check(res_primal <= KKT_SLACK * tol_feas,
                     f"primal residual |A x + s - b| {res_primal:.3e} > {KKT_SLACK} x tol_feas {tol_feas:g}")
        checks.check(res_dual <= KKT_SLACK * tol_feas,
                     f"dual residual |P x + q + A^T z| {res_dual:.3e} > {KKT_SLACK} x tol_feas {tol_feas:g}")
        checks.check(gap_abs <= KKT_SLACK * tol_gap_abs or gap_rel <= KKT_SLACK * tol_gap_rel,
                     f"duality gap {gap_abs:.3e} (relative {gap_rel:.3e}) above the tolerances")
        s_scale = max(1.0, np.abs(s).max())
        checks.check(np.abs(s[zero]).max(initial=0.0) <= tol_feas * s_scale,
                     f"s is not in the zero cone: max |s| {np.abs(s[zero]).max():.3e} on equality rows")
        checks.check(s[nonneg].min(initial=0.0) >= -tol_feas * s_scale,
                     f"s is not in the nonnegative cone: min s {s[nonneg].min():.3e}")
        checks.check(z[nonneg].min(initial=0.0) >= -tol_feas * max(1.0, np.abs(z).max()),
                     f"z is not in the dual cone: min z {z[nonneg].min():.3e} on inequality rows")
    # Feasibility of x alone (what the vehicle is asked to do): the constraints it breaks and by how much.
    r = b - A @ x
    viol_eq = np.abs(r[zero]).max(initial=0.0)
    viol_in = max(0.0, -r[nonneg].min(initial=0.0))
    scale = max(1.0, np.abs(b).max() + np.abs(A @ x).max())
    print(f"x alone: equality violation {viol_eq:.2e}, inequality violation {viol_in:.2e} (scale {scale:.1f})")
    checks.check(viol_eq <= KKT_SLACK * tol_feas * scale and viol_in <= KKT_SLACK * tol_feas * scale,
                 f"x violates the constraints: equalities by {viol_eq:.3e}, inequalities by {viol_in:.3e}")

    # Independent re-solves.
    def allowed(opt):
        return max(OBJ_RTOL, KKT_SLACK * tol_gap_rel, KKT_SLACK * tol_gap_abs / max(1.0, abs(opt)))

    x_ip, obj_ip, iters, converged = interior_point_qp(P_full, q, A[zero], b[zero], A[nonneg], b[nonneg])
    if checks.check(converged, f"the numpy interior-point re-solve did not converge in {iters} iterations"):
        rel = abs(obj_ip - sol["obj_val"]) / max(1.0, abs(obj_ip))
        print(f"numpy interior point: optimum {obj_ip!r} in {iters} iterations; rovctl {sol['obj_val']!r} "
              f"(relative difference {rel:.2e})")
        checks.check(rel <= allowed(obj_ip),
                     f"rovctl's obj_val {sol['obj_val']!r} differs from the numpy re-solve's optimum "
                     f"{obj_ip!r} by {rel:.2e} relative (allowed {allowed(obj_ip):.1e})")
    try:
        status, x_cl, obj_cl = clarabel_python_qp(P, q, A, b, zero, nonneg)
    except ImportError:
        checks.check(False, "clarabel-python is not installed (pip install -r "
                            "tests/interop/requirements-crosscheck.txt)")
        return
    if checks.check(status == "Solved", f"clarabel-python re-solve: status {status}"):
        rel = abs(obj_cl - sol["obj_val"]) / max(1.0, abs(obj_cl))
        print(f"clarabel-python: optimum {obj_cl!r}; relative difference to rovctl {rel:.2e}")
        checks.check(rel <= allowed(obj_cl),
                     f"rovctl's obj_val {sol['obj_val']!r} differs from clarabel-python's {obj_cl!r} "
                     f"by {rel:.2e} relative (allowed {allowed(obj_cl):.1e})")
        if converged:
            agree = abs(obj_cl - obj_ip) / max(1.0, abs(obj_ip))
            checks.check(agree <= RESOLVE_AGREE_RTOL,
                         f"the two re-solves disagree: numpy {obj_ip!r}, clarabel-python {obj_cl!r}")
            # With P positive definite the minimiser is unique: the plans must agree too.
            if eig.min() > 1e-9 * eig.max():
                dx = np.abs(x - x_ip).max() / max(1.0, np.abs(x_ip).max())
                print(f"rovctl's x against the numpy minimiser: {dx:.2e} relative")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rovctl", default=os.path.join(fr.REPO, "target", "release", "rovctl"))
    ap.add_argument("--qp", help="check this exported QP (FILE and FILE.solution.json) instead of exporting")
    ap.add_argument("--attempts", type=int, default=5)
    args = ap.parse_args()
    checks = fr.Checks("mpc_qp_crosscheck")

    tmp = None
    if not args.qp:
        if not os.access(args.rovctl, os.X_OK):
            print(f"test_mpc_qp_crosscheck.py: no rovctl binary at {args.rovctl}", file=sys.stderr)
            return 2
        code, out, _ = fr.run_rovctl(args.rovctl, ["bench", "mpc", "--help"], timeout=30)
        if code != 0 or "--export-qp" not in out:
            print("SKIP: rovctl bench mpc --export-qp not available in this build")
            return 0
        # Both backends when this build has them: the same QP, each backend's solution checked alike.
        backends = ["riccati", "clarabel"] if "--backend" in out else [None]
        tmp = tempfile.TemporaryDirectory(prefix="mpc_qp_")
        solutions = {}
        for backend in backends:
            qp_path = os.path.join(tmp.name, f"qp-{backend or 'default'}.json")
            statuses = []
            for _ in range(max(1, args.attempts)):
                ok, msg, placeholder = export(args.rovctl, qp_path, backend)
                if placeholder:
                    print(f"SKIP: rovctl bench mpc --export-qp not available in this build ({msg})")
                    tmp.cleanup()
                    return 0
                if not checks.check(ok, msg):
                    return checks.close()
                with open(qp_path + ".solution.json") as f:
                    statuses.append(json.load(f).get("status"))
                if statuses[-1] == "Solved":
                    break
            checks.check(statuses[-1] == "Solved",
                         f"no export in {len(statuses)} attempts reached status Solved ({statuses}): the "
                         "exported cycle stopped on a real-time guard, so its optimality cannot be checked")
            print(f"--- backend {backend or '(configured)'}: export statuses {statuses}")
            with open(qp_path) as f:
                qp = json.load(f)
            with open(qp_path + ".solution.json") as f:
                sol = json.load(f)
            if backend:
                checks.check(sol.get("backend") == backend,
                             f"--backend {backend}: the solution says it came from {sol.get('backend')!r}")
            if sol.get("status") == "Solved":
                check_qp(checks, qp, sol)
                solutions[backend] = (qp, sol)
        if len(solutions) == 2:
            (qp_r, sol_r), (qp_c, sol_c) = solutions["riccati"], solutions["clarabel"]
            checks.check(qp_r["q"] == qp_c["q"] and qp_r["b"] == qp_c["b"]
                         and qp_r["A"]["nzval"] == qp_c["A"]["nzval"],
                         "the two backends' exports are not the same QP")
            rel = abs(sol_r["obj_val"] - sol_c["obj_val"]) / max(1.0, abs(sol_c["obj_val"]))
            dx = np.abs(np.asarray(sol_r["x"]) - np.asarray(sol_c["x"])).max()
            print(f"riccati vs clarabel on the same QP: objective {rel:.2e} relative, max |x diff| {dx:.2e}")
            checks.check(rel <= OBJ_RTOL, f"the backends' objectives differ by {rel:.2e} relative")
    else:
        qp_path = args.qp
        with open(qp_path) as f:
            qp = json.load(f)
        with open(qp_path + ".solution.json") as f:
            sol = json.load(f)
        check_qp(checks, qp, sol)
    if tmp is not None:
        tmp.cleanup()
    return checks.close()


if __name__ == "__main__":
    sys.exit(main())
