//! T200 curves against Blue Robotics' published table values (typed in from
//! T200-Public-Performance-Data-10-20V-September-2019.xlsx, in kgf, converted here with
//! 1 kgf = 9.80665 N), and the properties of both maps.
//!
//! Tolerances, and why:
//! * PWM → force → PWM: exact (0 µs) wherever the curve is strictly increasing; inside the dead band
//!   every PWM gives 0 N and comes back as 1500; on a flat stretch (a published dip, flattened by the
//!   monotone rule) it comes back as the PWM nearest neutral with the same thrust.
//! * force → PWM → force: the PWM is a whole µs, so the force comes back within one µs of curve slope
//!   (half a µs with nearest rounding, a full µs next to the dead band where it rounds away from
//!   neutral); the steepest 4 µs step in the tables is 0.19 kgf (20 V), i.e. ≤ 0.47 N per µs.

mod common;

use common::shipped_curves as curves;
use rovctl::actuation::t200::ZERO_FORCE_N;
use std::io::Write;
use std::sync::{Arc, Mutex};

const KGF: f64 = 9.80665;

const VOLTAGES: [f64; 9] = [10.0, 11.0, 12.0, 13.7, 14.0, 15.0, 16.0, 18.0, 19.2];

#[test]
fn at_16v_1700us_gives_the_published_thrust_and_back() {
    let c = curves();
    let published_n = 1.82 * KGF; // 16 V sheet, 1700 µs row
    assert!((c.force_n(1700.0, 16.0) - published_n).abs() < 1e-4);
    assert_eq!(c.pwm_us(published_n, 16.0), 1700);
    // Supply current on the same row: 4.58 A.
    assert!((c.current_a(1700.0, 16.0) - 4.58).abs() < 1e-12);
}

#[test]
fn limits_are_the_published_extremes() {
    // SOURCE.md peak table: max forward and max reverse thrust (kgf) per voltage. Where a dip makes
    // the extreme row weaker than its neighbour (12 V at 1100, 14 V at 1900) the limit is the
    // stronger neighbour: the monotone rule holds the peak.
    let c = curves();
    for (v, fwd, rev) in [
        (10.0, 2.93, -2.31),
        (12.0, 3.71, -2.92),
        (14.0, 4.53, -3.52),
        (16.0, 5.25, -4.07),
        (18.0, 6.02, -4.59),
        (20.0, 6.72, -5.04),
    ] {
        let l = c.limits(v);
        assert!((l.max_forward_n - fwd * KGF).abs() < 1e-4, "{v} V: {l:?}");
        assert!((l.max_reverse_n - rev * KGF).abs() < 1e-4, "{v} V: {l:?}");
    }
}

#[test]
fn zero_force_is_exactly_neutral_at_every_voltage() {
    let c = curves();
    for v in VOLTAGES {
        assert_eq!(c.pwm_us(0.0, v), 1500);
        assert_eq!(c.pwm_us(-0.0, v), 1500);
        assert_eq!(c.pwm_us(ZERO_FORCE_N / 2.0, v), 1500);
        assert_eq!(c.force_n(1500.0, v), 0.0);
    }
}

#[test]
fn small_forces_map_just_outside_the_dead_band() {
    // 16 V: zero thrust from 1472 to 1528 µs, first thrust at 1532 (0.04 kgf) and 1468 (−0.04 kgf).
    let c = curves();
    assert_eq!(c.pwm_us(0.01, 16.0), 1529);
    assert_eq!(c.pwm_us(-0.01, 16.0), 1471);
    assert!(c.force_n(1529.0, 16.0) > 0.0);
    assert!(c.force_n(1471.0, 16.0) < 0.0);
    // 0.04 kgf is the first published row.
    assert_eq!(c.pwm_us(0.04 * KGF, 16.0), 1532);
    assert_eq!(c.pwm_us(-0.04 * KGF, 16.0), 1468);
}

#[test]
fn output_always_within_1100_1900() {
    let c = curves();
    for v in [5.0, 10.0, 16.0, 20.0, 30.0, f64::NAN] {
        for f in [
            -1e9,
            -100.0,
            -39.9,
            39.9,
            65.0,
            1e9,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            let p = c.pwm_us(f, v);
            assert!((1100..=1900).contains(&p), "{f} N at {v} V → {p}");
        }
        assert_eq!(c.pwm_us(f64::NAN, v), 1500);
    }
}

