//! Estimator settings: one plain struct with defaults and validation (Clarabel style).
//!
//! The daemon's configuration embeds it as an `[estimate]` table; every field is optional there and
//! falls back to [`EstimatorSettings::default`]. [`EstimatorSettings::validate`] names the first field
//! that is out of range and the range it must lie in.

use serde::Deserialize;

/// Timeouts, noise levels, the water and the sanity limits of the state estimator.
///
/// Noise levels are one standard deviation. Process noise is white acceleration with the given
/// spectral density (the velocity's random walk grows by `noise² · t`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorSettings {
    /// ATTITUDE older than this invalidates φ, θ, ψ, p, q, r (s). Also the daemon's stale-telemetry limit.
    pub attitude_timeout_s: f64,
    /// Depth (SCALED_PRESSURE2) older than this invalidates z (s). Also the daemon's stale-telemetry limit.
    pub depth_timeout_s: f64,
    /// LOCAL_POSITION_NED older than this no longer supports x, y and the velocities (s).
    pub local_position_timeout_s: f64,
    /// DVL (VISION_POSITION_DELTA) older than this no longer supports u, v, w and dead reckoning (s).
    /// Also the longest accepted `dt_s` of one delta.
    pub dvl_timeout_s: f64,
    /// Altitude above the bottom older than this is reported as absent (s).
    pub altitude_timeout_s: f64,

    /// White linear acceleration driving u, v, w: √(spectral density), (m/s²)/√Hz.
    pub linear_accel_noise_m_s2: f64,
    /// White angular acceleration driving p, q, r: √(spectral density), (rad/s²)/√Hz.
    pub angular_accel_noise_rad_s2: f64,

    /// ATTITUDE angle noise, each of φ, θ, ψ (rad).
    pub attitude_std_rad: f64,
    /// ATTITUDE body-rate noise, each of p, q, r (rad/s).
    pub rate_std_rad_s: f64,
    /// Absolute-pressure noise of the depth sensor (Pa); depth noise is this over ρ g. With
    /// `pressure_noise_adaptive` it is the floor under the noise measured from the readings (a Bar30
    /// scatters by about 20 Pa; motion shows in the measured figure below ~60 Pa), else the figure used.
    pub pressure_std_pa: f64,
    /// Measure the depth sensor's noise from its own readings ([`super::noise`]) and use
    /// max(`pressure_std_pa`, measured) ≤ `pressure_std_max_pa`: ArduSub SITL's SCALED_PRESSURE2 reads
    /// 1185 Pa, its SCALED_PRESSURE 106 Pa, a Bar30 20 Pa; one fixed figure is wrong for all but one.
    pub pressure_noise_adaptive: bool,
    /// The largest pressure noise the adaptive figure may reach (Pa), and the figure used until enough
    /// readings are in to measure it (1.6 s of 10 Hz readings): a sensor noisier than this is broken.
    pub pressure_std_max_pa: f64,
    /// LOCAL_POSITION_NED horizontal position noise, each of x, y (m).
    pub local_position_std_m: f64,
    /// LOCAL_POSITION_NED velocity noise, each NED component (m/s).
    pub local_velocity_std_m_s: f64,
    /// Time constant of the estimate of LOCAL_POSITION_NED's velocity offset from its own position's
    /// rate of change, taken off before the velocity is fused (s; 0: fused as it is). See
    /// [`super::velocity_bias`].
    pub local_velocity_bias_time_constant_s: f64,
    /// Bound on that offset per NED axis (m/s).
    pub local_velocity_bias_max_m_s: f64,
    /// DVL body-velocity noise, each component (m/s).
    pub dvl_velocity_std_m_s: f64,
    /// DVL deltas with a lower confidence (0..100) are rejected.
    pub dvl_min_confidence: u8,
    /// Position of the DVL relative to the body origin, body frame (m); the DVL sees v + ω × r.
    pub dvl_lever_arm_m: [f64; 3],

    /// The outlier gate on a depth, LOCAL_POSITION_NED or DVL sample, in σ of a 1-D normal: a sample is
    /// refused when its normalised innovation squared yᵀ S⁻¹ y exceeds the χ² quantile, for its own
    /// dimension, with the two-sided tail of this many σ (5 σ: p = 5.7e-7, so χ²₁ > 25, χ²₂ > 28.8,
    /// χ²₃ > 31.8). ATTITUDE is not gated.
    pub innovation_gate: f64,
    /// After this many outliers in a row from one source, all disagreeing the same way (innovations
    /// in the same direction as the first of the run), the source is believed: the states it measures
    /// restart from its sample (e.g. ArduSub's EKF moved its origin).
    pub outlier_reinit_count: u32,

    /// Water density ρ (kg/m³): 997 fresh water at 25 °C, about 1025 sea water.
    pub water_density_kg_m3: f64,
    /// Gravitational acceleration g (m/s²).
    pub gravity_m_s2: f64,
    /// Absolute pressure at the surface p₀ (Pa); `None`: the mean of the first
    /// `surface_calibration_samples` depth samples (the vehicle must start at the surface).
    pub surface_pressure_pa: Option<f64>,
    /// Number of depth samples averaged into p₀ when `surface_pressure_pa` is not set.
    pub surface_calibration_samples: u32,
    /// Lowest plausible surface pressure (Pa); a calibration below it is refused.
    pub surface_pressure_min_pa: f64,
    /// Highest plausible surface pressure (Pa); a calibration above it (vehicle already submerged) is refused.
    pub surface_pressure_max_pa: f64,

    /// Sanity limit on measured speeds, DVL and LOCAL_POSITION_NED (m/s).
    pub max_speed_m_s: f64,
    /// Sanity limit on measured body rates (rad/s).
    pub max_rate_rad_s: f64,
    /// Sanity limit on measured absolute pressure (Pa).
    pub max_pressure_pa: f64,
    /// Sanity limit on |LOCAL_POSITION_NED position| per axis (m).
    pub max_position_m: f64,
    /// Sanity limit on the altitude above the bottom (m).
    pub max_altitude_m: f64,
}

