//! The standard normal distribution Φ and density φ, which every edge model evaluates a few
//! hundred thousand times a tag: read from a table by cubic interpolation where they are not yet
//! 0 or 1, exactly (libm) beyond.
//!
//! Why a table: an exponential and a rational approximation per call were a third of a fit's
//! time; four table points and a dozen multiplies are a fraction of that, and the table, built
//! from libm's erfc, is closer to Φ (1e-8) than the Abramowitz & Stegun formula it replaced
//! (1.5e-7).

use std::sync::LazyLock;

/// The table's half-width in z: beyond it Φ is within 1e-9 of 0 or 1.
const Z_TABLE: f64 = 6.0;
/// Points per unit of z: four-point Lagrange interpolation is then within 0.023·h⁴·max|Φ⁗| =
/// 0.023·h⁴·0.56 ≈ 1.2e-8 of Φ and 0.023·h⁴·1.2 ≈ 2.6e-8 of φ.
const PER_UNIT: f64 = 32.0;
const INTERVALS: usize = (2.0 * Z_TABLE * PER_UNIT) as usize;

/// (Φ, φ) at z = −Z_TABLE + (j − 1)/PER_UNIT for j = 0 ..= INTERVALS + 2: one point beyond each
/// end, for the interpolation's outer neighbours.
static TABLE: LazyLock<Vec<[f64; 2]>> = LazyLock::new(|| {
    (0..INTERVALS + 3)
        .map(|j| exact(-Z_TABLE + (j as f64 - 1.0) / PER_UNIT))
        .collect()
});

/// Φ and φ from libm.
fn exact(z: f64) -> [f64; 2] {
    let pdf =
        (-0.5 * z * z).exp() * (0.5 * std::f64::consts::FRAC_2_SQRT_PI / std::f64::consts::SQRT_2);
    [0.5 * libm::erfc(-z / std::f64::consts::SQRT_2), pdf]
}

/// The standard normal's distribution and density at z.
#[inline]
pub(crate) fn normal_cdf_pdf(z: f64) -> (f64, f64) {
    if z.is_nan() || z.abs() >= Z_TABLE {
        let [c, f] = exact(z);
        return (c, f);
    }
    let u = (z + Z_TABLE) * PER_UNIT;
    // Through i32: the saturating conversion to usize costs several times as much.
    let i = (u as i32 as usize).min(INTERVALS - 1);
    let f = u - i as f64;
    // Lagrange weights of the points at −1, 0, 1, 2 from i.
    let (fm1, fm2, fp1) = (f - 1.0, f - 2.0, f + 1.0);
    let w = [
        -f * fm1 * fm2 * (1.0 / 6.0),
        fp1 * fm1 * fm2 * 0.5,
        -fp1 * f * fm2 * 0.5,
        fp1 * f * fm1 * (1.0 / 6.0),
    ];
    let p = &TABLE[i..i + 4];
    let (mut c, mut d) = (0.0, 0.0);
    for (q, wk) in p.iter().zip(w) {
        c += wk * q[0];
        d += wk * q[1];
    }
    (c, d)
}

/// Beyond this many σ the fits take a step as exactly 0 or 1: Φ(−6) ≈ 1e-9, a ten-millionth of a
/// grey level. Most pixels of an edge's window are that far from at least one of the model's
/// steps, which is not computed there.
pub(crate) const CUTOFF_SIGMAS: f64 = 6.0;

/// [`normal_cdf_pdf`] with the far tails (|z| > [`CUTOFF_SIGMAS`]) taken as exactly 0 and 1.
#[inline]
pub(crate) fn normal_cdf_pdf_cut(z: f64) -> (f64, f64) {
    if z > CUTOFF_SIGMAS {
        (1.0, 0.0)
    } else if z < -CUTOFF_SIGMAS {
        (0.0, 0.0)
    } else {
        normal_cdf_pdf(z)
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
        assert!(worst[0] < 3e-8, "Φ off by {:e}", worst[0]);
        assert!(worst[1] < 5e-8, "φ off by {:e}", worst[1]);
        println!("Φ within {:e}, φ within {:e} of libm", worst[0], worst[1]);
    }
}
