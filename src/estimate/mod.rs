//! State estimation: ArduSub's telemetry (and a DVL when fitted) fused into x = [ν; η] by an
//! extended Kalman filter, with each source's age and which degrees of freedom can be trusted.
//!
//! # Process model: kinematic, not the vehicle model
//! ν̇ = w (a body-velocity random walk driven by white acceleration) and η̇ = J(η)ν (the exact
//! kinematics), see [`ekf`]. The Fossen model is deliberately not the predictor: its hydrodynamic
//! coefficients are uncertain (the two published parameter sets for the Heavy disagree by factors),
//! the tether, currents and the thrust actually delivered are unknown, and a wrong model biases the
//! estimate exactly when the controller needs it. The measurements observe the velocities almost
//! directly (body rates at the ATTITUDE rate, DVL or NED velocity, depth rate), so the dynamics add
//! little; the random walk's spectral density says how fast velocity may change between samples and
//! nothing else. The commanded wrench is not fed through M⁻¹ for the same reason: it would pull the
//! velocity estimate toward what the thrusters were asked for, not what the vehicle did (tethered,
//! resting on the bottom, or saturated).
//!
//! # One EKF over all twelve states
//! Attitude and translation couple through R_zyx(Θ): dead reckoning integrates R v, and
//! LOCAL_POSITION_NED measures R v. A single 12-state EKF carries the heading uncertainty into the
//! dead-reckoned position covariance instead of pretending heading is exact; at this size a
//! prediction step is a few 12×12 products on the stack. Angles are on the circle: ψ lives in
//! (−π, π], angle innovations are wrapped, so crossing ±π is not a jump.
//!
//! # Measurement models
//! | source | measures | h(x) |
//! |---|---|---|
//! | ATTITUDE | φ θ ψ p q r | the states (angle innovations wrapped) |
//! | SCALED_PRESSURE2 | z = (p − p₀)/(ρ g) | z |
//! | LOCAL_POSITION_NED | x y, NED velocity | x y, R_zyx(Θ) v |
//! | VISION_POSITION_DELTA | body velocity Δ/Δt at the DVL | v + ω × r_dvl |
//!
//! LOCAL_POSITION_NED's z is not fused: ArduSub derives it from the same pressure sensor with its own
//! origin, and fusing both would fight over the offset. The DVL's average velocity over its interval
//! is applied at the sample's time. A sample stamped slightly before the filter time (another
//! source advanced it) is fused at the filter time; one older than its source's timeout is refused.
//!
//! # Refusals and outliers
//! Non-finite or out-of-range values, samples out of order or stale, and low DVL confidence are
//! refused before they touch the filter ([`Rejected`], counted in [`RejectionCounts`]). Depth, DVL and
//! LOCAL_POSITION_NED innovations are also gated on their normalised innovation squared yᵀ S⁻¹ y
//! against the χ² quantile for their own dimension at the tail of an `innovation_gate`-σ normal
//! ([`chi2`]; 5 σ by default): a glitch is refused and changes nothing. A source that keeps
//! disagreeing, `outlier_reinit_count` outliers in a row all pointing the same way, is believed
//! over the filter and the states it measures restart from its sample ([`Estimator::restarts`]);
//! outliers that scatter either side are noise the filter under-rates, not evidence of a jump.
//! ATTITUDE is not gated: it is ArduSub's own attitude solution. Every innovation's NIS is counted
//! per measurement type ([`Estimator::innovations`]) to check the noise models against real
//! telemetry (tests/estimate_replay.rs replays ArduSub SITL's).
//!
//! # Repeated samples
//! ArduSub reads its barometers at 10 Hz; SCALED_PRESSURE2 at the 20 Hz rovctl asks for carries every
//! reading twice. A depth sample bit-identical to the previous fused one keeps the source fresh but
//! is not fused again ([`Estimator::pressure_repeats`]); a third identical one is.
//! Should the filter ever become non-finite it resets and every DOF is invalid until the sources
//! return ([`Estimator::resets`]).
//!
//! # Horizontal frame
//! Without LOCAL_POSITION_NED the horizontal position is dead reckoned from the first DVL sample,
//! taken as the origin ([`HorizontalFrame::DeadReckoning`]). The first LOCAL_POSITION_NED, and the
//! first after it was silent beyond its timeout (ArduSub's EKF may have reset its origin), re-anchor
//! x, y in ArduSub's frame ([`HorizontalFrame::LocalPosition`]); each re-anchoring increments
//! [`Estimate::xy_resets`] so the controller can move its setpoint instead of lunging. A persistent
//! jump of LOCAL_POSITION_NED (outliers in a row) re-anchors the same way.
//!
//! # Validity
//! A source is fresh while its newest sample is no older than its timeout. φ θ ψ p q r need ATTITUDE;
//! z needs depth (with p₀ known); x, y need a horizontal frame and either LOCAL_POSITION_NED or the DVL
//! with ATTITUDE; u, v need the DVL, or LOCAL_POSITION_NED with ATTITUDE; w also accepts depth with
//! ATTITUDE (ż ≈ w near level). The controller holds only the valid DOFs (depth and heading with
//! ATTITUDE and depth alone).
//!
//! Time is always the caller's value (monotonic seconds); nothing here reads a clock or allocates in
//! [`Estimator::update`], [`Estimator::predict_to`] or [`Estimator::estimate`].

