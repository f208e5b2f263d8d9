//! Depth from absolute pressure: hydrostatics p = p₀ + ρ g z, so z = (p − p₀)/(ρ g) (z down, m).
//!
//! p₀ is the surface pressure, either configured or the mean of the first samples after start
//! (the vehicle floats at the surface when the daemon starts). A mean outside the plausible
//! atmospheric range means the vehicle was already under water, or the sensor is wrong: it is
//! refused and calibration starts over rather than reading, say, 10 m as 0 m.

use super::measurement::Rejected;
use super::settings::EstimatorSettings;

/// z = (p − p₀)/(ρ g) (m, positive down).
pub fn depth_from_pressure_m(
    pressure_pa: f64,
    surface_pa: f64,
    rho_kg_m3: f64,
    g_m_s2: f64,
) -> f64 {
    (pressure_pa - surface_pa) / (rho_kg_m3 * g_m_s2)
}

/// Where p₀ comes from and how far its calibration has got.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SurfacePressure {
    /// Known p₀ (Pa), configured or calibrated.
    Known(f64),
    /// Averaging the first samples: running sum (Pa) and count.
    Calibrating { sum_pa: f64, n: u32 },
}

impl SurfacePressure {
    /// From the settings: the configured p₀, or a fresh calibration.
    pub fn from_settings(s: &EstimatorSettings) -> Self {
        match s.surface_pressure_pa {
            Some(p0) => SurfacePressure::Known(p0),
            None => SurfacePressure::Calibrating { sum_pa: 0.0, n: 0 },
        }
    }

    /// p₀ once known.
    pub fn known_pa(&self) -> Option<f64> {
        match *self {
            SurfacePressure::Known(p0) => Some(p0),
            SurfacePressure::Calibrating { .. } => None,
        }
    }

    /// Feeds one sample while calibrating (no-op once known). Refuses an implausible mean and restarts.
    pub fn calibrate(&mut self, pressure_pa: f64, s: &EstimatorSettings) -> Result<(), Rejected> {
        let SurfacePressure::Calibrating { sum_pa, n } = *self else {
            return Ok(());
        };
        let (sum_pa, n) = (sum_pa + pressure_pa, n + 1);
        if n < s.surface_calibration_samples {
            *self = SurfacePressure::Calibrating { sum_pa, n };
            return Ok(());
        }
        let mean_pa = sum_pa / f64::from(n);
        if (s.surface_pressure_min_pa..=s.surface_pressure_max_pa).contains(&mean_pa) {
            *self = SurfacePressure::Known(mean_pa);
            Ok(())
        } else {
            *self = SurfacePressure::Calibrating { sum_pa: 0.0, n: 0 };
            Err(Rejected::SurfacePressureImplausible {
                pressure_pa: mean_pa,
                min_pa: s.surface_pressure_min_pa,
                max_pa: s.surface_pressure_max_pa,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ten_metres_of_sea_water_is_about_one_atmosphere() {
        // ρ g z = 1025 · 9.80665 · 10 = 100 518 Pa.
        let z = depth_from_pressure_m(101_325.0 + 100_518.162_5, 101_325.0, 1025.0, 9.80665);
        assert!((z - 10.0).abs() < 1e-9, "{z}");
    }

    #[test]
    fn calibration_averages_then_refuses_a_submerged_start() {
        let s = EstimatorSettings {
            surface_calibration_samples: 4,
            ..Default::default()
        };
        let mut p0 = SurfacePressure::from_settings(&s);
        for p in [101_000.0, 101_200.0, 101_400.0, 101_600.0] {
            assert_eq!(p0.calibrate(p, &s), Ok(()));
        }
        assert_eq!(p0.known_pa(), Some(101_300.0));

        let mut p0 = SurfacePressure::from_settings(&s);
        let mut last = Ok(());
        for _ in 0..4 {
            last = p0.calibrate(150_000.0, &s);
        }
        assert!(matches!(
            last,
            Err(Rejected::SurfacePressureImplausible { .. })
        ));
        assert_eq!(p0.known_pa(), None);
    }
}
