//! Measurements the estimator takes, and why one may be refused.
//!
//! These are plain values in SI units, stamped with the caller's monotonic time; the daemon maps
//! ArduSub's MAVLink messages onto them (ATTITUDE → [`Measurement::Attitude`], SCALED_PRESSURE2 with
//! hPa → Pa → [`Measurement::Depth`], LOCAL_POSITION_NED → [`Measurement::LocalPosition`],
//! VISION_POSITION_DELTA → [`Measurement::DvlDelta`], DISTANCE_SENSOR → [`Measurement::Altitude`]).
//! [`check`] refuses anything non-finite or outside the sanity limits before it can reach the filter.

use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt;

use super::settings::EstimatorSettings;

/// One timestamped measurement. `t_s` is the caller's monotonic clock (s), the same clock for all.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measurement {
    /// ATTITUDE: zyx Euler angles [φ θ ψ] (rad) and body rates [p q r] (rad/s).
    Attitude {
        t_s: f64,
        rpy_rad: [f64; 3],
        pqr_rad_s: [f64; 3],
    },
    /// Absolute pressure of the depth sensor (Pa), e.g. SCALED_PRESSURE2.press_abs × 100.
    Depth { t_s: f64, pressure_pa: f64 },
    /// LOCAL_POSITION_NED: position (m) and velocity (m/s) in ArduSub's local NED frame.
    LocalPosition {
        t_s: f64,
        pos_ned_m: [f64; 3],
        vel_ned_m_s: [f64; 3],
    },
    /// VISION_POSITION_DELTA from a DVL: `delta_body_m` travelled in the body frame over the last
    /// `dt_s` (= time_delta_usec × 1e-6), with a confidence 0..100.
    DvlDelta {
        t_s: f64,
        dt_s: f64,
        delta_body_m: [f64; 3],
        confidence: u8,
    },
    /// Distance to the bottom below the vehicle (m), e.g. DISTANCE_SENSOR from the DVL.
    Altitude { t_s: f64, altitude_m: f64 },
}

impl Measurement {
    /// The measurement's timestamp (s).
    pub fn t_s(&self) -> f64 {
        match *self {
            Measurement::Attitude { t_s, .. }
            | Measurement::Depth { t_s, .. }
            | Measurement::LocalPosition { t_s, .. }
            | Measurement::DvlDelta { t_s, .. }
            | Measurement::Altitude { t_s, .. } => t_s,
        }
    }

    /// Which source produced it.
    pub fn sensor(&self) -> Sensor {
        match self {
            Measurement::Attitude { .. } => Sensor::Attitude,
            Measurement::Depth { .. } => Sensor::Depth,
            Measurement::LocalPosition { .. } => Sensor::LocalPosition,
            Measurement::DvlDelta { .. } => Sensor::Dvl,
            Measurement::Altitude { .. } => Sensor::Altitude,
        }
    }
}

/// A measurement source; each has its own timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Sensor {
    Attitude,
    Depth,
    LocalPosition,
    Dvl,
    Altitude,
}

impl Sensor {
    /// Every source, in the order of [`Sensor::index`].
    pub const ALL: [Sensor; 5] = [
        Sensor::Attitude,
        Sensor::Depth,
        Sensor::LocalPosition,
        Sensor::Dvl,
        Sensor::Altitude,
    ];

    /// Position in [`Sensor::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The source's timeout from the settings (s).
    pub fn timeout_s(self, s: &EstimatorSettings) -> f64 {
        match self {
            Sensor::Attitude => s.attitude_timeout_s,
            Sensor::Depth => s.depth_timeout_s,
            Sensor::LocalPosition => s.local_position_timeout_s,
            Sensor::Dvl => s.dvl_timeout_s,
            Sensor::Altitude => s.altitude_timeout_s,
        }
    }
}

impl fmt::Display for Sensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Sensor::Attitude => "attitude",
            Sensor::Depth => "depth",
            Sensor::LocalPosition => "local_position",
            Sensor::Dvl => "dvl",
            Sensor::Altitude => "altitude",
        })
    }
}

