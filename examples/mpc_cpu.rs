// CPU-time (schedstat) measurement of Mpc::step in the bench loop; dev only.
use nalgebra::{Vector3, Vector6};
use rovctl::actuation::*;
use rovctl::control::mpc::*;
use rovctl::control::RefPoint;
use rovctl::model::*;
fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}
fn main() {
    let params = rovctl::config::vehicle::load(None).unwrap();
    let v = Vehicle::new(params).unwrap();
    let act = rovctl::config::actuation::load(None).unwrap();
    let b = thruster_matrix(&act.geometry);
    let limits = act.curves.limits(16.0);
    let args: Vec<String> = std::env::args().collect();
    let mut s =
        rovctl::config::mpc::load(args.get(1).map(|p| std::path::Path::new(p.as_str()))).unwrap();
    let cycles: usize = args.get(2).and_then(|c| c.parse().ok()).unwrap_or(400);
    for h in [10usize, 20, 40] {
        s.horizon = h;
        let n = h;
        let mut mpc = Mpc::new(&v, &b, s.clone()).unwrap();
        let mut x = State::zeros();
        x[6] = 2.0;
        x[8] = 1.0;
        let mut r = vec![RefPoint::default(); n + 1];
        let mut u = Vector8::zeros();
        let mut t = 0.0;
        let mut cpu = vec![];
        let mut wall = vec![];
        let mut its = vec![];
        let mut solve = vec![];
        for _c in 0..cycles {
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
            let c0 = cpu_ns();
            let w0 = std::time::Instant::now();
            let o = mpc.step(&xh, &r, &limits, &u);
            wall.push(w0.elapsed().as_secs_f64() * 1e3);
            cpu.push((cpu_ns() - c0) as f64 * 1e-6);
            its.push(o.report.iterations as f64);
            solve.push(o.report.solve_time_s * 1e3);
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
        let med = |v: &mut Vec<f64>| {
            v.sort_by(|a, b| a.total_cmp(b));
            v[v.len() / 2]
        };
        let p99 = |v: &mut Vec<f64>| {
            v.sort_by(|a, b| a.total_cmp(b));
            v[(v.len() * 99) / 100]
        };
        println!("kkt {:?}", mpc.kkt_nnz());
        println!("N={h} cpu med {:.3} p99 {:.3} | wall med {:.3} p99 {:.3} | its med {} | solve med {:.3} | {:?}", med(&mut cpu), p99(&mut cpu), med(&mut wall), p99(&mut wall), med(&mut its), med(&mut solve), mpc.stats());
    }
}