pub mod chi2;
pub mod consistency;
pub mod depth;
pub mod ekf;
pub mod measurement;
pub mod noise;
pub mod settings;
pub mod velocity_bias;

use nalgebra::{SMatrix, SVector, Vector3, Vector6};

use crate::model::{self, State};
pub use consistency::{Innovations, NisStats};
use depth::SurfacePressure;
use ekf::{idx, Ekf};
pub use measurement::{Measurement, Rejected, RejectionCounts, Sensor};
pub use settings::EstimatorSettings;

/// One value per measurement source.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PerSensor<T> {
    pub attitude: T,
    pub depth: T,
    pub local_position: T,
    pub dvl: T,
    pub altitude: T,
}

impl<T: Copy> PerSensor<T> {
    /// The value for `sensor`.
    pub fn get(&self, sensor: Sensor) -> T {
        match sensor {
            Sensor::Attitude => self.attitude,
            Sensor::Depth => self.depth,
            Sensor::LocalPosition => self.local_position,
            Sensor::Dvl => self.dvl,
            Sensor::Altitude => self.altitude,
        }
    }

    fn get_mut(&mut self, sensor: Sensor) -> &mut T {
        match sensor {
            Sensor::Attitude => &mut self.attitude,
            Sensor::Depth => &mut self.depth,
            Sensor::LocalPosition => &mut self.local_position,
            Sensor::Dvl => &mut self.dvl,
            Sensor::Altitude => &mut self.altitude,
        }
    }
}

/// Which degrees of freedom of η = [x y z φ θ ψ] and ν = [u v w p q r] may be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ValidDofs {
    pub eta: [bool; 6],
    pub nu: [bool; 6],
}

impl ValidDofs {
    /// Nothing valid.
    pub const NONE: ValidDofs = ValidDofs {
        eta: [false; 6],
        nu: [false; 6],
    };

    /// x and y both valid.
    pub fn horizontal_position(&self) -> bool {
        self.eta[0] && self.eta[1]
    }

    /// z valid.
    pub fn depth(&self) -> bool {
        self.eta[2]
    }

    /// φ, θ, ψ valid.
    pub fn attitude(&self) -> bool {
        self.eta[3] && self.eta[4] && self.eta[5]
    }
}

/// Frame of the horizontal position x, y.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HorizontalFrame {
    /// No horizontal reference yet: x, y meaningless.
    Unknown,
    /// Dead reckoned from the DVL, origin where the first DVL sample arrived.
    DeadReckoning,
    /// ArduSub's local NED frame (LOCAL_POSITION_NED), dead reckoned through its gaps.
    LocalPosition,
}

/// The estimate at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The instant (s, caller's clock).
    pub t_s: f64,
    /// x = [ν; η] (model::State layout); ψ in (−π, π].
    pub x: State,
    /// Diagonal of the covariance P (units of each state, squared).
    pub variance: State,
    /// Which DOFs are valid.
    pub valid: ValidDofs,
    /// Age of each source's newest accepted sample (s); `None`: never received since start or reset.
    pub age_s: PerSensor<Option<f64>>,
    /// Each source no older than its timeout.
    pub fresh: PerSensor<bool>,
    /// Altitude above the bottom (m) while fresh.
    pub altitude_m: Option<f64>,
    /// Surface pressure p₀ once configured or calibrated (Pa).
    pub surface_pressure_pa: Option<f64>,
    /// Frame of x, y.
    pub horizontal_frame: HorizontalFrame,
    /// Times x, y were re-anchored to a new frame (first DVL, first or returning LOCAL_POSITION_NED).
    pub xy_resets: u32,
}

impl Estimate {
    /// ν = [u v w p q r].
    pub fn nu(&self) -> Vector6<f64> {
        model::nu(&self.x)
    }

    /// η = [x y z φ θ ψ].
    pub fn eta(&self) -> Vector6<f64> {
        model::eta(&self.x)
    }

    /// Standard deviation of each state.
    pub fn std_dev(&self) -> State {
        self.variance.map(|v| v.max(0.0).sqrt())
    }
}

