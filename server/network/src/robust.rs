//! Robust losses for the bundle adjustment: what a corner's whitened residual costs.
//!
//! A loss ρ acts on s² = ‖r‖²/σ_u², the squared length of one corner's 2-D residual in units of
//! the pixel noise (so one corner counts as one "measurement": a detector error moves a corner,
//! not one of its coordinates). The solver minimises Σ ρ(s²) by iteratively reweighted least
//! squares: each corner's rows of J and r are weighted by w = ρ'(s²), which makes the weighted
//! Gauss–Newton gradient the exact gradient of Σ ρ / 2.
//!
//! Why Huber with k = 3 by default, not the textbook 1.345: 1.345 is the 95 %-efficiency constant
//! for a *one*-dimensional Gaussian residual. Our s is the length of a 2-D Gaussian vector
//! (Rayleigh distributed), for which P(s > 1.345) = e^{−1.345²/2} = 40 %: it would down-weight
//! four in ten good corners, lose precision and — worse here — leave the estimate's scatter
//! larger than the least-squares covariance we report. With k = 3, P(s > 3) = e^{−4.5} = 1.1 %
//! of good corners are touched, and only slightly, while a gross error (a 20 px shift is 100σ)
//! pulls on the solution like a 3σ residual instead of a 100σ one, so it stays visible to the χ²
//! gate that then removes it. Huber is convex, so it adds no local minima; Cauchy (redescending)
//! is there for data with many gross errors, at the price of non-convexity.

/// Default Huber threshold, in units of σ_u on a corner's residual length (see the module docs).
pub const DEFAULT_HUBER_K: f64 = 3.0;

/// A loss on a corner's squared whitened residual length s².
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Loss {
    /// Plain least squares, ρ(s²) = s².
    Squared,
    /// ρ = s² for s ≤ k, 2ks − k² beyond: quadratic near zero, linear in the tails.
    Huber { k: f64 },
    /// ρ = k² ln(1 + s²/k²): the influence of a residual falls off beyond k.
    Cauchy { k: f64 },
}

impl Default for Loss {
    fn default() -> Self {
        Loss::Huber { k: DEFAULT_HUBER_K }
    }
}

impl Loss {
    /// ρ(s²). Equal to s² to second order at 0 for every loss, so costs are comparable.
    pub fn rho(&self, s2: f64) -> f64 {
        match *self {
            Loss::Squared => s2,
            Loss::Huber { k } => {
                if s2 <= k * k {
                    s2
                } else {
                    2.0 * k * s2.sqrt() - k * k
                }
            }
            Loss::Cauchy { k } => k * k * (s2 / (k * k)).ln_1p(),
        }
    }

    /// The IRLS weight w = dρ/d(s²), in (0, 1].
    pub fn weight(&self, s2: f64) -> f64 {
        match *self {
            Loss::Squared => 1.0,
            Loss::Huber { k } => {
                if s2 <= k * k {
                    1.0
                } else {
                    k / s2.sqrt()
                }
            }
            Loss::Cauchy { k } => 1.0 / (1.0 + s2 / (k * k)),
        }
    }

    /// The loss's threshold, if it has one, for validation.
    pub(crate) fn scale(&self) -> Option<f64> {
        match *self {
            Loss::Squared => None,
            Loss::Huber { k } | Loss::Cauchy { k } => Some(k),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_the_derivative_of_rho() {
        for loss in [
            Loss::Squared,
            Loss::Huber { k: 3.0 },
            Loss::Cauchy { k: 2.0 },
        ] {
            for &s2 in &[0.01, 1.0, 8.0, 9.5, 100.0, 1e4] {
                let h = 1e-6 * s2;
                let numeric = (loss.rho(s2 + h) - loss.rho(s2 - h)) / (2.0 * h);
                let w = loss.weight(s2);
                assert!((numeric - w).abs() < 1e-7, "{loss:?} {s2}: {numeric} {w}");
                assert!(w > 0.0 && w <= 1.0);
            }
        }
    }

    #[test]
    fn losses_agree_with_least_squares_near_zero_and_are_continuous_at_k() {
        let huber = Loss::Huber { k: 3.0 };
        assert_eq!(huber.rho(4.0), 4.0);
        assert!((huber.rho(9.0 + 1e-12) - 9.0).abs() < 1e-9);
        let cauchy = Loss::Cauchy { k: 3.0 };
        assert!((cauchy.rho(1e-4) - 1e-4).abs() < 1e-8);
        // A 100σ corner costs 2·3·100 − 9 under Huber instead of 10⁴.
        assert!((huber.rho(1e4) - 591.0).abs() < 1e-9);
    }
}
