use nalgebra::Vector6;
use rovctl::model::*;
fn main() {
    let v = Vehicle::new(rovctl::config::vehicle::load(None).unwrap()).unwrap();
    let mut x = State::zeros();
    let vals = [
        0.4, -0.3, 0.2, 0.3, -0.2, 0.5, 1.0, 2.0, 3.0, 0.2, -0.3, 2.0,
    ];
    for i in 0..12 {
        x[i] = vals[i];
    }
    let tau = Vector6::new(10.0, -5.0, 3.0, 1.0, -0.5, 2.0);
    let env = Environment {
        nu_c: Vector6::zeros(),
        tau_ext: Vector6::new(1.0, 2.0, 0.0, 0.0, 0.0, 0.1),
    };
    for m in [Integrator::Rk4, Integrator::Euler] {
        let (a, b) = v.discrete_jacobians(&x, &tau, &env, 0.05, m);
        let h = 1e-6;
        let mut ea: f64 = 0.0;
        let mut eb: f64 = 0.0;
        for j in 0..12 {
            let mut xp = x;
            xp[j] += h;
            let mut xm = x;
            xm[j] -= h;
            let d =
                (v.step(&xp, &tau, &env, 0.05, m) - v.step(&xm, &tau, &env, 0.05, m)) / (2.0 * h);
            ea = ea.max((d - a.column(j)).amax());
        }
        for j in 0..6 {
            let mut tp = tau;
            tp[j] += h;
            let mut tm = tau;
            tm[j] -= h;
            let d = (v.step(&x, &tp, &env, 0.05, m) - v.step(&x, &tm, &env, 0.05, m)) / (2.0 * h);
            eb = eb.max((d - b.column(j)).amax());
        }
        println!(
            "{m:?}: max |A - fd| {ea:.2e}, |B - fd| {eb:.2e}, |A| {:.2}",
            a.amax()
        );
    }
}