/// The state estimator. Feed it every measurement with [`update`](Self::update); read it with
/// [`estimate`](Self::estimate) at the control instant.
#[derive(Debug, Clone)]
pub struct Estimator {
    settings: EstimatorSettings,
    ekf: Ekf,
    /// Filter time (s); `None` before the first measurement or prediction.
    t_s: Option<f64>,
    /// Time of each source's newest accepted sample (s).
    last_s: PerSensor<Option<f64>>,
    altitude_m: f64,
    surface: SurfacePressure,
    frame: HorizontalFrame,
    xy_resets: u32,
    rejections: RejectionCounts,
    resets: u64,
    /// The current run of gated-out samples per source.
    outliers_in_a_row: PerSensor<OutlierRun>,
    /// Times each source was believed over the filter and its states restarted from it.
    restarts: PerSensor<u64>,
    /// Spectral densities of ν̇ (process noise).
    q_nu: Vector6<f64>,
    /// The gate on ε = yᵀ S⁻¹ y for each dimension of y (index = dof): the χ² quantile with the
    /// tail probability of an `innovation_gate`-σ two-sided normal.
    gate_nis: [f64; chi2::DOF_MAX + 1],
    /// NIS per measurement type.
    innovations: Innovations,
    /// The last pressure sample seen (Pa), to recognise the same sample sent again.
    last_pressure_pa: Option<f64>,
    /// Pressure samples that were the previous one repeated (not fused again).
    pressure_repeats: u64,
    /// The depth sensor's noise, measured from its distinct readings.
    pressure_noise: noise::NoiseEstimate,
    /// LOCAL_POSITION_NED's velocity offset from its own position's rate ([`velocity_bias`]).
    local_velocity_bias: velocity_bias::VelocityBias,
}

/// A run of consecutive outliers from one source, and the direction the first one pointed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct OutlierRun {
    count: u32,
    dof: usize,
    first: [f64; 3],
}

impl OutlierRun {
    /// Extends the run with innovation `y` when it points the same way as the run's first (a source
    /// that really moved disagrees the same way every time; noise the filter mis-models does not),
    /// else starts a new run with it. Returns the run's length.
    fn extend(&mut self, y: &[f64]) -> u32 {
        let same_way = self.count > 0
            && self.dof == y.len()
            && y.iter().zip(&self.first).map(|(a, b)| a * b).sum::<f64>() > 0.0;
        if same_way {
            self.count = self.count.saturating_add(1);
        } else {
            self.count = 1;
            self.dof = y.len();
            self.first = [0.0; 3];
            for (f, &v) in self.first.iter_mut().zip(y) {
                *f = v;
            }
        }
        self.count
    }
}

/// The NIS gate for each dof: the χ² quantile whose tail equals a two-sided normal's beyond `sigma`.
fn gate_thresholds(sigma: f64) -> [f64; chi2::DOF_MAX + 1] {
    let tail = chi2::normal_two_sided_tail(sigma);
    let mut g = [f64::INFINITY; chi2::DOF_MAX + 1];
    for (dof, v) in g.iter_mut().enumerate().skip(1) {
        *v = chi2::quantile_upper(dof, tail);
    }
    g
}

impl Estimator {
    /// A new estimator knowing nothing. `settings` should have passed [`EstimatorSettings::validate`].
    pub fn new(settings: EstimatorSettings) -> Self {
        let q_lin = settings.linear_accel_noise_m_s2.powi(2);
        let q_ang = settings.angular_accel_noise_rad_s2.powi(2);
        let var_max = ekf::variance_bounds(settings.max_speed_m_s, settings.max_rate_rad_s);
        Self {
            surface: SurfacePressure::from_settings(&settings),
            gate_nis: gate_thresholds(settings.innovation_gate),
            local_velocity_bias: velocity_bias::VelocityBias::new(
                settings.local_velocity_bias_time_constant_s,
                settings.local_velocity_bias_max_m_s,
            ),
            settings,
            ekf: Ekf::unknown(var_max),
            t_s: None,
            last_s: PerSensor::default(),
            altitude_m: 0.0,
            frame: HorizontalFrame::Unknown,
            xy_resets: 0,
            rejections: RejectionCounts::default(),
            resets: 0,
            outliers_in_a_row: PerSensor::default(),
            restarts: PerSensor::default(),
            q_nu: Vector6::new(q_lin, q_lin, q_lin, q_ang, q_ang, q_ang),
            innovations: Innovations::default(),
            last_pressure_pa: None,
            pressure_repeats: 0,
            pressure_noise: noise::NoiseEstimate::default(),
        }
    }

    /// A new estimator after checking the settings; the error names the bad field and its range.
    pub fn try_new(settings: EstimatorSettings) -> Result<Self, String> {
        settings.validate()?;
        Ok(Self::new(settings))
    }

