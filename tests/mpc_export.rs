//! The exported QP (`bench::mpc::export_qp`): clarabel's JSON loads back and re-solves to the same
//! optimum, and the project's solution, from either backend, satisfies the KKT conditions of the
//! exported data, computed here from the JSON alone.

use std::fs::File;

use clarabel::solver::{DefaultSolver, IPSolver, SolverJSONReadWrite, SolverStatus};
use rovctl::bench::mpc::{export_qp, solution_path};
use rovctl::control::mpc::Backend;
use serde_json::Value;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn ints(v: &Value) -> Vec<usize> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("integer") as usize)
        .collect()
}

struct Csc {
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    nzval: Vec<f64>,
}

fn csc(v: &Value) -> Csc {
    Csc {
        colptr: ints(&v["colptr"]),
        rowval: ints(&v["rowval"]),
        nzval: floats(&v["nzval"]),
    }
}

impl Csc {
    fn mul_add(&self, x: &[f64], y: &mut [f64], transpose: bool) {
        for c in 0..self.colptr.len() - 1 {
            for idx in self.colptr[c]..self.colptr[c + 1] {
                let r = self.rowval[idx];
                if transpose {
                    y[c] += self.nzval[idx] * x[r];
                } else {
                    y[r] += self.nzval[idx] * x[c];
                }
            }
        }
    }
}

fn amax(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |m, x| m.max(x.abs()))
}

#[test]
fn exported_qp_reloads_resolves_and_satisfies_kkt() {
    for backend in [Backend::Riccati, Backend::Clarabel] {
        check_export(backend);
    }
}

fn check_export(backend: Backend) {
    let dir = std::env::temp_dir().join(format!(
        "rovctl-mpc-export-{}-{}",
        std::process::id(),
        backend.as_str()
    ));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let path = dir.join("qp.json");
    export_qp(&path, Some(backend)).expect("export");
    let sol: Value =
        serde_json::from_str(&std::fs::read_to_string(solution_path(&path)).expect("solution"))
            .expect("solution json");
    assert_eq!(sol["status"], "Solved");
    assert_eq!(sol["backend"], backend.as_str());
    let x = floats(&sol["x"]);
    let z = floats(&sol["z"]);
    let s = floats(&sol["s"]);
    let obj = sol["obj_val"].as_f64().expect("obj_val");

    // --- independent KKT check from the JSON text ---
    let qp: Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("qp")).expect("json");
    let p = csc(&qp["P"]);
    let a = csc(&qp["A"]);
    let q = floats(&qp["q"]);
    let b = floats(&qp["b"]);
    let n = q.len();
    let m = b.len();
    assert_eq!((x.len(), z.len(), s.len()), (n, m, m));
    let mut n_eq = 0;
    let mut n_nonneg = 0;
    for cone in qp["cones"].as_array().expect("cones") {
        if let Some(d) = cone.get("ZeroConeT") {
            assert_eq!(n_nonneg, 0, "equalities first");
            n_eq += d.as_u64().expect("dim") as usize;
        } else if let Some(d) = cone.get("NonnegativeConeT") {
            n_nonneg += d.as_u64().expect("dim") as usize;
        } else {
            panic!("unexpected cone {cone}");
        }
    }
    assert_eq!(n_eq + n_nonneg, m);
    // P is the upper triangle of a symmetric matrix
    let mut px = vec![0.0; n];
    p.mul_add(&x, &mut px, false);
    p.mul_add(&x, &mut px, true);
    for c in 0..n {
        for idx in p.colptr[c]..p.colptr[c + 1] {
            assert!(p.rowval[idx] <= c, "P must be upper triangular");
            if p.rowval[idx] == c {
                px[c] -= p.nzval[idx] * x[c];
            }
        }
    }
    let mut aty = vec![0.0; n];
    a.mul_add(&z, &mut aty, true);
    let mut ax = vec![0.0; m];
    a.mul_add(&x, &mut ax, false);
    let stat: Vec<f64> = (0..n).map(|i| px[i] + q[i] + aty[i]).collect();
    let prim: Vec<f64> = (0..m).map(|i| ax[i] + s[i] - b[i]).collect();
    let scale_d = 1.0 + amax(&q).max(amax(&px)).max(amax(&aty));
    let scale_p = 1.0 + amax(&b).max(amax(&ax));
    assert!(
        amax(&stat) / scale_d < 1e-5,
        "stationarity {:e}",
        amax(&stat) / scale_d
    );
    assert!(
        amax(&prim) / scale_p < 1e-5,
        "primal {:e}",
        amax(&prim) / scale_p
    );
    // Complementarity as the solvers promise it: both stop when the gap sᵀz is below tol_gap_abs or
    // tol_gap_rel × |objective| (1e-5 each, config/mpc.toml), not each product on its own.
    let mut gap = 0.0;
    for i in n_eq..m {
        assert!(s[i] >= 0.0 && z[i] >= 0.0, "cone");
        gap += s[i] * z[i];
    }
    assert!(
        gap <= 1e-5 * (1.0 + obj.abs()),
        "gap sᵀz {gap:e} for objective {obj} (scale_d {scale_d})"
    );
    // objective from the data
    let quad: f64 = 0.5 * x.iter().zip(&px).map(|(a, b)| a * b).sum::<f64>();
    let lin: f64 = q.iter().zip(&x).map(|(a, b)| a * b).sum();
    assert!(
        (quad + lin - obj).abs() <= 1e-9 * (1.0 + obj.abs()),
        "obj_val {obj} vs {}",
        quad + lin
    );

    // --- clarabel's own reader: load, re-solve tightly, same optimum ---
    let mut f = File::open(&path).expect("open");
    let mut solver = DefaultSolver::<f64>::load_from_file(&mut f, None).expect("load");
    let mut settings = solver.settings().clone();
    settings.tol_gap_abs = 1e-10;
    settings.tol_gap_rel = 1e-10;
    settings.tol_feas = 1e-10;
    settings.max_iter = 200;
    solver.update_settings(settings).expect("settings");
    solver.solve();
    assert_eq!(solver.solution.status, SolverStatus::Solved);
    let obj_star = solver.solution.obj_val;
    // the project's solve stopped at tol_gap 1e-5 (relative): its objective is that close
    assert!(
        (obj - obj_star).abs() <= 1e-5 * (1.0 + obj_star.abs()),
        "obj {obj} vs re-solved {obj_star}"
    );
    // and its first-stage thruster forces agree to 0.5 N: 1 % of the T200's range, and over one
    // 50 ms period on the ~30 kg of vehicle and added mass a speed change below 1 mm/s
    for (i, (ours, exact)) in x.iter().zip(&solver.solution.x).take(8).enumerate() {
        assert!((ours - exact).abs() < 0.5, "u0[{i}] {ours} vs {exact}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
