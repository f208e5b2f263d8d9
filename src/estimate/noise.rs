//! The depth sensor's noise, measured from its own readings while the vehicle runs.
//!
//! The pressure noise a vehicle's depth sensor has is not a constant of the design: a Bar30 scatters by
//! ~20 Pa (2 mm of water), ArduSub SITL's second barometer by ~1200 Pa (12 cm), a sensor in a noisy
//! thruster wake or behind a failing cable anywhere in between. A filter that assumes too little noise
//! follows every wiggle into the depth rate (and into the thrusters); one that assumes too much lags.
//! So the variance the filter uses is max(σ_floor, σ̂)², where σ̂ comes from the readings themselves.
//!
//! # Estimator
//! Second differences of consecutive distinct readings, d = p[k] − 2 p[k−1] + p[k−2], cancel the
//! pressure's level and its rate of change; for white noise of standard deviation σ, whatever its
//! distribution, they have variance 6 σ². Over the last [`WINDOW`] readings σ̂² = mean(d²)/6, the mean
//! taken over the d with |d| ≤ [`TRIM_MEDIANS`] × median|d|: a glitch or a step (it shows in three d, far
//! out) is trimmed, while the noise is not (for Gaussian noise the cut is 3.4 σ_d: 0.07 % of the d, 0.6 %
//! of the variance; for SITL's uniform noise nothing). The median alone would be robust too, but
//! its ratio to σ depends on the noise's distribution (27 % apart for Gaussian and uniform). What motion leaves in d is
//! ρ g · z̈ · Δt²: at 1 m/s² and 10 Hz readings about 100 Pa, so below ~60 Pa σ̂ is partly the vehicle
//! itself and the configured floor takes over. Readings further apart than [`MAX_GAP_S`] start the
//! chain of differences afresh (the second difference of a slow stream is mostly motion). A reading
//! repeated bit for bit is the same reading sent twice and is skipped.
//!
//! Fixed-size buffers: nothing allocates per sample.

/// Second differences kept (at 10 Hz readings: the last 6.4 s).
pub const WINDOW: usize = 64;
/// Second differences needed before σ̂ is used (before that, the configured σ alone).
pub const MIN_SAMPLES: usize = 16;
/// Readings further apart than this (s) restart the chain of differences.
pub const MAX_GAP_S: f64 = 0.3;
/// Second differences beyond this many times the median |d| are not noise (trimmed).
pub const TRIM_MEDIANS: f64 = 5.0;

/// Running robust estimate of a sensor's white-noise standard deviation.
#[derive(Debug, Clone)]
pub struct NoiseEstimate {
    /// The two previous readings (value, time s), newest last.
    previous: [Option<(f64, f64)>; 2],
    /// |second differences|, a ring buffer.
    abs_d: [f64; WINDOW],
    len: usize,
    next: usize,
    /// σ̂ after the last sample, once [`MIN_SAMPLES`] are in.
    sigma: Option<f64>,
}

impl Default for NoiseEstimate {
    fn default() -> Self {
        Self {
            previous: [None; 2],
            abs_d: [0.0; WINDOW],
            len: 0,
            next: 0,
            sigma: None,
        }
    }
}

impl NoiseEstimate {
    /// Adds one reading taken at `t_s`. A reading bit-identical to the previous one is the same reading
    /// sent again (ArduSub sends each 10 Hz barometer reading twice at 20 Hz) and is skipped: counted,
    /// its zero differences would pull σ̂ down.
    pub fn push(&mut self, value: f64, t_s: f64) {
        if matches!(self.previous[1], Some((v, _)) if v == value) {
            return;
        }
        if let Some((_, t1)) = self.previous[1] {
            let gap_s = t_s - t1;
            if gap_s.is_nan() || gap_s > MAX_GAP_S {
                self.previous = [None; 2];
            }
        }
        if let [Some((p2, _)), Some((p1, _))] = self.previous {
            self.abs_d[self.next] = (value - 2.0 * p1 + p2).abs();
            self.next = (self.next + 1) % WINDOW;
            self.len = (self.len + 1).min(WINDOW);
            if self.len >= MIN_SAMPLES {
                self.sigma = Some(self.trimmed_sigma());
            }
        }
        self.previous = [self.previous[1], Some((value, t_s))];
    }