    /// Sets p₀ (Pa) from outside, e.g. the autopilot's ground pressure after a restart under water;
    /// any calibration in progress ends.
    pub fn set_surface_pressure_pa(&mut self, p0_pa: f64) {
        self.surface = SurfacePressure::Known(p0_pa);
    }

    /// The settings in use.
    pub fn settings(&self) -> &EstimatorSettings {
        &self.settings
    }

    /// Refused measurements since start, by reason.
    pub fn rejections(&self) -> &RejectionCounts {
        &self.rejections
    }

    /// Times the filter became non-finite and was reset (should stay 0).
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Times each source disagreed consistently enough to be believed over the filter, and the
    /// states it measures restarted from its sample.
    pub fn restarts(&self) -> &PerSensor<u64> {
        &self.restarts
    }

    /// The normalised innovations since start, per measurement type.
    pub fn innovations(&self) -> &Innovations {
        &self.innovations
    }

    /// Pressure samples recognised as the previous one sent again, and not fused twice.
    pub fn pressure_repeats(&self) -> u64 {
        self.pressure_repeats
    }

    /// Filter time (s).
    pub fn time_s(&self) -> Option<f64> {
        self.t_s
    }

    /// Fuses one measurement. A refused one is counted and leaves the estimate as it was (apart from
    /// the prediction to its time, which any later call would make anyway).
    pub fn update(&mut self, m: &Measurement) -> Result<(), Rejected> {
        let result = self.try_update(m);
        if let Err(r) = &result {
            self.rejections.count(r);
        }
        if !self.ekf.is_finite() {
            self.reset();
        }
        result
    }

    fn try_update(&mut self, m: &Measurement) -> Result<(), Rejected> {
        measurement::check(m, &self.settings)?;
        let sensor = m.sensor();
        let t_s = m.t_s();
        self.check_timing(sensor, t_s)?;
        let corrected;
        let m = match *m {
            Measurement::LocalPosition {
                t_s,
                pos_ned_m,
                vel_ned_m_s,
            } => {
                if !self.is_fresh(sensor, t_s) {
                    self.local_velocity_bias.restart();
                }
                corrected = Measurement::LocalPosition {
                    t_s,
                    pos_ned_m,
                    vel_ned_m_s: self
                        .local_velocity_bias
                        .correct(t_s, &pos_ned_m, &vel_ned_m_s),
                };
                &corrected
            }
            _ => m,
        };
        // Samples slightly behind the filter (another source advanced it) are fused at filter time.
        self.predict_to(t_s);
        if self.is_pressure_repeat(m) {
            // Keeps the source fresh; neither evidence for nor against a run of outliers. Only one
            // repeat is skipped: a third identical reading is fused, so a sensor whose reading stays
            // put (a quantised one at rest, a synthetic one) still corrects the filter.
            self.pressure_repeats = self.pressure_repeats.saturating_add(1);
            self.last_pressure_pa = None;
            *self.last_s.get_mut(sensor) = Some(t_s);
            return Ok(());
        }
        let was_fresh = self.is_fresh(sensor, t_s);
        let fused = match *m {
            Measurement::Attitude {
                rpy_rad, pqr_rad_s, ..
            } => self.fuse_attitude(&rpy_rad, &pqr_rad_s),
            Measurement::Depth { pressure_pa, .. } => self.fuse_pressure(pressure_pa, t_s),
            Measurement::LocalPosition {
                pos_ned_m,
                vel_ned_m_s,
                ..
            } => self.fuse_local_position(&pos_ned_m, &vel_ned_m_s, was_fresh),
            Measurement::DvlDelta {
                dt_s, delta_body_m, ..
            } => self.fuse_dvl(&(Vector3::from(delta_body_m) / dt_s)),
            Measurement::Altitude { altitude_m, .. } => {
                self.altitude_m = altitude_m;
                Ok(())
            }
        };
        match fused {
            Ok(()) => self.outliers_in_a_row.get_mut(sensor).count = 0,
            Err(Rejected::Outlier { .. }) if self.run_complete(sensor) => self.reinitialise_from(m),
            Err(e) => return Err(e),
        }
        *self.last_s.get_mut(sensor) = Some(t_s);
        Ok(())
    }

    /// A depth sample bit-identical to the previous fused one, once p₀ is known: that sample sent
    /// again, not a new one (ArduSub reads its barometers at 10 Hz; SCALED_PRESSURE2 asked for at
    /// 20 Hz carries every reading twice, and SITL's readings are never equal otherwise). Fusing it
    /// again would halve its noise and correlate successive innovations.
    fn is_pressure_repeat(&self, m: &Measurement) -> bool {
        match *m {
            Measurement::Depth { pressure_pa, .. } => {
                self.surface.known_pa().is_some() && self.last_pressure_pa == Some(pressure_pa)
            }
            _ => false,
        }
    }

