// closed loop at one horizon, for perf stat; dev only
use nalgebra::{Vector3, Vector6};
use rovctl::actuation::*;
use rovctl::control::mpc::*;
use rovctl::control::RefPoint;
use rovctl::model::*;
fn main() {
    let params = rovctl::config::vehicle::load(None).unwrap();
    let v = Vehicle::new(params).unwrap();
    let act = rovctl::config::actuation::load(None).unwrap();
    let b = thruster_matrix(&act.geometry);
    let limits = act.curves.limits(16.0);
    let args: Vec<String> = std::env::args().collect();
    let s =
        rovctl::config::mpc::load(args.get(1).map(|p| std::path::Path::new(p.as_str()))).unwrap();
    let cycles: usize = args.get(2).and_then(|c| c.parse().ok()).unwrap_or(400);
    let n = s.horizon;
    let mut mpc = Mpc::new(&v, &b, s.clone()).unwrap();
    let mut x = State::zeros();
    x[6] = 2.0;
    x[8] = 1.0;
    let mut r = vec![RefPoint::default(); n + 1];
    let mut u = Vector8::zeros();
    let mut t = 0.0;
    let mut its = 0u64;
    let mut err = 0.0;
    for c in 0..cycles {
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
        let mut xh = x;
        xh[11] = wrap_pi(xh[11]);
        if c > cycles / 2 {
            err += ((x[6] - r[0].eta[0]).powi(2)
                + (x[7] - r[0].eta[1]).powi(2)
                + (x[8] - r[0].eta[2]).powi(2))
            .sqrt();
        }
        let o = mpc.step(&xh, &r, &limits, &u);
        if std::env::var("V").is_ok() && c % 40 == 0 {
            eprintln!(
                "{c} ex {:.3} ey {:.3} ez {:.3} epsi {:.3} d {:.2?} st {:?}",
                x[6] - r[0].eta[0],
                x[7] - r[0].eta[1],
                x[8] - r[0].eta[2],
                wrap_pi(x[11] - r[0].eta[5]),
                mpc.disturbance_estimate().as_slice(),
                o.report.status
            );
        }
        its += o.report.iterations as u64;
        if let Some(out) = o.output() {
            u = out.forces_n.unwrap_or_else(|| {
                let bb = b * b.transpose();
                (b.transpose() * bb.try_inverse().unwrap() * out.tau)
                    .map(|v| v.clamp(limits.max_reverse_n, limits.max_forward_n))
            });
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
    eprintln!(
        "N={n} mean its {:.2} mean pos err (2nd half) {:.4} kkt {:?} {:?}",
        its as f64 / cycles as f64,
        err / (cycles / 2) as f64,
        mpc.kkt_nnz(),
        mpc.stats()
    );
}