impl Default for EstimatorSettings {
    fn default() -> Self {
        Self {
            attitude_timeout_s: 0.5,
            depth_timeout_s: 0.5,
            local_position_timeout_s: 1.0,
            dvl_timeout_s: 1.0,
            altitude_timeout_s: 1.0,
            linear_accel_noise_m_s2: 0.5,
            angular_accel_noise_rad_s2: 1.0,
            attitude_std_rad: 0.01,
            rate_std_rad_s: 0.02,
            pressure_std_pa: 50.0,
            pressure_noise_adaptive: true,
            pressure_std_max_pa: 3000.0,
            local_position_std_m: 0.2,
            local_velocity_std_m_s: 0.05,
            local_velocity_bias_time_constant_s: 0.0,
            local_velocity_bias_max_m_s: 0.1,
            dvl_velocity_std_m_s: 0.02,
            dvl_min_confidence: 50,
            dvl_lever_arm_m: [0.0; 3],
            innovation_gate: 5.0,
            outlier_reinit_count: 5,
            water_density_kg_m3: 997.0,
            gravity_m_s2: 9.80665,
            surface_pressure_pa: None,
            surface_calibration_samples: 10,
            surface_pressure_min_pa: 60_000.0,
            surface_pressure_max_pa: 108_500.0,
            max_speed_m_s: 5.0,
            max_rate_rad_s: 10.0,
            max_pressure_pa: 1.2e7,
            max_position_m: 1.0e4,
            max_altitude_m: 500.0,
        }
    }
}

/// `Ok` when `min < value ≤ max` (or `min ≤ value` with `min_inclusive`), else the message naming `field`.
fn check(field: &str, value: f64, min: f64, max: f64, min_inclusive: bool) -> Result<(), String> {
    let above_min = if min_inclusive {
        value >= min
    } else {
        value > min
    };
    if value.is_finite() && above_min && value <= max {
        Ok(())
    } else {
        let open = if min_inclusive { '[' } else { '(' };
        Err(format!(
            "{field} must be in {open}{min}, {max}], got {value}"
        ))
    }
}