    /// Refuses a sample older than the source's previous one, or older than its timeout relative to
    /// the filter time.
    fn check_timing(&self, sensor: Sensor, t_s: f64) -> Result<(), Rejected> {
        if let Some(last_s) = self.last_s.get(sensor) {
            if t_s < last_s {
                return Err(Rejected::OutOfOrder {
                    sensor,
                    t_s,
                    last_s,
                });
            }
        }
        if let Some(now_s) = self.t_s {
            let timeout_s = sensor.timeout_s(&self.settings);
            let age_s = now_s - t_s;
            if age_s > timeout_s {
                return Err(Rejected::Stale {
                    sensor,
                    age_s,
                    timeout_s,
                });
            }
        }
        Ok(())
    }

    /// The source's newest sample is no older than its timeout at `now_s`.
    fn is_fresh(&self, sensor: Sensor, now_s: f64) -> bool {
        self.last_s
            .get(sensor)
            .is_some_and(|last| now_s - last <= sensor.timeout_s(&self.settings))
    }

    /// Advances the filter to `t_s` under the process model. Earlier times and non-finite values
    /// are ignored: the filter never runs backwards.
    pub fn predict_to(&mut self, t_s: f64) {
        if !t_s.is_finite() {
            return;
        }
        match self.t_s {
            None => self.t_s = Some(t_s),
            Some(now_s) if t_s > now_s => {
                self.ekf.predict(t_s - now_s, &self.q_nu);
                self.t_s = Some(t_s);
                if !self.ekf.is_finite() {
                    self.reset();
                }
            }
            Some(_) => {}
        }
    }

    /// The estimate at `now_s`, predicted forward from the filter time without changing the filter.
    /// A `now_s` at or before the filter time (or not finite) gives the filter's own instant, which
    /// is then [`Estimate::t_s`] and the instant the ages refer to.
    pub fn estimate(&self, now_s: f64) -> Estimate {
        let mut ekf = self.ekf;
        let t_s = match self.t_s {
            Some(filter_s) if now_s.is_finite() && now_s > filter_s => {
                ekf.predict(now_s - filter_s, &self.q_nu);
                now_s
            }
            Some(filter_s) => filter_s,
            None if now_s.is_finite() => now_s,
            None => 0.0,
        };
        let mut age_s = PerSensor::<Option<f64>>::default();
        let mut fresh = PerSensor::<bool>::default();
        for sensor in Sensor::ALL {
            let age = self.last_s.get(sensor).map(|last| (t_s - last).max(0.0));
            *age_s.get_mut(sensor) = age;
            *fresh.get_mut(sensor) = age.is_some_and(|a| a <= sensor.timeout_s(&self.settings));
        }
        let finite = ekf.is_finite();
        let valid = if finite {
            self.valid_dofs(&fresh)
        } else {
            ValidDofs::NONE
        };
        Estimate {
            t_s,
            x: if finite { ekf.x } else { State::zeros() },
            variance: if finite {
                ekf.p.diagonal()
            } else {
                ekf.var_max
            },
            valid,
            age_s,
            fresh,
            altitude_m: fresh.altitude.then_some(self.altitude_m),
            surface_pressure_pa: self.surface.known_pa(),
            horizontal_frame: self.frame,
            xy_resets: self.xy_resets,
        }
    }

    /// The validity rules of the module doc.
    fn valid_dofs(&self, fresh: &PerSensor<bool>) -> ValidDofs {
        let att = fresh.attitude;
        let depth = fresh.depth && self.surface.known_pa().is_some();
        let lpos = fresh.local_position;
        let dvl = fresh.dvl;
        let xy = self.frame != HorizontalFrame::Unknown && (lpos || (dvl && att));
        let uv = dvl || (lpos && att);
        let w = uv || (depth && att);
        ValidDofs {
            eta: [xy, xy, depth, att, att, att],
            nu: [uv, uv, w, att, att, att],
        }
    }

    /// Forgets the filter and every source (not p₀) after the filter became non-finite.
    fn reset(&mut self) {
        self.ekf = Ekf::unknown(ekf::variance_bounds(
            self.settings.max_speed_m_s,
            self.settings.max_rate_rad_s,
        ));
        self.last_s = PerSensor::default();
        self.last_pressure_pa = None;
        self.frame = HorizontalFrame::Unknown;
        self.resets = self.resets.saturating_add(1);
        tracing::error!(
            "estimate: filter became non-finite; reset, all DOFs invalid until sources return"
        );
    }

    fn correct<const M: usize>(
        &mut self,
        sensor: Sensor,
        y: &SVector<f64, M>,
        h: &SMatrix<f64, M, 12>,
        r_var: &SVector<f64, M>,
    ) -> Result<(), Rejected> {
        if self.ekf.correct(y, h, r_var) {
            Ok(())
        } else {
            Err(Rejected::Numerical { sensor })
        }
    }

