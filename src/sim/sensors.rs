//! Sensors: the plant's truth plus white Gaussian noise, as ArduSub (and BlueOS's DVL extension) put it
//! on the wire. Every standard deviation comes from `sim.toml` and is scaled by SIM_NOISE (0 = exact).
//!
//! - ATTITUDE: zyx Euler angles (rad) and body rates p, q, r (rad/s).
//! - SCALED_PRESSURE2 (the depth sensor, ArduSub's second barometer): absolute pressure
//!   p = p_air + ρ g z in hPa, water temperature in cdegC.
//! - SCALED_PRESSURE (the enclosure barometer): the sealed tube stays at surface air pressure.
//! - DVL (a Water Linked A50): VISION_POSITION_DELTA with the body-frame position change of the
//!   transducer over the report interval (∫(ν₁ + ω × r_dvl) dt with r_dvl = [0, 0, `mount_below_co_m`]:
//!   the DVL measures its own velocity over ground, and neither the A50 nor BlueOS's extension removes
//!   the lever arm, so a vehicle rolling or pitching about its CO shows a velocity there), the change of
//!   the Euler angles, and a confidence; DISTANCE_SENSOR with the altitude of the same transducer above
//!   the flat seabed (cm, pointing down). Out of bottom-lock range: confidence 0 and no position change.
//! - LOCAL_POSITION_NED and GLOBAL_POSITION_INT: the "EKF", truth plus noise. The local position exists
//!   only with a position source (DVL); without one GLOBAL_POSITION_INT has no latitude/longitude (0) and
//!   only the depth.

use super::plant::Plant;
use crate::config::sim::{DvlConfig, EnvironmentConfig, NoiseConfig, SimConfig};
use crate::model;
use mavlink::dialects::ardupilotmega::*;
use nalgebra::{Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

/// WGS-84 equatorial radius (m): metres to degrees on the flat-earth tangent plane.
const EARTH_RADIUS_M: f64 = 6_378_137.0;
/// 0 cm/s velocity fields when GLOBAL_POSITION_INT has no velocity.
const NO_POSITION: i32 = 0;

/// DVL integration between two reports.
#[derive(Debug, Clone, Copy, PartialEq)]
struct DvlWindow {
    position_delta_m: Vector3<f64>,
    started_us: u64,
    angles_rad: Vector3<f64>,
}

/// The plant's truth the sensors read: the sim's [`Plant`] or any other integrator's state (the
/// bench's estimator-in-the-loop mode feeds these same sensors from its own plant).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub eta: Vector6<f64>,
    pub nu: Vector6<f64>,
    /// Velocity over ground in NED (m/s).
    pub velocity_ned: Vector3<f64>,
}

impl Truth {
    pub fn of_plant(plant: &Plant) -> Self {
        Self {
            eta: plant.eta(),
            nu: plant.nu(),
            velocity_ned: plant.velocity_ned(),
        }
    }

    /// From a model state x = [ν; η].
    pub fn of_state(x: &model::State) -> Self {
        let (eta, nu) = (model::eta(x), model::nu(x));
        let r = model::rotation_zyx(eta[3], eta[4], eta[5]);
        Self {
            eta,
            nu,
            velocity_ned: r * Vector3::new(nu[0], nu[1], nu[2]),
        }
    }
}

/// The sensor suite.
#[derive(Debug, Clone)]
pub struct Sensors {
    rng: StdRng,
    noise: NoiseConfig,
    env: EnvironmentConfig,
    dvl: DvlConfig,
    window: DvlWindow,
    next_dvl_us: u64,
    /// SIM_NOISE.
    pub scale: f64,
    /// ArduSub's depth reference: BARO2_GND_PRESS (Pa) and BARO_SPEC_GRAV; `None` before calibration.
    pub depth_reference: Option<(f64, f64)>,
}

impl Sensors {
    pub fn new(cfg: &SimConfig, seed: u64, plant: &Plant) -> Self {
        Self::at(cfg, seed, &plant.eta())
    }