/// Why a measurement was not fused. Nothing in the estimator changes when one is returned.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejected {
    #[error("{sensor}: {field} is not finite")]
    NonFinite { sensor: Sensor, field: &'static str },
    #[error("{sensor}: {field} = {value} outside [{min}, {max}]")]
    OutOfRange {
        sensor: Sensor,
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{sensor}: t_s = {t_s} s is before the last accepted sample at {last_s} s")]
    OutOfOrder {
        sensor: Sensor,
        t_s: f64,
        last_s: f64,
    },
    #[error("{sensor}: sample is {age_s} s old, older than the {timeout_s} s timeout")]
    Stale {
        sensor: Sensor,
        age_s: f64,
        timeout_s: f64,
    },
    #[error("dvl: confidence {confidence} below the minimum {min}")]
    LowConfidence { confidence: u8, min: u8 },
    #[error(
        "depth: surface pressure {pressure_pa} Pa from the first samples is outside \
         [{min_pa}, {max_pa}] Pa (start at the surface or set estimate.surface_pressure_pa)"
    )]
    SurfacePressureImplausible {
        pressure_pa: f64,
        min_pa: f64,
        max_pa: f64,
    },
    #[error(
        "{sensor}: innovation {distance:.1} σ (Mahalanobis) beyond the {gate:.1} σ gate; refused as an outlier"
    )]
    Outlier {
        sensor: Sensor,
        distance: f64,
        gate: f64,
    },
    #[error("{sensor}: innovation covariance not positive definite, update skipped")]
    Numerical { sensor: Sensor },
}

impl Rejected {
    /// Which source the refused sample came from.
    pub fn sensor(&self) -> Sensor {
        match *self {
            Rejected::NonFinite { sensor, .. }
            | Rejected::OutOfRange { sensor, .. }
            | Rejected::OutOfOrder { sensor, .. }
            | Rejected::Stale { sensor, .. }
            | Rejected::Outlier { sensor, .. }
            | Rejected::Numerical { sensor } => sensor,
            Rejected::LowConfidence { .. } => Sensor::Dvl,
            Rejected::SurfacePressureImplausible { .. } => Sensor::Depth,
        }
    }
}

/// Refusal counts since start, one counter per [`Rejected`] variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RejectionCounts {
    pub non_finite: u64,
    pub out_of_range: u64,
    pub out_of_order: u64,
    pub stale: u64,
    pub low_confidence: u64,
    pub surface_pressure_implausible: u64,
    pub outlier: u64,
    pub numerical: u64,
}

impl RejectionCounts {
    /// Counts one refusal.
    pub fn count(&mut self, r: &Rejected) {
        let c = match r {
            Rejected::NonFinite { .. } => &mut self.non_finite,
            Rejected::OutOfRange { .. } => &mut self.out_of_range,
            Rejected::OutOfOrder { .. } => &mut self.out_of_order,
            Rejected::Stale { .. } => &mut self.stale,
            Rejected::LowConfidence { .. } => &mut self.low_confidence,
            Rejected::SurfacePressureImplausible { .. } => &mut self.surface_pressure_implausible,
            Rejected::Outlier { .. } => &mut self.outlier,
            Rejected::Numerical { .. } => &mut self.numerical,
        };
        *c = c.saturating_add(1);
    }

    /// All refusals.
    pub fn total(&self) -> u64 {
        self.non_finite
            + self.out_of_range
            + self.out_of_order
            + self.stale
            + self.low_confidence
            + self.surface_pressure_implausible
            + self.outlier
            + self.numerical
    }
}

/// `value` must be finite and in `[min, max]`.
fn in_range(
    sensor: Sensor,
    field: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), Rejected> {
    if !value.is_finite() {
        Err(Rejected::NonFinite { sensor, field })
    } else if value < min || value > max {
        Err(Rejected::OutOfRange {
            sensor,
            field,
            value,
            min,
            max,
        })
    } else {
        Ok(())
    }
}

/// Every component of `v` finite and within ±`limit`.
fn each_in_range(
    sensor: Sensor,
    field: &'static str,
    v: &[f64; 3],
    limit: f64,
) -> Result<(), Rejected> {
    v.iter()
        .try_for_each(|&c| in_range(sensor, field, c, -limit, limit))
}

/// Slack on the angle limits for rounding in the autopilot's conversion (rad).
const ANGLE_SLACK_RAD: f64 = 1e-3;