    /// Counts ε = yᵀ S⁻¹ y in `stats` and refuses the innovation when ε exceeds the χ² gate for
    /// its dimension; an outlier extends the source's run of disagreements.
    fn gate<const M: usize>(
        &mut self,
        sensor: Sensor,
        stats: fn(&mut Innovations) -> &mut NisStats,
        y: &SVector<f64, M>,
        h: &SMatrix<f64, M, 12>,
        r_var: &SVector<f64, M>,
    ) -> Result<(), Rejected> {
        let Some(nis) = self.ekf.nis(y, h, r_var) else {
            return Err(Rejected::Numerical { sensor });
        };
        stats(&mut self.innovations).push(nis);
        let limit = self.gate_nis[M.min(chi2::DOF_MAX)];
        if nis <= limit {
            return Ok(());
        }
        self.outliers_in_a_row.get_mut(sensor).extend(y.as_slice());
        Err(Rejected::Outlier {
            sensor,
            distance: nis.sqrt(),
            gate: limit.sqrt(),
        })
    }

    /// `true` when the source's run of outliers, all pointing the same way, is long enough for it
    /// to be believed over the filter (the run then starts over).
    fn run_complete(&mut self, sensor: Sensor) -> bool {
        let run = self.outliers_in_a_row.get_mut(sensor);
        if run.count < self.settings.outlier_reinit_count {
            return false;
        }
        run.count = 0;
        let n = self.restarts.get_mut(sensor);
        *n = n.saturating_add(1);
        true
    }

    /// Restarts the states a persistently disagreeing source measures from its sample: the filter,
    /// not the sensor, is taken to be wrong (e.g. after ArduSub's EKF reset its origin).
    fn reinitialise_from(&mut self, m: &Measurement) {
        tracing::warn!(
            "estimate: {} disagreed with the filter {} times in a row; its states restart from it",
            m.sensor(),
            self.settings.outlier_reinit_count
        );
        match *m {
            Measurement::Depth { pressure_pa, .. } => {
                if let Some(p0_pa) = self.surface.known_pa() {
                    let z_m = self.depth_m(pressure_pa, p0_pa);
                    let var = self.depth_variance_m2();
                    self.ekf.reinitialise(idx::Z, &[z_m], var);
                }
            }
            Measurement::LocalPosition {
                pos_ned_m,
                vel_ned_m_s,
                ..
            } => {
                self.anchor_local_position(&pos_ned_m);
                let x = &self.ekf.x;
                let r = model::rotation_zyx(x[idx::PHI], x[idx::THETA], x[idx::PSI]);
                let v_body = r.transpose() * Vector3::from(vel_ned_m_s);
                let var = self.settings.local_velocity_std_m_s.powi(2);
                self.ekf.reinitialise(idx::U, v_body.as_slice(), var);
            }
            Measurement::DvlDelta {
                dt_s, delta_body_m, ..
            } => {
                let omega = self.ekf.x.fixed_rows::<3>(idx::P).into_owned();
                let lever_m = Vector3::from(self.settings.dvl_lever_arm_m);
                let v_body = Vector3::from(delta_body_m) / dt_s - omega.cross(&lever_m);
                let var = self.settings.dvl_velocity_std_m_s.powi(2);
                self.ekf.reinitialise(idx::U, v_body.as_slice(), var);
            }
            Measurement::Attitude { .. } | Measurement::Altitude { .. } => {}
        }
    }

    /// ATTITUDE: φ θ ψ and p q r measured directly; angle innovations on the circle. Not gated:
    /// it is ArduSub's own attitude solution and the one source nothing else can replace.
    fn fuse_attitude(&mut self, rpy_rad: &[f64; 3], pqr_rad_s: &[f64; 3]) -> Result<(), Rejected> {
        let x = &self.ekf.x;
        let mut y = SVector::<f64, 6>::zeros();
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for k in 0..3 {
            y[k] = model::wrap_pi(rpy_rad[k] - x[idx::PHI + k]);
            h[(k, idx::PHI + k)] = 1.0;
            y[3 + k] = pqr_rad_s[k] - x[idx::P + k];
            h[(3 + k, idx::P + k)] = 1.0;
        }
        let a = self.settings.attitude_std_rad.powi(2);
        let w = self.settings.rate_std_rad_s.powi(2);
        let r_var = SVector::<f64, 6>::new(a, a, a, w, w, w);
        if let Some(nis) = self.ekf.nis(&y, &h, &r_var) {
            self.innovations.attitude.push(nis);
        }
        self.correct(Sensor::Attitude, &y, &h, &r_var)
    }