impl EstimatorSettings {
    /// Checks every field; the error names the first bad field and its allowed range.
    pub fn validate(&self) -> Result<(), String> {
        check(
            "attitude_timeout_s",
            self.attitude_timeout_s,
            0.0,
            60.0,
            false,
        )?;
        check("depth_timeout_s", self.depth_timeout_s, 0.0, 60.0, false)?;
        check(
            "local_position_timeout_s",
            self.local_position_timeout_s,
            0.0,
            60.0,
            false,
        )?;
        check("dvl_timeout_s", self.dvl_timeout_s, 0.0, 60.0, false)?;
        check(
            "altitude_timeout_s",
            self.altitude_timeout_s,
            0.0,
            60.0,
            false,
        )?;
        check(
            "linear_accel_noise_m_s2",
            self.linear_accel_noise_m_s2,
            0.0,
            100.0,
            false,
        )?;
        check(
            "angular_accel_noise_rad_s2",
            self.angular_accel_noise_rad_s2,
            0.0,
            100.0,
            false,
        )?;
        check("attitude_std_rad", self.attitude_std_rad, 0.0, 1.0, false)?;
        check("rate_std_rad_s", self.rate_std_rad_s, 0.0, 10.0, false)?;
        check("pressure_std_pa", self.pressure_std_pa, 0.0, 1.0e5, false)?;
        check(
            "pressure_std_max_pa",
            self.pressure_std_max_pa,
            self.pressure_std_pa,
            1.0e5,
            true,
        )?;
        check(
            "local_position_std_m",
            self.local_position_std_m,
            0.0,
            100.0,
            false,
        )?;
        check(
            "local_velocity_std_m_s",
            self.local_velocity_std_m_s,
            0.0,
            10.0,
            false,
        )?;
        check(
            "local_velocity_bias_time_constant_s",
            self.local_velocity_bias_time_constant_s,
            0.0,
            600.0,
            true,
        )?;
        check(
            "local_velocity_bias_max_m_s",
            self.local_velocity_bias_max_m_s,
            0.0,
            1.0,
            true,
        )?;
        check(
            "dvl_velocity_std_m_s",
            self.dvl_velocity_std_m_s,
            0.0,
            10.0,
            false,
        )?;
        check(
            "dvl_min_confidence",
            f64::from(self.dvl_min_confidence),
            0.0,
            100.0,
            true,
        )?;
        for (k, &r) in self.dvl_lever_arm_m.iter().enumerate() {
            check(&format!("dvl_lever_arm_m[{k}]"), r, -5.0, 5.0, true)?;
        }
        check(
            "water_density_kg_m3",
            self.water_density_kg_m3,
            950.0,
            1100.0,
            true,
        )?;
        check("gravity_m_s2", self.gravity_m_s2, 9.7, 9.9, true)?;
        check(
            "surface_pressure_min_pa",
            self.surface_pressure_min_pa,
            0.0,
            2.0e5,
            false,
        )?;
        check(
            "surface_pressure_max_pa",
            self.surface_pressure_max_pa,
            self.surface_pressure_min_pa,
            2.0e5,
            false,
        )?;
        if let Some(p0) = self.surface_pressure_pa {
            check(
                "surface_pressure_pa",
                p0,
                self.surface_pressure_min_pa,
                self.surface_pressure_max_pa,
                true,
            )?;
        }
        check(
            "surface_calibration_samples",
            f64::from(self.surface_calibration_samples),
            1.0,
            1000.0,
            true,
        )?;
        check("max_speed_m_s", self.max_speed_m_s, 0.0, 20.0, false)?;
        check("max_rate_rad_s", self.max_rate_rad_s, 0.0, 50.0, false)?;
        check(
            "max_pressure_pa",
            self.max_pressure_pa,
            self.surface_pressure_max_pa,
            1.0e8,
            false,
        )?;
        check("max_position_m", self.max_position_m, 0.0, 1.0e6, false)?;
        check("max_altitude_m", self.max_altitude_m, 0.0, 1.0e4, false)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert_eq!(EstimatorSettings::default().validate(), Ok(()));
    }

    #[test]
    fn errors_name_the_field_and_range() {
        let s = EstimatorSettings {
            depth_timeout_s: -1.0,
            ..Default::default()
        };
        let e = s.validate().unwrap_err();
        assert!(
            e.contains("depth_timeout_s") && e.contains("(0, 60]"),
            "{e}"
        );

        let s = EstimatorSettings {
            water_density_kg_m3: f64::NAN,
            ..Default::default()
        };
        assert!(s.validate().unwrap_err().contains("water_density_kg_m3"));

        let s = EstimatorSettings {
            surface_pressure_pa: Some(200_000.0),
            ..Default::default()
        };
        assert!(s.validate().unwrap_err().contains("surface_pressure_pa"));

        let s = EstimatorSettings {
            dvl_min_confidence: 101,
            ..Default::default()
        };
        assert!(s.validate().unwrap_err().contains("dvl_min_confidence"));
    }

    #[test]
    fn toml_table_fills_defaults_and_refuses_unknown_fields() {
        let s: EstimatorSettings =
            toml::from_str("water_density_kg_m3 = 1025.0\nsurface_pressure_pa = 101325.0\n")
                .unwrap();
        assert_eq!(s.water_density_kg_m3, 1025.0);
        assert_eq!(s.surface_pressure_pa, Some(101_325.0));
        assert_eq!(
            s.depth_timeout_s,
            EstimatorSettings::default().depth_timeout_s
        );
        assert!(toml::from_str::<EstimatorSettings>("water_density = 1025.0\n").is_err());
    }
}