/// Checks a measurement against non-finite values and the sanity limits of `s`.
/// Timing (order, staleness) is checked by the estimator, which knows the last samples.
pub fn check(m: &Measurement, s: &EstimatorSettings) -> Result<(), Rejected> {
    let sensor = m.sensor();
    if !m.t_s().is_finite() {
        return Err(Rejected::NonFinite {
            sensor,
            field: "t_s",
        });
    }
    match m {
        Measurement::Attitude {
            rpy_rad, pqr_rad_s, ..
        } => {
            let roll_max = PI + ANGLE_SLACK_RAD;
            let pitch_max = FRAC_PI_2 + ANGLE_SLACK_RAD;
            in_range(sensor, "roll_rad", rpy_rad[0], -roll_max, roll_max)?;
            in_range(sensor, "pitch_rad", rpy_rad[1], -pitch_max, pitch_max)?;
            // Yaw is taken on the circle; any finite value within a turn either side is fine.
            in_range(sensor, "yaw_rad", rpy_rad[2], -2.0 * PI, 2.0 * PI)?;
            each_in_range(sensor, "pqr_rad_s", pqr_rad_s, s.max_rate_rad_s)
        }
        Measurement::Depth { pressure_pa, .. } => {
            in_range(sensor, "pressure_pa", *pressure_pa, 0.0, s.max_pressure_pa)
        }
        Measurement::LocalPosition {
            pos_ned_m,
            vel_ned_m_s,
            ..
        } => {
            each_in_range(sensor, "pos_ned_m", pos_ned_m, s.max_position_m)?;
            each_in_range(sensor, "vel_ned_m_s", vel_ned_m_s, s.max_speed_m_s)
        }
        Measurement::DvlDelta {
            dt_s,
            delta_body_m,
            confidence,
            ..
        } => {
            in_range(sensor, "dt_s", *dt_s, 0.0, s.dvl_timeout_s)?;
            if *dt_s <= 0.0 {
                return Err(Rejected::OutOfRange {
                    sensor,
                    field: "dt_s",
                    value: *dt_s,
                    min: f64::MIN_POSITIVE,
                    max: s.dvl_timeout_s,
                });
            }
            each_in_range(sensor, "delta_body_m", delta_body_m, s.max_speed_m_s * dt_s)?;
            if *confidence > 100 {
                return Err(Rejected::OutOfRange {
                    sensor,
                    field: "confidence",
                    value: f64::from(*confidence),
                    min: 0.0,
                    max: 100.0,
                });
            }
            if *confidence < s.dvl_min_confidence {
                return Err(Rejected::LowConfidence {
                    confidence: *confidence,
                    min: s.dvl_min_confidence,
                });
            }
            Ok(())
        }
        Measurement::Altitude { altitude_m, .. } => {
            in_range(sensor, "altitude_m", *altitude_m, 0.0, s.max_altitude_m)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s() -> EstimatorSettings {
        EstimatorSettings::default()
    }

    #[test]
    fn non_finite_fields_are_named() {
        let m = Measurement::Attitude {
            t_s: 1.0,
            rpy_rad: [0.0, f64::NAN, 0.0],
            pqr_rad_s: [0.0; 3],
        };
        assert_eq!(
            check(&m, &s()),
            Err(Rejected::NonFinite {
                sensor: Sensor::Attitude,
                field: "pitch_rad"
            })
        );
        let m = Measurement::Depth {
            t_s: f64::INFINITY,
            pressure_pa: 1e5,
        };
        assert!(matches!(
            check(&m, &s()),
            Err(Rejected::NonFinite { field: "t_s", .. })
        ));
    }

    #[test]
    fn dvl_limits() {
        let dvl = |dt_s, dx, confidence| Measurement::DvlDelta {
            t_s: 1.0,
            dt_s,
            delta_body_m: [dx, 0.0, 0.0],
            confidence,
        };
        assert_eq!(check(&dvl(0.2, 0.1, 90), &s()), Ok(()));
        assert!(matches!(
            check(&dvl(0.0, 0.1, 90), &s()),
            Err(Rejected::OutOfRange { field: "dt_s", .. })
        ));
        // 10 m in 0.2 s is 50 m/s, beyond max_speed_m_s.
        assert!(matches!(
            check(&dvl(0.2, 10.0, 90), &s()),
            Err(Rejected::OutOfRange {
                field: "delta_body_m",
                ..
            })
        ));
        assert_eq!(
            check(&dvl(0.2, 0.1, 10), &s()),
            Err(Rejected::LowConfidence {
                confidence: 10,
                min: 50
            })
        );
        assert!(matches!(
            check(&dvl(0.2, 0.1, 101), &s()),
            Err(Rejected::OutOfRange {
                field: "confidence",
                ..
            })
        ));
    }

    #[test]
    fn counts_by_reason() {
        let mut c = RejectionCounts::default();
        c.count(&Rejected::LowConfidence {
            confidence: 1,
            min: 2,
        });
        c.count(&Rejected::NonFinite {
            sensor: Sensor::Depth,
            field: "pressure_pa",
        });
        c.count(&Rejected::NonFinite {
            sensor: Sensor::Depth,
            field: "pressure_pa",
        });
        assert_eq!((c.low_confidence, c.non_finite, c.total()), (1, 2, 3));
    }
}