    /// z = (p − p₀)/(ρ g) with this estimator's water.
    fn depth_m(&self, pressure_pa: f64, p0_pa: f64) -> f64 {
        depth::depth_from_pressure_m(
            pressure_pa,
            p0_pa,
            self.settings.water_density_kg_m3,
            self.settings.gravity_m_s2,
        )
    }

    /// The depth sensor's pressure noise in use (Pa): the configured figure, or with
    /// `pressure_noise_adaptive` the measured one within [`pressure_std_pa`, `pressure_std_max_pa`]
    /// (the upper bound until it is measured).
    pub fn pressure_std_pa(&self) -> f64 {
        let s = &self.settings;
        if !s.pressure_noise_adaptive {
            return s.pressure_std_pa;
        }
        self.pressure_noise
            .sigma()
            .map_or(s.pressure_std_max_pa, |measured| {
                measured.clamp(s.pressure_std_pa, s.pressure_std_max_pa)
            })
    }

    /// Depth noise variance (σ_p / (ρ g))² (m²).
    fn depth_variance_m2(&self) -> f64 {
        let rho_g = self.settings.water_density_kg_m3 * self.settings.gravity_m_s2;
        (self.pressure_std_pa() / rho_g).powi(2)
    }

    /// Depth: z = (p − p₀)/(ρ g); while p₀ is being calibrated the sample only feeds the calibration.
    fn fuse_pressure(&mut self, pressure_pa: f64, t_s: f64) -> Result<(), Rejected> {
        self.pressure_noise.push(pressure_pa, t_s);
        self.surface.calibrate(pressure_pa, &self.settings)?;
        let Some(p0_pa) = self.surface.known_pa() else {
            return Ok(());
        };
        self.last_pressure_pa = Some(pressure_pa);
        let mut h = SMatrix::<f64, 1, 12>::zeros();
        h[idx::Z] = 1.0;
        let y = SVector::<f64, 1>::new(self.depth_m(pressure_pa, p0_pa) - self.ekf.x[idx::Z]);
        let r_var = SVector::<f64, 1>::new(self.depth_variance_m2());
        self.gate(Sensor::Depth, |i| &mut i.depth, &y, &h, &r_var)?;
        self.correct(Sensor::Depth, &y, &h, &r_var)
    }

    /// x, y := the fix, uncorrelated, in ArduSub's frame.
    fn anchor_local_position(&mut self, pos_ned_m: &[f64; 3]) {
        let var = self.settings.local_position_std_m.powi(2);
        self.ekf.reinitialise(idx::X, &pos_ned_m[..2], var);
        self.frame = HorizontalFrame::LocalPosition;
        self.xy_resets = self.xy_resets.saturating_add(1);
    }

    /// Innovation, Jacobian and noise of a horizontal fix.
    fn position_model(
        &self,
        pos_ned_m: &[f64; 3],
    ) -> (SVector<f64, 2>, SMatrix<f64, 2, 12>, SVector<f64, 2>) {
        let x = &self.ekf.x;
        let y = SVector::<f64, 2>::new(pos_ned_m[0] - x[idx::X], pos_ned_m[1] - x[idx::Y]);
        let mut h = SMatrix::<f64, 2, 12>::zeros();
        h[(0, idx::X)] = 1.0;
        h[(1, idx::Y)] = 1.0;
        let r_var = SVector::<f64, 2>::repeat(self.settings.local_position_std_m.powi(2));
        (y, h, r_var)
    }