#[test]
fn forces_beyond_the_limits_saturate_to_the_extreme_pwm() {
    let c = curves();
    for v in VOLTAGES {
        let l = c.limits(v);
        assert_eq!(c.pwm_us(l.max_forward_n, v), 1900);
        assert_eq!(c.pwm_us(l.max_forward_n + 1.0, v), 1900);
        assert_eq!(c.pwm_us(l.max_reverse_n, v), 1100);
        assert_eq!(c.pwm_us(l.max_reverse_n - 1.0, v), 1100);
    }
}

#[test]
fn round_trip_pwm_force_pwm() {
    let c = curves();
    for v in VOLTAGES {
        for p in 1100..=1900u16 {
            let f = c.force_n(f64::from(p), v);
            let q = c.pwm_us(f, v);
            if f == 0.0 {
                assert_eq!(q, 1500, "dead band at {v} V, {p} µs");
            } else if q != p {
                // Only on a flat stretch: same thrust, and nearer neutral, except that the peak
                // thrust itself always maps to the extreme PWM.
                assert_eq!(
                    c.force_n(f64::from(q), v),
                    f,
                    "{v} V: {p} µs → {f} N → {q} µs"
                );
                let l = c.limits(v);
                let at_limit = f == l.max_forward_n || f == l.max_reverse_n;
                let nearer = (i32::from(q) - 1500).abs() < (i32::from(p) - 1500).abs();
                assert!(
                    nearer || (at_limit && (q == 1100 || q == 1900)),
                    "{v} V: {p} µs → {f} N → {q} µs"
                );
            }
        }
    }
}

#[test]
fn round_trip_force_pwm_force() {
    let c = curves();
    for v in VOLTAGES {
        let l = c.limits(v);
        let n = 4000;
        for i in 0..=n {
            let f = l.max_reverse_n + (l.max_forward_n - l.max_reverse_n) * i as f64 / n as f64;
            let q = f64::from(c.pwm_us(f, v));
            let back = c.force_n(q, v);
            let slope = (c.force_n(q + 1.0, v) - c.force_n(q, v))
                .abs()
                .max((c.force_n(q, v) - c.force_n(q - 1.0, v)).abs());
            if f.abs() <= ZERO_FORCE_N {
                assert_eq!(q, 1500.0);
            } else {
                assert!(
                    (back - f).abs() <= slope + 1e-9,
                    "{v} V: {f} N → {q} µs → {back} N (slope {slope} N/µs)"
                );
                assert!(slope < 0.47, "steepest µs is 0.19 kgf / 4 µs");
                assert_eq!(
                    back.signum(),
                    f.signum(),
                    "a force never comes back reversed"
                );
            }
        }
    }
}

#[test]
fn pwm_is_monotone_in_force_and_force_in_pwm() {
    let c = curves();
    // 10, 12, 14 and 18 V have published dips; all must still be monotone.
    for v in VOLTAGES {
        let l = c.limits(v);
        let mut last_pwm = 0u16;
        let mut last_exact = f64::NEG_INFINITY;
        let at = c.at_voltage(v);
        for i in 0..=20000 {
            let f = (l.max_reverse_n - 1.0)
                + (l.max_forward_n - l.max_reverse_n + 2.0) * i as f64 / 20000.0;
            let p = at.pwm_us(f);
            let e = at.pwm_exact_us(f);
            assert!(p >= last_pwm, "{v} V: pwm falls at {f} N");
            assert!(e >= last_exact, "{v} V: exact pwm falls at {f} N");
            last_pwm = p;
            last_exact = e;
        }
        let mut last_f = f64::NEG_INFINITY;
        for tenth in 11000..=19000 {
            let f = at.force_n(f64::from(tenth) / 10.0);
            assert!(
                f >= last_f,
                "{v} V: thrust falls at {} µs",
                f64::from(tenth) / 10.0
            );
            last_f = f;
        }
    }
}

