//! The χ² distribution: its CDF and quantiles, for the bundle adjustment's outlier gate (a tag
//! observation's 8 whitened residuals against a quantile of χ²(8)) and for consistency tests
//! (NEES against χ²(k·N)/N).
//!
//! The CDF is the regularised lower incomplete gamma function P(k/2, x/2), by its power series
//! below x/2 < k/2 + 1 and by Lentz's continued fraction for the upper tail above (Numerical
//! Recipes §6.2), both to ~1e-15. The quantile is found by bisection: it needs no derivative,
//! cannot diverge, and 200 halvings of a bracket reach the last bit; a gate threshold is computed
//! once per solve, so the microseconds do not matter.

/// Lanczos approximation of ln Γ(x) for x > 0 (g = 7, 9 terms; relative error ~1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut sum = C[0];
    for (i, c) in C.iter().enumerate().skip(1) {
        sum += c / (x + i as f64);
    }
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

/// Regularised lower incomplete gamma P(a, x) for a > 0, x ≥ 0.
fn lower_gamma_regularised(a: f64, x: f64) -> f64 {
    let (p, _) = incomplete_gamma_regularised(a, x);
    p
}

/// (P(a, x), Q(a, x)) = (lower, upper) regularised incomplete gamma, each computed directly in
/// its own range so that a far tail keeps its digits (Q ≈ 1e-100 is not 1 − 1).
fn incomplete_gamma_regularised(a: f64, x: f64) -> (f64, f64) {
    if x <= 0.0 {
        return (0.0, 1.0);
    }
    let log_prefactor = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        // Σ xⁿ / (a (a+1) … (a+n)), terms decreasing since x < a + 1.
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut n = a;
        for _ in 0..10_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        let p = (sum * log_prefactor.exp()).min(1.0);
        (p, 1.0 - p)
    } else {
        // Q(a, x) by the modified Lentz continued fraction.
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        let q = (log_prefactor.exp() * h).clamp(0.0, 1.0);
        (1.0 - q, q)
    }
}

/// P(X ≤ x) for X ~ χ²(dof); 0 for x ≤ 0. `dof` must be positive.
pub fn chi_square_cdf(dof: f64, x: f64) -> f64 {
    if x.is_nan() || dof.is_nan() || dof <= 0.0 {
        return f64::NAN;
    }
    if x == f64::INFINITY {
        return 1.0;
    }
    lower_gamma_regularised(0.5 * dof, 0.5 * x)
}

/// P(X ≥ x) for X ~ χ²(dof), accurate far into the tail (a p-value); 1 for x ≤ 0.
pub fn chi_square_sf(dof: f64, x: f64) -> f64 {
    if x.is_nan() || dof.is_nan() || dof <= 0.0 {
        return f64::NAN;
    }
    if x == f64::INFINITY {
        return 0.0;
    }
    incomplete_gamma_regularised(0.5 * dof, 0.5 * x).1
}

/// The x with P(X ≤ x) = p for X ~ χ²(dof); NaN unless 0 < p < 1 and dof > 0.
pub fn chi_square_quantile(dof: f64, p: f64) -> f64 {
    if !(p > 0.0 && p < 1.0 && dof > 0.0 && dof.is_finite()) {
        return f64::NAN;
    }
    // Bracket: the quantile is below dof + a few standard deviations; widen until it is.
    let mut hi = dof.max(1.0);
    while chi_square_cdf(dof, hi) < p {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if chi_square_cdf(dof, mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_published_tables() {
        // (dof, p, quantile) computed with mpmath at 30 digits.
        let table = [
            (1.0, 0.95, 3.841_458_821),
            (2.0, 0.5, 1.386_294_361),
            (3.0, 0.95, 7.814_727_903),
            (6.0, 0.99999, 33.107_056_82),
            (8.0, 0.999, 26.124_481_56),
            (8.0, 0.99, 20.090_235_03),
            (1500.0, 0.025, 1_394.555_031),
            (1500.0, 0.975, 1_609.233_218),
        ];
        for (dof, p, expected) in table {
            let q = chi_square_quantile(dof, p);
            assert!(
                ((q - expected) / expected).abs() < 1e-8,
                "χ²({dof}) {p}: {q} vs {expected}"
            );
        }
    }

    #[test]
    fn cdf_has_the_closed_form_for_even_degrees_of_freedom() {
        // χ²(2m): P = 1 − e^{−x/2} Σ_{j<m} (x/2)^j / j!.
        for m in 1..6 {
            for &x in &[0.1, 1.0, 4.0, 12.0, 40.0] {
                let h: f64 = 0.5 * x;
                let mut term = 1.0;
                let mut sum = 0.0;
                for j in 0..m {
                    if j > 0 {
                        term *= h / j as f64;
                    }
                    sum += term;
                }
                let expected = 1.0 - (-h).exp() * sum;
                let got = chi_square_cdf(2.0 * m as f64, x);
                assert!((got - expected).abs() < 1e-14, "{m} {x}: {got} {expected}");
            }
        }
    }

    #[test]
    fn the_upper_tail_keeps_its_digits_far_out() {
        // χ²(2): P(X ≥ x) = e^{−x/2}, also where 1 − CDF is 0.
        for x in [0.5f64, 3.0, 80.0, 400.0, 1400.0] {
            let expected = (-0.5 * x).exp();
            let got = chi_square_sf(2.0, x);
            assert!(
                (got - expected).abs() <= 1e-12 * expected,
                "{x}: {got:e} vs {expected:e}"
            );
        }
        assert!((chi_square_sf(3.0, 2.0) + chi_square_cdf(3.0, 2.0) - 1.0).abs() < 1e-15);
        assert_eq!(chi_square_sf(3.0, -1.0), 1.0);
        assert_eq!(chi_square_sf(3.0, f64::INFINITY), 0.0);
    }

    #[test]
    fn invalid_arguments_give_nan() {
        assert!(chi_square_quantile(8.0, 1.0).is_nan());
        assert!(chi_square_quantile(8.0, 0.0).is_nan());
        assert!(chi_square_quantile(0.0, 0.5).is_nan());
        assert!(chi_square_cdf(-1.0, 2.0).is_nan());
        assert_eq!(chi_square_cdf(3.0, -1.0), 0.0);
    }
}
