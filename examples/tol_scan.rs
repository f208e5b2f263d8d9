// For each tolerance: closed loop (circle with current), every 10th cycle compare u0 with a tight re-solve.
use clarabel::solver::*;
use nalgebra::{Vector3, Vector6};
use rovctl::actuation::*;
use rovctl::control::mpc::*;
use rovctl::control::RefPoint;
use rovctl::model::*;
use std::fs::File;
fn main() {
    let v = Vehicle::new(rovctl::config::vehicle::load(None).unwrap()).unwrap();
    let act = rovctl::config::actuation::load(None).unwrap();
    let b = thruster_matrix(&act.geometry);
    let limits = act.curves.limits(16.0);
    let tols: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    for tol in tols {
        let mut s = rovctl::config::mpc::load(None).unwrap();
        s.time_budget_s = 1.0;
        s.solver.tol_gap_abs = tol;
        s.solver.tol_gap_rel = tol;
        s.solver.tol_feas = tol.min(1e-5);
        let n = s.horizon;
        let mut mpc = Mpc::new(&v, &b, s).unwrap();
        let mut x = State::zeros();
        x[6] = 2.0;
        x[8] = 1.0;
        let mut r = vec![RefPoint::default(); n + 1];
        let mut u = Vector8::zeros();
        let mut t = 0.0;
        let mut its = 0;
        let mut worst: f64 = 0.0;
        let mut sum = 0.0;
        let mut cnt = 0;
        for c in 0..300 {
            let om = 0.4 / 3.0;
            for (k, p) in r.iter_mut().enumerate() {
                let a = om * (t + k as f64 * 0.05);
                p.eta = Vector6::new(
                    3.0 * a.cos(),
                    3.0 * a.sin(),
                    2.0 + 0.5 * (2.0 * a).sin(),
                    0.0,
                    0.0,
                    wrap_pi(a + 1.5707963),
                );
                p.nu = Vector6::new(0.4, 0.0, 0.5 * 2.0 * om * (2.0 * a).cos(), 0.0, 0.0, om);
            }
            let o = mpc.step(&x, &r, &limits, &u);
            its += o.report.iterations;
            if c % 10 == 0 {
                mpc.save_qp_json(std::path::Path::new("/tmp/scan.json"))
                    .unwrap();
                let mut f = File::open("/tmp/scan.json").unwrap();
                let mut st = DefaultSolver::<f64>::load_from_file(&mut f, None).unwrap();
                let mut se = st.settings().clone();
                se.tol_gap_abs = 1e-10;
                se.tol_gap_rel = 1e-10;
                se.tol_feas = 1e-10;
                se.max_iter = 200;
                st.update_settings(se).unwrap();
                st.solve();
                let z = mpc.qp_view().x;
                let e = (0..8)
                    .map(|i| (z[i] - st.solution.x[i]).abs())
                    .fold(0.0, f64::max);
                worst = worst.max(e);
                sum += e;
                cnt += 1;
            }
            if let Some(out) = o.output() {
                u = out.forces_n.unwrap();
            }
            let tau = b * u;
            for _ in 0..5 {
                let env = Environment {
                    nu_c: current_body(&eta(&x), &Vector3::new(0.2, 0.0, 0.0)),
                    tau_ext: Vector6::zeros(),
                };
                x = v.step(&x, &tau, &env, 0.01, Integrator::Rk4);
            }
            t += 0.05;
        }
        println!(
            "tol {tol:e}: mean its {:.2}, u0 error mean {:.4} N worst {:.4} N",
            its as f64 / 300.0,
            sum / cnt as f64,
            worst
        );
    }
}
