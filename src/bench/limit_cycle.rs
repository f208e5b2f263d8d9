//! The limit-cycle detector: is there a persistent oscillation in the last half of a run?
//!
//! A signal (a position error component, the yaw error, or one thruster's commanded force), sampled
//! evenly, is judged over the last half of the run with its mean removed. It limit-cycles when
//!
//! 1. its amplitude, √2 × its RMS (a sinusoid's peak), exceeds the signal's noise floor (what sensor
//!    noise alone makes it move: `[metrics] limit_cycle_floor_*` in bench.toml),
//! 2. it persists: the amplitude of the window's second half is at least half that of its first half
//!    (a transient still dying away is not a limit cycle), and
//! 3. its normalised autocorrelation ρ(τ) = Σ x_t x_{t+τ} / √(Σ x_t² · Σ x_{t+τ}²) (over the
//!    overlapping samples) has a local maximum above `min_correlation` (0.5) at a lag τ within
//!    [`min_lag_s`, `max_lag_s`] (0.3 … 10 s) that comes after ρ first fell below zero; the first such
//!    peak is the oscillation's period, and
//! 4. it repeats: ρ peaks above `min_correlation` again at twice that lag (within a quarter period;
//!    a lag the window cannot hold with a quarter of its samples overlapping does not count).
//!
//! The zero crossing before the peak is what tells an oscillation from a slow drift (a drift keeps
//! ρ > 0 at every short lag, without a peak); white noise has |ρ| ≈ 1/√N at every lag. The second
//! peak is what tells a cycle from a lightly damped mode that coloured noise keeps ringing: a
//! periodic signal's autocorrelation peaks as high at every multiple of its period, a noise-driven
//! resonance's decays (ρ(2τ) ≈ ρ(τ)² for a second-order one), and over a window of three or four
//! periods one peak above 0.5 happens by chance. On the robustness grid the estimator's coloured
//! position error (ArduSub's 5 cm LOCAL_POSITION_NED fused with the DVL) made such a peak in sway at
//! 8.5 s in one noise seed of four, with both controllers, and in none of the others. A chatter faster
//! than `min_lag_s` (e.g. at the sampling rate) is not a limit cycle by this definition; it shows up in
//! the PWM variation instead.

/// A limit cycle's amplitude over the second half of the window is at least this × the first half's.
const PERSISTENCE: f64 = 0.5;

/// The detector's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitCycleSettings {
    pub min_correlation: f64,
    pub min_lag_s: f64,
    pub max_lag_s: f64,
}

impl Default for LimitCycleSettings {
    fn default() -> Self {
        Self {
            min_correlation: 0.5,
            min_lag_s: 0.3,
            max_lag_s: 10.0,
        }
    }
}

/// An oscillation found in one signal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Oscillation {
    /// Lag of the autocorrelation peak (s).
    pub period_s: f64,
    /// ρ at that lag.
    pub correlation: f64,
    /// √2 × RMS about the mean (the signal's unit).
    pub amplitude: f64,
}

/// √2 × the RMS of `x` about its mean.
pub fn amplitude(x: &[f64]) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64;
    (2.0 * var).sqrt()
}

/// ρ(lag) of the mean-removed `x` (see the module doc); 0 when a segment is flat.
fn correlation(x: &[f64], lag: usize) -> f64 {
    let n = x.len() - lag;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for t in 0..n {
        let (a, b) = (x[t], x[t + lag]);
        sxy += a * b;
        sxx += a * a;
        syy += b * b;
    }
    let d = (sxx * syy).sqrt();
    if d > 0.0 {
        sxy / d
    } else {
        0.0
    }
}

