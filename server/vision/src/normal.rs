//! The standard normal distribution Φ and density φ, which every edge model evaluates a few
//! hundred thousand times a tag: read from a table by cubic interpolation within
//! [`CUTOFF_SIGMAS`], exactly 0 or 1 (and 0) beyond.
//!
//! Why a table: an exponential and a rational approximation per call were a third of a fit's
//! time; four table points and a dozen multiplies are a fraction of that, and the table, built
//! from libm's erfc, is closer to Φ (1e-8) than the Abramowitz & Stegun formula it replaced
//! (1.5e-7).

use std::sync::LazyLock;

use crate::lagrange_table::LagrangeTable;

/// Beyond this many σ the fits take a step as exactly 0 or 1: Φ(−6) ≈ 1e-9, a ten-millionth of a
/// grey level. Most pixels of an edge's window are that far from at least one of the model's
/// steps, which is not computed there.
pub(crate) const CUTOFF_SIGMAS: f64 = 6.0;
/// Points per unit of z: four-point Lagrange interpolation is then within 0.023·h⁴·max|Φ⁗| =
/// 0.023·h⁴·0.56 ≈ 1.2e-8 of Φ and 0.023·h⁴·1.2 ≈ 2.6e-8 of φ.
const PER_UNIT: f64 = 32.0;

/// (Φ, φ) over [−CUTOFF_SIGMAS, CUTOFF_SIGMAS].
static TABLE: LazyLock<LagrangeTable<2>> = LazyLock::new(|| {
    LagrangeTable::new(
        -CUTOFF_SIGMAS,
        CUTOFF_SIGMAS,
        (2.0 * CUTOFF_SIGMAS * PER_UNIT) as usize,
        exact,
    )
});

/// Φ and φ from libm.
fn exact(z: f64) -> [f64; 2] {
    let pdf =
        (-0.5 * z * z).exp() * (0.5 * std::f64::consts::FRAC_2_SQRT_PI / std::f64::consts::SQRT_2);
    [0.5 * libm::erfc(-z / std::f64::consts::SQRT_2), pdf]
}

/// The standard normal's distribution and density at z; NaN for NaN.
#[inline]
pub(crate) fn normal_cdf_pdf(z: f64) -> (f64, f64) {
    if z > CUTOFF_SIGMAS {
        (1.0, 0.0)
    } else if z < -CUTOFF_SIGMAS {
        (0.0, 0.0)
    } else if z.is_nan() {
        (f64::NAN, f64::NAN)
    } else {
        let [c, f] = TABLE.at(z);
        (c, f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_distribution_matches_libm() {
        let mut worst = [0.0_f64; 2];
        for i in -9000..=9000 {
            // Steps that fall at every phase of the table, and past its ends.
            let z = i as f64 * 0.000_913_7;
            let (c, f) = normal_cdf_pdf(z);
            let [ec, ef] = exact(z);
            worst[0] = worst[0].max((c - ec).abs());
            worst[1] = worst[1].max((f - ef).abs());
        }
        // Past ±6 the table's 0 and 1 are Φ's to 1e-9, φ's 0 to 6.1e-9.
        assert!(worst[0] < 3e-8, "Φ off by {:e}", worst[0]);
        assert!(worst[1] < 5e-8, "φ off by {:e}", worst[1]);
        assert!(normal_cdf_pdf(f64::NAN).0.is_nan());
        println!("Φ within {:e}, φ within {:e} of libm", worst[0], worst[1]);
    }
}
