//! The model's and the actuation chain's hot paths must not touch the heap: one RK4 or Euler step (the
//! plant's 400 Hz loop), the step with its exact Jacobians (the MPC, every cycle along its horizon), the
//! continuous Jacobians, allocation with both strategies, feasible and saturated, the T200 maps and the
//! whole τ → PWM chain (the 20 Hz control step), and the neutral answers to non-finite input. A counting
//! global allocator, armed only on the test's own thread, proves it.

mod alloc_support;

use nalgebra::Vector6;
use rovctl::actuation::{Strategy, Vector8};
use rovctl::model::{state, Environment, Integrator, Vehicle};

#[test]
fn model_steps_and_jacobians_do_not_allocate() {
    let vehicle = Vehicle::new(rovctl::config::vehicle::load(None).unwrap()).unwrap();
    let env = Environment {
        nu_c: Vector6::new(0.2, -0.1, 0.0, 0.0, 0.0, 0.0),
        tau_ext: Vector6::new(1.0, 0.0, -0.5, 0.0, 0.1, 0.0),
    };
    let mut x = state(
        &Vector6::new(0.3, -0.1, 0.05, 0.1, -0.05, 0.2),
        &Vector6::new(1.0, 2.0, 3.0, 0.1, -0.2, 0.5),
    );
    let tau = Vector6::new(20.0, -5.0, 10.0, 0.5, -0.3, 1.0);
    let (finite, allocations) = alloc_support::allocations_in(|| {
        for _ in 0..1000 {
            x = vehicle.step(&x, &tau, &env, 0.0025, Integrator::Rk4);
            x = vehicle.step(&x, &tau, &env, 0.0025, Integrator::Euler);
            let (x_next, a, b) = vehicle.step_with_jacobians(&x, &tau, &env, 0.05, Integrator::Rk4);
            let (f_x, f_tau) = vehicle.jacobians(&x, &tau, &env);
            std::hint::black_box((x_next, a, b, f_x, f_tau));
        }
        x.iter().all(|v| v.is_finite())
    });
    assert!(finite, "the scenario must stay physical: {x}");
    assert_eq!(allocations, 0, "heap allocations in the model's hot path");
}

#[test]
fn actuation_chain_does_not_allocate() {
    let cfg = rovctl::config::actuation::load(None).unwrap();
    let mut chains = [cfg.build().unwrap(), cfg.build().unwrap()];
    chains[1].allocator.strategy = Strategy::PseudoInverse;
    let wrenches = [
        Vector6::new(5.0, -3.0, -10.0, 0.5, -0.4, 1.0), // feasible
        Vector6::new(100.0, 0.0, 0.0, 0.0, 0.0, 12.0),  // saturates at most voltages: active set
        Vector6::new(1e4, -1e4, 1e4, 1e3, -1e3, 1e3),   // far beyond every limit
        Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0), // neutral
    ];
    let forces = Vector8::from_row_slice(&[0.0, 17.8, -10.0, 100.0, -100.0, 1.0, -1.0, f64::NAN]);
    let (saturated, allocations) = alloc_support::allocations_in(|| {
        let mut saturated = 0;
        for k in 0..200 {
            let voltage_v = 10.0 + 10.0 * f64::from(k) / 200.0;
            for chain in &mut chains {
                for tau in &wrenches {
                    let cmd = chain.command(tau, voltage_v);
                    saturated += usize::from(cmd.allocation.saturated);
                    std::hint::black_box(cmd);
                }
                std::hint::black_box(chain.pwm_for_forces(&forces, voltage_v));
                std::hint::black_box(chain.limits(voltage_v));
                let at = chain.curves.at_voltage(voltage_v);
                std::hint::black_box((at.pwm_us(12.3), at.force_n(1640.0), at.current_a(1640.0)));
            }
        }
        saturated
    });
    // The last two wrenches saturate always, the 100 N one below about 19 V (the limits grow with it).
    assert!(
        saturated > 200 * 2 * 2 + 200,
        "the saturated paths ran: {saturated}"
    );
    assert_eq!(allocations, 0, "heap allocations in the actuation chain");
}