    /// The sensors of a vehicle at pose `eta` (the DVL's angle window starts there).
    pub fn at(cfg: &SimConfig, seed: u64, eta: &Vector6<f64>) -> Self {
        Sensors {
            rng: StdRng::seed_from_u64(seed),
            noise: cfg.noise.clone(),
            env: cfg.environment.clone(),
            dvl: cfg.dvl.clone(),
            window: DvlWindow {
                position_delta_m: Vector3::zeros(),
                started_us: 0,
                angles_rad: Vector3::new(eta[3], eta[4], eta[5]),
            },
            next_dvl_us: dvl_interval_us(cfg.dvl.rate_hz),
            scale: 1.0,
            depth_reference: None,
        }
    }

    /// What the two barometers read now without noise (Pa): the sealed enclosure stays at surface air
    /// pressure, the external sensor reads the water at the vehicle's depth.
    pub fn baro_pressures_pa(&self, plant: &Plant) -> [f64; 2] {
        [
            self.env.air_pressure_pa,
            self.water_pressure_pa(plant.depth_m()),
        ]
    }

    /// The depth ArduSub reports (m): (p − BARO2_GND_PRESS)/(BARO_SPEC_GRAV · 1000 · g), so it is
    /// relative to where the autopilot booted and scaled by its water-density setting.
    fn autopilot_depth_m(&self, depth_m: f64) -> f64 {
        match self.depth_reference {
            Some((ground_pa, spec_grav)) => {
                (self.water_pressure_pa(depth_m) - ground_pa)
                    / (spec_grav * 1000.0 * self.env.gravity_m_s2)
            }
            None => depth_m,
        }
    }

    /// One draw of N(0, (σ · SIM_NOISE)²).
    fn n(&mut self, sigma: f64) -> f64 {
        if sigma == 0.0 || self.scale == 0.0 {
            return 0.0;
        }
        let z: f64 = self.rng.sample(StandardNormal);
        z * sigma * self.scale
    }

    /// Integrates the DVL transducer's position change over one physics step: it moves at
    /// v + ω × r_dvl in the body frame.
    pub fn accumulate(&mut self, plant: &Plant, dt_s: f64) {
        let nu = plant.nu();
        let v_m_s = Vector3::new(nu[0], nu[1], nu[2]);
        let omega_rad_s = Vector3::new(nu[3], nu[4], nu[5]);
        let r_dvl_m = Vector3::new(0.0, 0.0, self.dvl.mount_below_co_m);
        self.window.position_delta_m += (v_m_s + omega_rad_s.cross(&r_dvl_m)) * dt_s;
    }

    pub fn attitude(&mut self, plant: &Plant, time_boot_ms: u32) -> ATTITUDE_DATA {
        self.attitude_of(&Truth::of_plant(plant), time_boot_ms)
    }

    pub fn attitude_of(&mut self, truth: &Truth, time_boot_ms: u32) -> ATTITUDE_DATA {
        let (eta, nu) = (truth.eta, truth.nu);
        let (sa, sr) = (self.noise.attitude_rad, self.noise.rate_rad_s);
        ATTITUDE_DATA {
            time_boot_ms,
            roll: model::wrap_pi(eta[3] + self.n(sa)) as f32,
            pitch: (eta[4] + self.n(sa)) as f32,
            yaw: model::wrap_pi(eta[5] + self.n(sa)) as f32,
            rollspeed: (nu[3] + self.n(sr)) as f32,
            pitchspeed: (nu[4] + self.n(sr)) as f32,
            yawspeed: (nu[5] + self.n(sr)) as f32,
        }
    }

    /// Absolute pressure at the vehicle's depth (Pa), without noise.
    pub fn water_pressure_pa(&self, depth_m: f64) -> f64 {
        self.env.air_pressure_pa + self.env.water_density_kg_m3 * self.env.gravity_m_s2 * depth_m
    }

    fn temperature_cdeg(&self) -> i16 {
        (self.env.water_temperature_c * 100.0).round() as i16
    }

    pub fn scaled_pressure2(&mut self, plant: &Plant, time_boot_ms: u32) -> SCALED_PRESSURE2_DATA {
        self.scaled_pressure2_of(&Truth::of_plant(plant), time_boot_ms)
    }

    pub fn scaled_pressure2_of(
        &mut self,
        truth: &Truth,
        time_boot_ms: u32,
    ) -> SCALED_PRESSURE2_DATA {
        let p_pa = self.water_pressure_pa(truth.eta[2]) + self.n(self.noise.pressure_pa);
        SCALED_PRESSURE2_DATA {
            time_boot_ms,
            press_abs: (p_pa / 100.0) as f32,
            press_diff: 0.0,
            temperature: self.temperature_cdeg(),
            temperature_press_diff: 0,
        }
    }