#[test]
fn dips_are_held_at_the_peak_already_reached() {
    let c = curves();
    // 14 V: 1896 µs 4.53 kgf, 1900 µs 4.52 kgf (published dip): 1900 is held at 4.53.
    assert!((c.force_n(1896.0, 14.0) - 4.53 * KGF).abs() < 1e-4);
    assert!((c.force_n(1900.0, 14.0) - 4.53 * KGF).abs() < 1e-4);
    // 10 V: 1696 µs 0.98 kgf, 1700 µs 0.97: the flat stretch goes to the PWM nearest neutral.
    assert!((c.force_n(1700.0, 10.0) - 0.98 * KGF).abs() < 1e-4);
    assert_eq!(c.force_n(1700.0, 10.0), c.force_n(1696.0, 10.0));
    assert_eq!(c.pwm_us(c.force_n(1698.0, 10.0), 10.0), 1696);
    // 12 V: 1104 µs −2.92 kgf is stronger than 1100 µs −2.90.
    assert!((c.force_n(1100.0, 12.0) + 2.92 * KGF).abs() < 1e-4);
    // 16 V has no dips: the curve is the published table, row for row (spot checks).
    for (p, kgf) in [
        (1100.0, -4.07),
        (1300.0, -1.44),
        (1600.0, 0.60),
        (1900.0, 5.25),
    ] {
        assert!((c.force_n(p, 16.0) - kgf * KGF).abs() < 1e-4, "{p} µs");
    }
}

#[test]
fn voltage_interpolation_lies_between_the_bracketing_curves() {
    let c = curves();
    for p in (1100..=1900).step_by(2) {
        let p = f64::from(p);
        let (f14, f15, f16) = (c.force_n(p, 14.0), c.force_n(p, 15.0), c.force_n(p, 16.0));
        assert!(f14.min(f16) <= f15 && f15 <= f14.max(f16), "{p} µs");
        assert!(
            (f15 - 0.5 * (f14 + f16)).abs() < 1e-12,
            "15 V is the midpoint"
        );
        let (i14, i15, i16) = (
            c.current_a(p, 14.0),
            c.current_a(p, 15.0),
            c.current_a(p, 16.0),
        );
        assert!((i15 - 0.5 * (i14 + i16)).abs() < 1e-12);
    }
    // Between the two curves the inverse is between too.
    for f in [-30.0, -5.0, -0.5, 0.5, 5.0, 30.0, 40.0] {
        let (p14, p15, p16) = (c.pwm_us(f, 14.0), c.pwm_us(f, 15.0), c.pwm_us(f, 16.0));
        assert!(
            p14.min(p16) <= p15 && p15 <= p14.max(p16),
            "{f} N: {p14} {p15} {p16}"
        );
    }
}

#[derive(Clone)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn voltage_outside_10_20_clamps_with_a_rate_limited_warning() {
    let c = curves();
    let buffer = Arc::new(Mutex::new(Vec::new()));
    let writer = Captured(buffer.clone());
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || writer.clone())
        .with_ansi(false)
        .finish();
    tracing::subscriber::with_default(subscriber, || {
        for p in (1100..=1900).step_by(4) {
            let p = f64::from(p);
            assert_eq!(
                c.force_n(p, 8.5),
                c.force_n(p, 10.0),
                "below 10 V: the 10 V curve"
            );
            assert_eq!(
                c.force_n(p, 25.0),
                c.force_n(p, 20.0),
                "above 20 V: the 20 V curve"
            );
        }
        assert_eq!(c.limits(0.0), c.limits(10.0));
        assert_eq!(c.pwm_us(30.0, 24.0), c.pwm_us(30.0, 20.0));
        // 201·2 + 2 out-of-range calls so far; take the total to 10 000.
        for _ in 0..(10_000 - 404) {
            let _ = c.limits(21.0);
        }
    });
    let log = String::from_utf8(buffer.lock().unwrap().clone()).unwrap();
    let warnings = log.lines().filter(|l| l.contains("WARN")).count();
    // First call, then every 4096th: calls 1, 4097 and 8193 of 10 000.
    assert_eq!(warnings, 3, "{log}");
    assert!(log.contains("no extrapolation"), "{log}");
}

#[test]
fn current_column_follows_the_published_table() {
    let c = curves();
    assert_eq!(c.current_a(1500.0, 16.0), 0.0);
    assert!((c.current_a(1100.0, 16.0) - 24.30).abs() < 1e-12);
    assert!((c.current_a(1900.0, 20.0) - 31.21).abs() < 1e-12);
    // 14 V, 1548 µs: the source's 0.01 A is a typo for 0.1 A (its power column says 1.4 W at 14 V).
    assert!((c.current_a(1548.0, 14.0) - 0.10).abs() < 1e-12);
    // Between rows: linear.
    let mid = c.current_a(1702.0, 16.0);
    assert!((mid - 0.5 * (c.current_a(1700.0, 16.0) + c.current_a(1704.0, 16.0))).abs() < 1e-12);
}
