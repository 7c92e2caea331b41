//! A [`StepKernel`] tabulated once per fit pass and read by cubic interpolation.
//!
//! Why: within one pass of the pixel-direct edge fit σ is fixed, and without distortion every
//! pixel of an edge's window has the same footprint, so the three steps at each of a thousand or
//! more pixels are the same function of one variable. Evaluated directly that is one to four
//! exponentials a step, the largest share of a fit's time; a table of a few hundred points,
//! built with the same kernel, gives it to a few 1e-7 of the step for a handful of multiplies.

use crate::lagrange_table::{LAGRANGE_ERROR, LagrangeTable};
use crate::pixel_footprint::StepKernel;

/// The interpolation's largest error, as a fraction of the step: a fiftieth of a thousandth of a
/// grey level on a 100-level edge, and the order of the kernel's own error at its hand-over
/// between forms.
const TARGET_ERROR: f64 = 2e-7;
/// The coarsest spacing (px), so the derivatives, interpolated the same way, keep their digits.
const MAX_SPACING_PX: f64 = 0.1;
/// Beyond this many points a table costs more than the passes it serves save: evaluate directly.
const MAX_POINTS: usize = 4096;

/// (F, dF/dx, dF/d ln σ) of a kernel over [−reach, reach], beyond which the step is 0 or 1.
pub(crate) struct StepTable {
    reach: f64,
    table: LagrangeTable<3>,
}

/// Tables' storage a thread keeps: a fit makes one table a pass and holds at most two at once
/// (its own pass's and a trial's), so its passes allocate none once its first two have.
const SPARE_TABLES: usize = 2;

thread_local! {
    static SPARE_POINTS: std::cell::RefCell<Vec<Vec<[f64; 3]>>> =
        const { std::cell::RefCell::new(Vec::new()) };
}

impl StepTable {
    /// The table of `kernel`, or None when it would need more than [`MAX_POINTS`] points (or
    /// the kernel is degenerate).
    pub(crate) fn new(kernel: &StepKernel) -> Option<Self> {
        let reach = kernel.reach();
        let bound = kernel.fourth_derivative_bound();
        if !(bound.is_finite() && bound > 0.0) {
            return None;
        }
        let h = (TARGET_ERROR / (LAGRANGE_ERROR * bound))
            .powf(0.25)
            .min(MAX_SPACING_PX);
        // In f64 first: a trial step of the fit can make σ, and so the reach, enormous.
        let intervals = (2.0 * reach / h).ceil();
        if !(h > 0.0 && intervals >= 1.0 && intervals + 3.0 <= MAX_POINTS as f64) {
            return None;
        }
        let points = SPARE_POINTS.with_borrow_mut(|spare| spare.pop().unwrap_or_default());
        let table = LagrangeTable::new_in(points, -reach, reach, intervals as usize, |x| {
            let (f, dx, ds) = kernel.eval(x);
            [f, dx, ds]
        });
        Some(StepTable { reach, table })
    }

    /// (F, dF/dx, dF/d ln σ) at x, as [`StepKernel::eval`].
    #[inline]
    pub(crate) fn eval(&self, x: f64) -> (f64, f64, f64) {
        if x.abs() >= self.reach {
            return (if x > 0.0 { 1.0 } else { 0.0 }, 0.0, 0.0);
        }
        let [f, dx, ds] = self.table.at(x);
        (f, dx, ds)
    }
}

impl Drop for StepTable {
    fn drop(&mut self) {
        let points = self.table.take_points();
        SPARE_POINTS.with_borrow_mut(|spare| {
            if spare.len() < SPARE_TABLES {
                spare.push(points);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Across the blurs the fit meets (its 0.06 px floor to soft 3 px) and the footprints of an
    /// edge at every angle to the pixel grid, at its ideal scale and magnified or shrunk by a
    /// lens, the table is within a few 1e-7 of the kernel and its derivatives within 1e-5 of
    /// their largest (or 1e-6 of the step).
    #[test]
    fn table_matches_the_kernel() {
        let mut worst: f64 = 0.0;
        for &sigma in &[0.06, 0.1, 0.25, 0.4, 0.7, 1.0, 1.6, 3.0] {
            for &angle in &[0.0_f64, 0.3, 2.0, 8.0, 20.0, 33.0, 45.0] {
                for &scale in &[0.8, 1.0, 1.3] {
                    let (a, b) = (
                        scale * angle.to_radians().cos(),
                        scale * angle.to_radians().sin(),
                    );
                    let kernel = StepKernel::new(sigma, a, b);
                    let table = StepTable::new(&kernel).expect("a table");
                    let reach = kernel.reach();
                    let n = 5000;
                    let (mut dx_max, mut ds_max) = (0.0_f64, 0.0_f64);
                    let mut errors = [0.0_f64; 3];
                    for i in 0..=n {
                        // Irrational-ish steps, so points fall at every phase of the table.
                        let x = -1.1 * reach + 2.2 * reach * (i as f64 * 0.618_034).fract();
                        let (f, dx, ds) = kernel.eval(x);
                        let (tf, tdx, tds) = table.eval(x);
                        dx_max = dx_max.max(dx.abs());
                        ds_max = ds_max.max(ds.abs());
                        errors[0] = errors[0].max((f - tf).abs());
                        errors[1] = errors[1].max((dx - tdx).abs());
                        errors[2] = errors[2].max((ds - tds).abs());
                    }
                    let at = format!("σ {sigma} angle {angle}° scale {scale}");
                    assert!(errors[0] < 5e-7, "{at}: F off by {:e}", errors[0]);
                    let tolerance = |largest: f64| (1e-5 * largest).max(1e-6);
                    assert!(
                        errors[1] < tolerance(dx_max),
                        "{at}: dF/dx off by {:e}",
                        errors[1]
                    );
                    assert!(
                        errors[2] < tolerance(ds_max),
                        "{at}: dF/dlnσ off by {:e}",
                        errors[2]
                    );
                    worst = worst.max(errors[0]);
                }
            }
        }
        println!("step table vs kernel: worst F error {worst:e}");
    }

    /// A trial step of a fit can put σ anywhere: no table then, and the kernel is evaluated
    /// directly (which saturates or gives NaN for the fit to refuse).
    #[test]
    fn degenerate_kernels_have_no_table() {
        for sigma in [1e300, 1e6, 0.0, f64::NAN, f64::INFINITY] {
            assert!(
                StepTable::new(&StepKernel::new(sigma, 0.8, 0.6)).is_none(),
                "σ {sigma}"
            );
        }
    }
}