    pub fn scaled_pressure(&mut self, time_boot_ms: u32) -> SCALED_PRESSURE_DATA {
        let p_pa = self.env.air_pressure_pa + self.n(self.noise.pressure_pa);
        SCALED_PRESSURE_DATA {
            time_boot_ms,
            press_abs: (p_pa / 100.0) as f32,
            press_diff: 0.0,
            temperature: self.temperature_cdeg(),
            temperature_press_diff: 0,
        }
    }

    pub fn local_position_ned(
        &mut self,
        plant: &Plant,
        time_boot_ms: u32,
    ) -> LOCAL_POSITION_NED_DATA {
        self.local_position_ned_of(&Truth::of_plant(plant), time_boot_ms)
    }

    pub fn local_position_ned_of(
        &mut self,
        truth: &Truth,
        time_boot_ms: u32,
    ) -> LOCAL_POSITION_NED_DATA {
        let (eta, v) = (truth.eta, truth.velocity_ned);
        let (sp, sv) = (self.noise.position_m, self.noise.velocity_m_s);
        let sz = self.depth_sigma_m();
        LOCAL_POSITION_NED_DATA {
            time_boot_ms,
            x: (eta[0] + self.n(sp)) as f32,
            y: (eta[1] + self.n(sp)) as f32,
            z: (self.autopilot_depth_m(eta[2]) + self.n(sz)) as f32,
            vx: (v.x + self.n(sv)) as f32,
            vy: (v.y + self.n(sv)) as f32,
            vz: (v.z + self.n(sv)) as f32,
        }
    }

    /// Depth noise of the "EKF": the pressure sensor's, in metres.
    fn depth_sigma_m(&self) -> f64 {
        self.noise.pressure_pa / (self.env.water_density_kg_m3 * self.env.gravity_m_s2)
    }

    pub fn global_position_int(
        &mut self,
        plant: &Plant,
        time_boot_ms: u32,
        has_position: bool,
    ) -> GLOBAL_POSITION_INT_DATA {
        let (eta, v) = (plant.eta(), plant.velocity_ned());
        let (sp, sv) = (self.noise.position_m, self.noise.velocity_m_s);
        let depth_m = self.autopilot_depth_m(eta[2]) + self.n(self.depth_sigma_m());
        let hdg_deg = model::wrap_pi(eta[5] + self.n(self.noise.attitude_rad))
            .to_degrees()
            .rem_euclid(360.0);
        let (lat, lon, vx, vy) = if has_position {
            let north_m = eta[0] + self.n(sp);
            let east_m = eta[1] + self.n(sp);
            let lat0 = self.env.origin_lat_deg;
            let lat = lat0 + (north_m / EARTH_RADIUS_M).to_degrees();
            let lon = self.env.origin_lon_deg
                + (east_m / (EARTH_RADIUS_M * lat0.to_radians().cos())).to_degrees();
            (
                (lat * 1e7).round() as i32,
                (lon * 1e7).round() as i32,
                cm_s(v.x + self.n(sv)),
                cm_s(v.y + self.n(sv)),
            )
        } else {
            (NO_POSITION, NO_POSITION, 0, 0)
        };
        GLOBAL_POSITION_INT_DATA {
            time_boot_ms,
            lat,
            lon,
            alt: ((self.env.origin_alt_m - depth_m) * 1000.0).round() as i32,
            relative_alt: (-depth_m * 1000.0).round() as i32,
            vx,
            vy,
            vz: cm_s(v.z + self.n(sv)),
            hdg: ((hdg_deg * 100.0).round() as u16) % 36000,
        }
    }

    pub fn vfr_hud(&mut self, plant: &Plant, throttle_pct: u16) -> VFR_HUD_DATA {
        let (eta, v) = (plant.eta(), plant.velocity_ned());
        let heading = model::wrap_pi(eta[5]).to_degrees().rem_euclid(360.0);
        VFR_HUD_DATA {
            airspeed: 0.0,
            groundspeed: v.xy().norm() as f32,
            alt: -(self.autopilot_depth_m(eta[2]) + self.n(self.depth_sigma_m())) as f32,
            climb: -v.z as f32,
            heading: (heading.round() as i16) % 360,
            throttle: throttle_pct,
        }
    }