/// The oscillation in `x` (sampled every `dt_s`) if it has one above `floor` (see the module doc).
/// `x` is the whole window to judge (the caller takes the last half of the run).
pub fn detect(x: &[f64], dt_s: f64, floor: f64, s: &LimitCycleSettings) -> Option<Oscillation> {
    let amp = amplitude(x);
    if x.len() < 8 || amp <= floor || dt_s <= 0.0 {
        return None;
    }
    let (early, late) = x.split_at(x.len() / 2);
    if amplitude(late) < PERSISTENCE * amplitude(early) {
        return None;
    }
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let y: Vec<f64> = x.iter().map(|v| v - mean).collect();
    let lag_lo = ((s.min_lag_s / dt_s).ceil() as usize).max(1);
    // At least a quarter of the window must overlap, or ρ rests on too few samples.
    let lag_hi = ((s.max_lag_s / dt_s).floor() as usize).min(y.len() * 3 / 4);
    if lag_hi <= lag_lo {
        return None;
    }
    // The second multiple of a period up to lag_hi must fit too (its last quarter period included).
    let rho_hi = (2 * lag_hi + lag_hi / 4 + 1).min(y.len() * 3 / 4);
    let rho: Vec<f64> = (0..=rho_hi + 1)
        .map(|l| if l < y.len() { correlation(&y, l) } else { 0.0 })
        .collect();
    let first_negative = rho.iter().position(|r| *r < 0.0)?;
    let is_peak =
        |l: usize| rho[l] >= rho[l - 1] && rho[l] >= rho[l + 1] && rho[l] > s.min_correlation;
    // The first peak above the threshold is the fundamental (its multiples peak as high).
    let l = (lag_lo.max(first_negative + 1)..=lag_hi).find(|&l| is_peak(l))?;
    let repeats = (2 * l - l / 4..=(2 * l + l / 4).min(rho_hi)).any(is_peak);
    repeats.then(|| Oscillation {
        period_s: l as f64 * dt_s,
        correlation: rho[l],
        amplitude: amp,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn a_sinusoid_is_found_at_its_period_and_white_noise_is_not() {
        let dt = 0.05;
        let s = LimitCycleSettings::default();
        let sine: Vec<f64> = (0..600)
            .map(|k| 0.1 * (2.0 * std::f64::consts::PI * 0.5 * k as f64 * dt).sin())
            .collect();
        let o = detect(&sine, dt, 0.01, &s).expect("a 0.5 Hz sinusoid");
        assert!((o.period_s - 2.0).abs() < 1e-9, "{o:?}");
        assert!((o.amplitude - 0.1).abs() < 1e-3);
        // Below the floor it does not count.
        assert!(detect(&sine, dt, 0.2, &s).is_none());
        let mut rng = StdRng::seed_from_u64(3);
        let n = Normal::new(0.0, 1.0).unwrap();
        let noise: Vec<f64> = (0..600).map(|_| n.sample(&mut rng)).collect();
        assert!(detect(&noise, dt, 0.01, &s).is_none());
        // A decaying oscillation (halving every 5 s) is a transient, not a limit cycle.
        let decaying: Vec<f64> = (0..600)
            .map(|k| {
                let t = k as f64 * dt;
                0.1 * (-t * std::f64::consts::LN_2 / 5.0).exp()
                    * (2.0 * std::f64::consts::PI * 0.5 * t).sin()
            })
            .collect();
        assert!(detect(&decaying, dt, 0.01, &s).is_none());
        // A slow drift: no zero crossing before a peak.
        let ramp: Vec<f64> = (0..600).map(|k| k as f64 * 1e-3).collect();
        assert!(detect(&ramp, dt, 0.01, &s).is_none());
    }

    /// White noise through a resonance of period 4 s and damping ratio 0.1 (an AR(2) process with
    /// the poles e^{(−ζ ± j√(1−ζ²)) ω Δt}) over a 60 s window: its autocorrelation is
    /// e^{−ζωτ} cos(ωτ), 0.53 at one period, so one peak above 0.5 comes and goes with the noise; at
    /// two periods it is 0.28. The same noise riding on a sinusoid of that period is a cycle in every
    /// seed. (Without the second-peak test the resonance counted in 20 seeds of 40.)
    #[test]
    fn a_resonance_rung_by_noise_is_not_a_limit_cycle_and_a_sinusoid_in_that_noise_is() {
        let dt = 0.05;
        let s = LimitCycleSettings::default();
        let (period_s, zeta, n) = (4.0, 0.1, 1200);
        let w = 2.0 * std::f64::consts::PI / period_s;
        let r = (-zeta * w * dt).exp();
        let a1 = 2.0 * r * (w * dt * (1.0 - zeta * zeta).sqrt()).cos();
        let a2 = -r * r;
        let normal = Normal::new(0.0, 1.0).unwrap();
        let seeds = 40;
        let (mut resonance_flagged, mut sine_flagged) = (0, 0);
        for seed in 0..seeds {
            let mut rng = StdRng::seed_from_u64(seed);
            let mut x = vec![0.0; n + 2000];
            for k in 2..x.len() {
                x[k] = a1 * x[k - 1] + a2 * x[k - 2] + normal.sample(&mut rng);
            }
            let x = &x[2000..];
            let rms = (x.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
            resonance_flagged += detect(x, dt, 0.0, &s).is_some() as usize;
            let sine: Vec<f64> = (0..n)
                .map(|k| 2.0 * rms * (w * k as f64 * dt).sin() + 0.5 * x[k])
                .collect();
            let o = detect(&sine, dt, 0.0, &s);
            sine_flagged += o.is_some_and(|o| (o.period_s - period_s).abs() < 0.2) as usize;
        }
        assert!(
            resonance_flagged <= seeds as usize / 4,
            "{resonance_flagged} of {seeds}"
        );
        assert_eq!(sine_flagged, seeds as usize);
    }
}