    /// σ̂ (units of the readings), once enough readings are in.
    pub fn sigma(&self) -> Option<f64> {
        self.sigma
    }

    fn trimmed_sigma(&self) -> f64 {
        let mut sorted = self.abs_d;
        let window = &mut sorted[..self.len];
        let mid = window.len() / 2;
        let (_, median, _) = window.select_nth_unstable_by(mid, f64::total_cmp);
        let cut = TRIM_MEDIANS * *median;
        let (sum_sq, n) = self.abs_d[..self.len]
            .iter()
            .filter(|d| **d <= cut)
            .fold((0.0, 0usize), |(s, n), d| (s + d * d, n + 1));
        // n ≥ half the window: the median itself is below the cut.
        (sum_sq / (6.0 * n.max(1) as f64)).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic xorshift generator; Box-Muller for Gaussian samples.
    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn gauss(&mut self) -> f64 {
            let u1 = self.uniform().max(1e-300);
            let u2 = self.uniform();
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    #[test]
    fn white_gaussian_noise_on_a_ramp_is_measured_within_fifteen_percent() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut n = NoiseEstimate::default();
        for k in 0..2000 {
            let t = k as f64 * 0.1;
            // A steady descent at 0.3 m/s (2.9 kPa/s) plus 100 Pa of noise: the ramp cancels.
            n.push(101_325.0 + 2_934.0 * t + 100.0 * rng.gauss(), t);
        }
        let s = n.sigma().unwrap_or(0.0);
        assert!((s - 100.0).abs() < 15.0, "σ̂ {s} Pa for σ 100 Pa");
    }

    #[test]
    fn glitches_and_a_step_are_not_noise() {
        let mut rng = Rng(11);
        let mut n = NoiseEstimate::default();
        for k in 0..400 {
            let t = k as f64 * 0.1;
            // 50 Pa of noise, a 1 m (9.8 kPa) glitch every 3 s, and a lasting 1 m step at 20 s.
            let glitch = if k % 30 == 15 { 9_800.0 } else { 0.0 };
            let step = if k >= 200 { 9_800.0 } else { 0.0 };
            n.push(101_325.0 + step + glitch + 50.0 * rng.gauss(), t);
        }
        let s = n.sigma().unwrap_or(0.0);
        assert!((s - 50.0).abs() < 10.0, "σ̂ {s} Pa for σ 50 Pa");
    }

    #[test]
    fn uniform_noise_of_sitl_width_reads_near_its_standard_deviation() {
        // SITL's SIM_BARO_RND: uniform ±2000 Pa, σ = 2000/√3 = 1155 Pa.
        let mut rng = Rng(7);
        let mut n = NoiseEstimate::default();
        for k in 0..2000 {
            n.push(102_000.0 + 4000.0 * (rng.uniform() - 0.5), k as f64 * 0.1);
        }
        let s = n.sigma().unwrap_or(0.0);
        assert!((s - 1155.0).abs() < 0.1 * 1155.0, "σ̂ {s} Pa");
    }

    #[test]
    fn nothing_before_enough_readings_and_a_gap_restarts_the_chain() {
        let mut n = NoiseEstimate::default();
        for k in 0..(MIN_SAMPLES + 1) {
            n.push(if k % 2 == 0 { 0.0 } else { 10.0 }, k as f64 * 0.1);
        }
        assert!(
            n.sigma().is_none(),
            "needs {MIN_SAMPLES} second differences"
        );
        n.push(10.0, 1.7);
        assert!(n.sigma().is_some());
        // A 5 m step across a 2 s gap is not noise: the chain restarts, nothing is added.
        let before = n.sigma();
        n.push(50_000.0, 4.0);
        n.push(50_010.0, 4.1);
        assert_eq!(n.sigma(), before);
    }
}
