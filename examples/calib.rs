use nalgebra::Vector6;
use rovctl::model::*;
fn main() {
    let v = Vehicle::new(rovctl::config::vehicle::load(None).unwrap()).unwrap();
    let mut x = State::zeros();
    x[0] = 0.3;
    let tau = Vector6::new(1.0, 0.0, 2.0, 0.0, 0.0, 0.1);
    let env = Environment::default();
    let n = 2_000_000;
    for _ in 0..n {
        x = v.step(&x, &tau, &env, 0.001, Integrator::Rk4);
    }
    println!("{}", x[0]);
}
