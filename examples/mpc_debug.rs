use nalgebra::Vector6;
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
    println!("limits {:?}", limits);
    let mut s =
        rovctl::config::mpc::load(std::env::args().nth(2).as_deref().map(std::path::Path::new))
            .unwrap();
    if let Some(h) = std::env::args().nth(1) {
        s.horizon = h.parse().unwrap();
    }
    let n = s.horizon;
    let mut mpc = Mpc::new(&v, &b, s).unwrap();
    println!(
        "dare iters {} radius {} size {:?}",
        mpc.dare().iterations,
        mpc.dare().closed_loop_radius,
        mpc.qp_size()
    );
    let mut x = State::zeros();
    let mut r = vec![RefPoint::default(); n + 1];
    for p in r.iter_mut() {
        let g: Vec<f64> = std::env::var("G")
            .unwrap_or("6,3,2,-2.5".into())
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        p.eta = Vector6::new(g[0], g[1], g[2], 0.0, 0.0, g[3]);
    }
    let mut maxang: f64 = 0.0;
    let mut u = Vector8::zeros();
    for c in 0..200 {
        let o = mpc.step(&x, &r, &limits, &u);
        if c % 10 == 0 {
            println!(
                "   roll {:.3} pitch {:.3} yaw {:.3} nu {:.2?} u {:.1?}",
                x[9],
                x[10],
                x[11],
                x.fixed_rows::<6>(0).as_slice(),
                u.as_slice()
            );
        }
        if c < 3 || c % 20 == 0 {
            println!(
                "{c} {:?} it={} t={:.3}ms x={:.3} z={:.3} st={:?}",
                o.report.status,
                o.report.iterations,
                o.report.solve_time_s * 1e3,
                x[6],
                x[8],
                match o.command {
                    MpcCommand::Fresh(_) => "fresh".to_string(),
                    MpcCommand::Shifted { age, reason, .. } => format!("shift {age} {reason:?}"),
                    MpcCommand::Fallback(r) => format!("fb {r:?}"),
                }
            );
        }
        if let Some(out) = o.output() {
            u = out.forces_n.unwrap_or_else(|| {
                let bb = b * b.transpose();
                (b.transpose() * bb.try_inverse().unwrap() * out.tau)
                    .map(|v| v.clamp(limits.max_reverse_n, limits.max_forward_n))
            });
            if c < 5 {
                println!("tau {:.2?}", out.tau.as_slice());
            }
        }
        let tau = b * u;
        x = v.step(&x, &tau, &Environment::default(), 0.05, Integrator::Rk4);
        maxang = maxang.max(x[9].abs()).max(x[10].abs());
    }
    println!("{:?} max roll/pitch {:.3}", mpc.stats(), maxang);
    println!("bounds {:.2?}", mpc.input_bounds());
}