    /// Battery voltage and current as the power module measures them (V, A).
    pub fn battery_reading(&mut self, plant: &Plant) -> (f64, f64) {
        let b = plant.battery();
        let v = (b.voltage_v() + self.n(self.noise.voltage_v)).max(0.0);
        let i = b.current_a() + self.n(self.noise.current_a);
        (v, i)
    }

    /// Altitude of the DVL transducer above the seabed (m), truth.
    pub fn altitude_m(&self, plant: &Plant, seabed_depth_m: f64) -> f64 {
        seabed_depth_m - plant.depth_m() - self.dvl.mount_below_co_m
    }

    /// The DVL's report if one is due at `now_us` (every 1/SIM_DVL_RATE), else `None`.
    pub fn dvl_due(
        &mut self,
        plant: &Plant,
        now_us: u64,
        rate_hz: f64,
        seabed_depth_m: f64,
    ) -> Option<(VISION_POSITION_DELTA_DATA, DISTANCE_SENSOR_DATA)> {
        if now_us < self.next_dvl_us {
            return None;
        }
        let interval_us = dvl_interval_us(rate_hz);
        self.next_dvl_us = if self.next_dvl_us + interval_us > now_us {
            self.next_dvl_us + interval_us
        } else {
            now_us + interval_us
        };
        let eta = plant.eta();
        let angles = Vector3::new(eta[3], eta[4], eta[5]);
        let dt_us = now_us.saturating_sub(self.window.started_us);
        let dt_s = dt_us as f64 * 1e-6;
        let altitude_m = self.altitude_m(plant, seabed_depth_m);
        let locked = altitude_m >= self.dvl.min_altitude_m && altitude_m <= self.dvl.max_altitude_m;
        let sv = self.noise.dvl_velocity_m_s * dt_s;
        let (delta, confidence) = if locked {
            let d = self.window.position_delta_m;
            (
                [
                    (d.x + self.n(sv)) as f32,
                    (d.y + self.n(sv)) as f32,
                    (d.z + self.n(sv)) as f32,
                ],
                self.dvl.confidence as f32,
            )
        } else {
            ([0.0; 3], 0.0)
        };
        let dangle = (angles - self.window.angles_rad).map(model::wrap_pi);
        self.window = DvlWindow {
            position_delta_m: Vector3::zeros(),
            started_us: now_us,
            angles_rad: angles,
        };
        let vpd = VISION_POSITION_DELTA_DATA {
            time_usec: now_us,
            time_delta_usec: dt_us,
            angle_delta: [dangle.x as f32, dangle.y as f32, dangle.z as f32],
            position_delta: delta,
            confidence,
        };
        let measured_m = (altitude_m + self.n(self.noise.altitude_m)).max(0.0);
        let distance = DISTANCE_SENSOR_DATA {
            time_boot_ms: (now_us / 1000) as u32,
            min_distance: cm_u16(self.dvl.min_altitude_m),
            max_distance: cm_u16(self.dvl.max_altitude_m),
            current_distance: if locked {
                cm_u16(measured_m)
            } else {
                cm_u16(self.dvl.max_altitude_m)
            },
            mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_ULTRASOUND,
            id: 0,
            orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
            covariance: u8::MAX,
            horizontal_fov: 0.0,
            vertical_fov: 0.0,
            quaternion: [0.0; 4],
            signal_quality: if locked { 100 } else { 1 },
        };
        Some((vpd, distance))
    }

    /// Restarts the DVL window (the DVL was switched on, or the plant was reset).
    pub fn restart_dvl(&mut self, plant: &Plant, now_us: u64, rate_hz: f64) {
        let eta = plant.eta();
        self.window = DvlWindow {
            position_delta_m: Vector3::zeros(),
            started_us: now_us,
            angles_rad: Vector3::new(eta[3], eta[4], eta[5]),
        };
        self.next_dvl_us = now_us + dvl_interval_us(rate_hz);
    }
}

/// Report interval of the DVL (µs).
fn dvl_interval_us(rate_hz: f64) -> u64 {
    (1e6 / rate_hz.max(0.1)).round() as u64
}

fn cm_s(v_m_s: f64) -> i16 {
    (v_m_s * 100.0)
        .round()
        .clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

fn cm_u16(m: f64) -> u16 {
    (m * 100.0).round().clamp(0.0, u16::MAX as f64) as u16
}
