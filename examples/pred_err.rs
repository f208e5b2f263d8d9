use nalgebra::Vector6;
use rovctl::actuation::*;
use rovctl::model::*;
fn main() {
    let v = Vehicle::new(rovctl::config::vehicle::load(None).unwrap()).unwrap();
    let env = Environment::default();
    // start moving at 0.8 m/s surge, 0.3 sway, 0.3 heave, 0.5 rad/s yaw; constant wrench
    let mut x0 = State::zeros();
    x0[0] = 0.8;
    x0[1] = 0.3;
    x0[2] = 0.3;
    x0[5] = 0.5;
    let tau = Vector6::new(60.0, -20.0, 30.0, 0.0, 0.0, 5.0);
    let fine = {
        let mut x = x0;
        for _ in 0..2000 {
            x = v.step(&x, &tau, &env, 0.0005, Integrator::Rk4);
        }
        x
    };
    for m in [Integrator::Rk4, Integrator::Euler] {
        let mut x = x0;
        for _ in 0..20 {
            x = v.step(&x, &tau, &env, 0.05, m);
        }
        let e = x - fine;
        println!(
            "{m:?}: 1 s prediction error: pos {:.4} m, yaw {:.4} rad, vel {:.4} m/s",
            e.fixed_rows::<3>(6).norm(),
            e[11].abs(),
            e.fixed_rows::<3>(0).norm()
        );
    }
    let _ = N_THRUSTERS;
}
