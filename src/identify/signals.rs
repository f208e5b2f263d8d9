//! Signal conditioning for the fit: contiguous stretches, the thruster lag, a zero-phase Butterworth
//! low-pass and the central-difference derivative.

/// Index ranges of the stretches of `t_s` without a gap longer than `max_gap_s`.
pub fn stretches(t_s: &[f64], max_gap_s: f64) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for k in 1..=t_s.len() {
        if k == t_s.len() || t_s[k] - t_s[k - 1] > max_gap_s {
            if k > start {
                out.push(start..k);
            }
            start = k;
        }
    }
    out
}

/// The maximal sub-ranges of `range` whose every index satisfies `keep`.
pub fn split_where(
    range: std::ops::Range<usize>,
    keep: impl Fn(usize) -> bool,
) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = None;
    for k in range.clone() {
        match (keep(k), start) {
            (true, None) => start = Some(k),
            (false, Some(s)) => {
                out.push(s..k);
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push(s..range.end);
    }
    out
}

/// Median sample interval (s) of a stretch; `None` for fewer than two samples.
pub fn median_dt_s(t_s: &[f64]) -> Option<f64> {
    let mut dt: Vec<f64> = t_s.windows(2).map(|w| w[1] - w[0]).collect();
    if dt.is_empty() {
        return None;
    }
    dt.sort_by(f64::total_cmp);
    Some(dt[dt.len() / 2])
}

/// First-order lag y' = (x − y)/T, discretised exactly per sample interval (x held over the interval).
pub fn lag(x: &[f64], t_s: &[f64], tc_s: f64) -> Vec<f64> {
    let mut y = Vec::with_capacity(x.len());
    let mut state = x.first().copied().unwrap_or(0.0);
    for k in 0..x.len() {
        if k > 0 && tc_s > 0.0 {
            let alpha = 1.0 - (-(t_s[k] - t_s[k - 1]) / tc_s).exp();
            state += (x[k - 1] - state) * alpha;
        } else if tc_s <= 0.0 {
            state = x[k];
        }
        y.push(state);
    }
    y
}

/// Second-order Butterworth low-pass as (b0, b1, b2, a1, a2), bilinear transform with pre-warping.
fn butterworth2(cutoff_hz: f64, sample_hz: f64) -> [f64; 5] {
    let k = (std::f64::consts::PI * cutoff_hz / sample_hz).tan();
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let norm = 1.0 / (1.0 + k / q + k * k);
    let b0 = k * k * norm;
    [
        b0,
        2.0 * b0,
        b0,
        2.0 * (k * k - 1.0) * norm,
        (1.0 - k / q + k * k) * norm,
    ]
}

/// One pass, transposed direct form II, started in the steady state of the first sample (no start-up
/// transient for a signal that begins away from zero).
fn pass(c: &[f64; 5], x: &[f64]) -> Vec<f64> {
    let [b0, b1, b2, a1, a2] = *c;
    let x0 = x.first().copied().unwrap_or(0.0);
    let mut z1 = (1.0 - b0) * x0;
    let mut z2 = (b2 - a2) * x0;
    x.iter()
        .map(|&xi| {
            let y = b0 * xi + z1;
            z1 = b1 * xi - a1 * y + z2;
            z2 = b2 * xi - a2 * y;
            y
        })
        .collect()
}

/// Zero-phase low-pass: the Butterworth forward, then backward (squared magnitude, no phase lag), on an
/// odd reflection of the ends so the edges do not ring.
pub fn filtfilt(x: &[f64], cutoff_hz: f64, sample_hz: f64) -> Vec<f64> {
    let n = x.len();
    if n < 3 || cutoff_hz >= 0.5 * sample_hz {
        return x.to_vec();
    }
    let c = butterworth2(cutoff_hz, sample_hz);
    let pad = ((sample_hz / cutoff_hz).ceil() as usize).clamp(1, n - 1);
    let mut ext = Vec::with_capacity(n + 2 * pad);
    ext.extend((1..=pad).rev().map(|k| 2.0 * x[0] - x[k]));
    ext.extend_from_slice(x);
    ext.extend((1..=pad).map(|k| 2.0 * x[n - 1] - x[n - 1 - k]));
    let forward = pass(&c, &ext);
    let mut back: Vec<f64> = forward.into_iter().rev().collect();
    back = pass(&c, &back);
    back.reverse();
    back[pad..pad + n].to_vec()
}

/// Central-difference derivative on an uneven time base (one-sided at the ends).
pub fn derivative(x: &[f64], t_s: &[f64]) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|k| {
            let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
            let dt = t_s[b] - t_s[a];
            if dt > 0.0 {
                (x[b] - x[a]) / dt
            } else {
                0.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filtfilt_keeps_a_slow_sine_in_phase_and_removes_fast_noise() {
        let fs = 20.0;
        let t: Vec<f64> = (0..400).map(|k| k as f64 / fs).collect();
        let slow: Vec<f64> = t
            .iter()
            .map(|t| (0.3 * std::f64::consts::TAU * t).sin())
            .collect();
        let noisy: Vec<f64> = slow
            .iter()
            .enumerate()
            .map(|(k, s)| s + if k % 2 == 0 { 0.1 } else { -0.1 })
            .collect();
        let y = filtfilt(&noisy, 1.5, fs);
        let err = y[50..350]
            .iter()
            .zip(&slow[50..350])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 0.01, "{err}");
        let d = derivative(&slow, &t);
        let want = 0.3 * std::f64::consts::TAU * (0.3 * std::f64::consts::TAU * t[100]).cos();
        assert!((d[100] - want).abs() < 0.01);
    }

    #[test]
    fn stretches_split_at_gaps() {
        let t = [0.0, 0.05, 0.1, 2.0, 2.05];
        assert_eq!(stretches(&t, 0.5), vec![0..3, 3..5]);
    }

    #[test]
    fn split_where_keeps_the_runs_that_satisfy_the_predicate() {
        let deep = [false, true, true, false, false, true];
        assert_eq!(split_where(0..6, |k| deep[k]), vec![1..3, 5..6]);
        assert_eq!(split_where(2..5, |k| deep[k]), vec![2..3]);
        assert!(split_where(3..5, |k| deep[k]).is_empty());
    }
}
