//! The MPC against the vehicle model, through the real actuation chain: it drives the vehicle to a
//! setpoint and never commands beyond the T200 limits. Deadline-free: the time budget is lifted so the
//! result does not depend on how busy the machine is (speed is measured by `rovctl bench mpc`).

use nalgebra::{Vector3, Vector6};
use rovctl::actuation::Vector8;
use rovctl::config;
use rovctl::control::mpc::Mpc;
use rovctl::control::reference::ReferenceGenerator;
use rovctl::control::{RefPoint, Setpoint};
use rovctl::model::{self, Environment, Integrator};

#[test]
fn mpc_drives_the_model_to_a_setpoint_within_the_thrust_limits() {
    let v = config::vehicle::load_vehicle(None).unwrap();
    let act = config::actuation::load(None).unwrap().build().unwrap();
    let limits = act.curves.limits(16.0);
    let cfg = config::control::load(None).unwrap();
    let mut settings = config::mpc::load(None).unwrap();
    settings.time_budget_s = 1.0;
    let dt = settings.dt_s;
    let mut horizon = vec![RefPoint::default(); settings.horizon + 1];
    let mut mpc = Mpc::new(&v, &act.allocator.b, settings).unwrap();

    let start = Vector6::new(0.0, 0.0, 2.0, 0.0, 0.0, 170f64.to_radians());
    let goal = Setpoint {
        x_m: 2.0,
        y_m: -1.5,
        z_m: 3.0,
        yaw_rad: (-150f64).to_radians(),
    };
    let mut reference = ReferenceGenerator::new(cfg.reference, &start, 0.0);
    reference.goto(&goal, 0.0).unwrap();
    let mut x = model::state(&Vector6::zeros(), &start);
    let v_c = Vector3::new(0.1, 0.1, 0.0);
    let mut u_prev = Vector8::zeros();
    let mut fresh = 0;
    for k in 0..(60.0 / dt) as usize {
        reference.sample_horizon(k as f64 * dt, dt, &mut horizon);
        let outcome = mpc.step(&x, &horizon, &limits, &u_prev);
        let out = outcome
            .output()
            .copied()
            .expect("no fallback without a deadline");
        let f = out
            .forces_n
            .unwrap_or_else(|| act.allocator.allocate(&out.tau, &limits).forces_n);
        for fi in f.iter() {
            assert!(fi.is_finite());
            assert!(
                *fi <= limits.max_forward_n + 1e-6 && *fi >= limits.max_reverse_n - 1e-6,
                "{fi} N"
            );
        }
        if matches!(outcome.command, rovctl::control::mpc::MpcCommand::Fresh(_)) {
            fresh += 1;
        }
        u_prev = f;
        let tau = act.allocator.b * f;
        for _ in 0..10 {
            let env = Environment {
                nu_c: model::current_body(&model::eta(&x), &v_c),
                tau_ext: Vector6::zeros(),
            };
            x = v.step(&x, &tau, &env, dt / 10.0, Integrator::Rk4);
        }
    }
    assert!(fresh > 1000, "{fresh} fresh solutions of 1200");
    let eta = model::eta(&x);
    let p_err = (eta.fixed_rows::<3>(0) - Vector3::new(goal.x_m, goal.y_m, goal.z_m)).norm();
    // Offset-free: the unknown current leaves no steady offset (the disturbance estimate cancels it).
    assert!(p_err < 0.05, "position error {p_err} m");
    assert!(
        model::wrap_pi(eta[5] - goal.yaw_rad).abs() < 2f64.to_radians(),
        "{eta:?}"
    );
}
