use nalgebra::Vector6;
use rovctl::model::*;
fn main() {
    let v = Vehicle::new(rovctl::config::vehicle::load(None).unwrap()).unwrap();
    let mut x = State::zeros();
    x[0] = 0.3;
    let tau = Vector6::new(1.0, 0.0, 2.0, 0.0, 0.0, 0.1);
    let env = Environment::default();
    let w = std::time::Instant::now();
    let n = 200000;
    for _ in 0..n {
        x = v.step(&x, &tau, &env, 0.001, Integrator::Rk4);
    }
    let t1 = w.elapsed().as_secs_f64() / n as f64 * 1e6;
    let w = std::time::Instant::now();
    let mut acc = 0.0;
    for _ in 0..20000 {
        let (a, b) = v.discrete_jacobians(&x, &tau, &env, 0.05, Integrator::Rk4);
        acc += a[(0, 0)] + b[(0, 0)];
    }
    let t2 = w.elapsed().as_secs_f64() / 20000.0 * 1e6;
    println!(
        "rk4 step {t1:.3} us, rk4 jacobians {t2:.3} us {}",
        x[0] + acc
    );
}
