//! The χ² distribution for the small degrees of freedom of a measurement (1..=6): its upper tail and
//! quantiles, for the innovation gate and the consistency statistics.
//!
//! For integer k the regularised upper incomplete gamma function Q(k/2, x/2) has closed forms:
//! even k: e^(−x/2) Σ_{j<k/2} (x/2)^j / j!; odd k: erfc(√(x/2)) + e^(−x/2) Σ_{j<(k−1)/2} (x/2)^(j+½) / Γ(j+3/2).
//! Quantiles are found by bisection at construction time, never in the filter step.

/// Largest degree of freedom handled (ATTITUDE has six components).
pub const DOF_MAX: usize = 6;

/// erfc(x) by the Chebyshev fit of Numerical Recipes (`erfcc`), fractional error below 1.2e-7 everywhere:
/// enough for a gate threshold, and free of cancellation in the far tail where the gate lives.
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// P(χ²_k > x), the upper tail for `dof` = k in 1..=[`DOF_MAX`].
pub fn upper_tail(dof: usize, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let h = x / 2.0;
    let e = (-h).exp();
    if dof % 2 == 0 {
        let (mut term, mut sum) = (1.0, 1.0);
        for j in 1..dof / 2 {
            term *= h / j as f64;
            sum += term;
        }
        e * sum
    } else {
        // Γ(3/2) = √π / 2; each further term multiplies by h / (j + ½).
        let mut term = h.sqrt() / (std::f64::consts::PI.sqrt() / 2.0);
        let mut sum = 0.0;
        for j in 0..(dof - 1) / 2 {
            if j > 0 {
                term *= h / (j as f64 + 0.5);
            }
            sum += term;
        }
        erfc(h.sqrt()) + e * sum
    }
}

/// The x with P(χ²_k > x) = `tail` (e.g. 0.01 for the 99 % point), `dof` in 1..=[`DOF_MAX`] and
/// `tail` in (0, 1).
pub fn quantile_upper(dof: usize, tail: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 1.0);
    while upper_tail(dof, hi) > tail {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if upper_tail(dof, mid) > tail {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Two-sided tail of a standard normal beyond ±`sigma`: what an n-σ gate means in one dimension.
pub fn normal_two_sided_tail(sigma: f64) -> f64 {
    erfc(sigma / std::f64::consts::SQRT_2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_the_tables() {
        // 99 % points of χ² (Abramowitz & Stegun table 26.8).
        let table = [6.635, 9.210, 11.345, 13.277, 15.086, 16.812];
        for (k, &x) in table.iter().enumerate() {
            let q = quantile_upper(k + 1, 0.01);
            assert!((q - x).abs() < 2e-3, "dof {}: {q} vs {x}", k + 1);
        }
        // 5 σ two-sided in 1-D is 25 in χ²₁ by definition; 2 dof has the closed form −2 ln p.
        let p = normal_two_sided_tail(5.0);
        assert!((p - 5.733e-7).abs() < 1e-9, "{p}");
        assert!((quantile_upper(1, p) - 25.0).abs() < 1e-3);
        assert!((quantile_upper(2, p) + 2.0 * p.ln()).abs() < 1e-6);
    }
}
