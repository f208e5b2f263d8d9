//! The estimator's hot path (update, predict_to, estimate) must not touch the heap: it runs inside
//! the 20 Hz control step. A counting global allocator, armed only on this test's thread, proves it.

mod alloc_support;

use rovctl::estimate::{Estimator, EstimatorSettings, Measurement};

#[test]
fn update_predict_and_estimate_do_not_allocate() {
    let mut est = Estimator::new(EstimatorSettings {
        surface_pressure_pa: None,
        ..Default::default()
    });
    let (accepted, allocations) = alloc_support::allocations_in(|| {
        let mut accepted = 0;
        for k in 0..2000u32 {
            let t = f64::from(k) * 0.05;
            let psi = (0.1 * t + 3.0).sin() * 3.0;
            let ms = [
                Measurement::Attitude {
                    t_s: t,
                    rpy_rad: [0.01, -0.02, psi],
                    pqr_rad_s: [0.0, 0.0, 0.1],
                },
                Measurement::Depth {
                    t_s: t,
                    pressure_pa: 101_325.0 + 9_780.0 * (t / 100.0).min(2.0),
                },
                Measurement::DvlDelta {
                    t_s: t,
                    dt_s: 0.05,
                    delta_body_m: [0.02, 0.0, 0.0],
                    confidence: 90,
                },
                Measurement::LocalPosition {
                    t_s: t,
                    pos_ned_m: [0.02 * t, 0.0, 1.0],
                    vel_ned_m_s: [0.4, 0.0, 0.0],
                },
                Measurement::Altitude {
                    t_s: t,
                    altitude_m: 3.0,
                },
                // Refusals take the same path: a non-finite sample must not allocate either.
                Measurement::Depth {
                    t_s: t,
                    pressure_pa: f64::NAN,
                },
            ];
            for m in &ms {
                if est.update(m).is_ok() {
                    accepted += 1;
                }
            }
            est.predict_to(t + 0.05);
            std::hint::black_box(est.estimate(t + 0.06));
        }
        accepted
    });
    assert!(
        accepted > 8000,
        "only {accepted} samples accepted: the scenario is not exercising the filter"
    );
    assert_eq!(allocations, 0, "heap allocations in the hot path");
}