    /// Innovation, Jacobian and noise of a NED velocity: h = R_zyx(Θ) v, ∂h/∂v = R, ∂h/∂Θ = (∂R/∂Θ) v.
    fn ned_velocity_model(
        &self,
        vel_ned_m_s: &[f64; 3],
    ) -> (SVector<f64, 3>, SMatrix<f64, 3, 12>, SVector<f64, 3>) {
        let x = &self.ekf.x;
        let (phi, theta, psi) = (x[idx::PHI], x[idx::THETA], x[idx::PSI]);
        let v = x.fixed_rows::<3>(idx::U).into_owned();
        let r = model::rotation_zyx(phi, theta, psi);
        let d_r = ekf::rotation_zyx_partials(phi, theta, psi);
        let y = Vector3::from(*vel_ned_m_s) - r * v;
        let mut h = SMatrix::<f64, 3, 12>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::U).copy_from(&r);
        for (k, d) in d_r.iter().enumerate() {
            h.fixed_view_mut::<3, 1>(0, idx::PHI + k)
                .copy_from(&(d * v));
        }
        let r_var = SVector::<f64, 3>::repeat(self.settings.local_velocity_std_m_s.powi(2));
        (y, h, r_var)
    }

    /// LOCAL_POSITION_NED: x, y directly (re-anchored when the source was not fresh or the frame is
    /// not yet ArduSub's), then the NED velocity relinearised at the updated state. Both parts are
    /// gated at the prior before anything changes.
    fn fuse_local_position(
        &mut self,
        pos_ned_m: &[f64; 3],
        vel_ned_m_s: &[f64; 3],
        was_fresh: bool,
    ) -> Result<(), Rejected> {
        let anchor = !was_fresh || self.frame != HorizontalFrame::LocalPosition;
        let (y_v, h_v, r_v) = self.ned_velocity_model(vel_ned_m_s);
        self.gate(
            Sensor::LocalPosition,
            |i| &mut i.local_velocity,
            &y_v,
            &h_v,
            &r_v,
        )?;
        if anchor {
            self.anchor_local_position(pos_ned_m);
        } else {
            let (y, h, r_var) = self.position_model(pos_ned_m);
            self.gate(
                Sensor::LocalPosition,
                |i| &mut i.local_position,
                &y,
                &h,
                &r_var,
            )?;
            self.correct(Sensor::LocalPosition, &y, &h, &r_var)?;
        }
        let (y_v, h_v, r_v) = self.ned_velocity_model(vel_ned_m_s);
        self.correct(Sensor::LocalPosition, &y_v, &h_v, &r_v)
    }

    /// DVL: the velocity of the DVL, v + ω × r_dvl, in the body frame; ∂/∂v = I, ∂/∂ω = −[r_dvl]×.
    /// The first accepted sample without any horizontal frame starts dead reckoning from x = y = 0.
    fn fuse_dvl(&mut self, v_dvl_m_s: &Vector3<f64>) -> Result<(), Rejected> {
        let x = &self.ekf.x;
        let lever_m = Vector3::from(self.settings.dvl_lever_arm_m);
        let v = x.fixed_rows::<3>(idx::U).into_owned();
        let omega = x.fixed_rows::<3>(idx::P).into_owned();
        let y = v_dvl_m_s - (v + omega.cross(&lever_m));
        let mut h = SMatrix::<f64, 3, 12>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::U)
            .copy_from(&nalgebra::Matrix3::identity());
        h.fixed_view_mut::<3, 3>(0, idx::P)
            .copy_from(&(-model::smtrx(&lever_m)));
        let r_var = SVector::<f64, 3>::repeat(self.settings.dvl_velocity_std_m_s.powi(2));
        self.gate(Sensor::Dvl, |i| &mut i.dvl, &y, &h, &r_var)?;
        if self.frame == HorizontalFrame::Unknown {
            self.ekf.reinitialise(idx::X, &[0.0, 0.0], 0.0);
            self.frame = HorizontalFrame::DeadReckoning;
            self.xy_resets = self.xy_resets.saturating_add(1);
        }
        self.correct(Sensor::Dvl, &y, &h, &r_var)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_filter_resets_and_invalidates_everything() {
        let mut est = Estimator::new(EstimatorSettings {
            surface_pressure_pa: Some(101_325.0),
            ..Default::default()
        });
        est.update(&Measurement::Attitude {
            t_s: 0.0,
            rpy_rad: [0.0, 0.0, 1.0],
            pqr_rad_s: [0.0; 3],
        })
        .unwrap();
        est.update(&Measurement::Depth {
            t_s: 0.0,
            pressure_pa: 111_000.0,
        })
        .unwrap();
        assert!(est.estimate(0.0).valid.depth());
        // Corrupt the filter as only a bug could; the next step must catch it.
        est.ekf.p[(3, 7)] = f64::NAN;
        est.predict_to(0.05);
        assert_eq!(est.resets(), 1);
        let e = est.estimate(0.05);
        assert_eq!(e.valid, ValidDofs::NONE);
        assert!(e.x.iter().chain(e.variance.iter()).all(|v| v.is_finite()));
        assert_eq!(e.age_s.attitude, None);
        assert_eq!(e.horizontal_frame, HorizontalFrame::Unknown);
        // The sources come back and so does validity (p₀ was kept).
        est.update(&Measurement::Attitude {
            t_s: 0.1,
            rpy_rad: [0.0, 0.0, 1.0],
            pqr_rad_s: [0.0; 3],
        })
        .unwrap();
        est.update(&Measurement::Depth {
            t_s: 0.1,
            pressure_pa: 111_000.0,
        })
        .unwrap();
        let e = est.estimate(0.1);
        assert!(e.valid.depth() && e.valid.attitude());
        assert!((e.eta()[5] - 1.0).abs() < 1e-3);
    }

    #[test]
    fn try_new_refuses_bad_settings() {
        let bad = EstimatorSettings {
            gravity_m_s2: 0.0,
            ..Default::default()
        };
        assert!(Estimator::try_new(bad)
            .unwrap_err()
            .contains("gravity_m_s2"));
    }
}
