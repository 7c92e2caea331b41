//! A function of one variable tabulated at equal steps and read by four-point Lagrange
//! interpolation: how the edge fits evaluate Φ ([`crate::normal`]) and each pass's step kernels
//! ([`crate::step_table`]) a few hundred thousand times a tag for a dozen multiplies each.

/// Four-point Lagrange interpolation's error is at most this times h⁴·max|f⁗| (the largest
/// |(u + 1)u(u − 1)(u − 2)|/24 over u in [0, 1], (9/16)/24).
pub(crate) const LAGRANGE_ERROR: f64 = 9.0 / 16.0 / 24.0;

/// `N` values of a function at `intervals + 3` points h apart, one before `from` and two after
/// the end of the last interval, so that every interval has its four neighbours.
pub(crate) struct LagrangeTable<const N: usize> {
    from: f64,
    inv_h: f64,
    intervals: usize,
    points: Vec<[f64; N]>,
}

impl<const N: usize> LagrangeTable<N> {
    /// `f` tabulated over [from, to] in `intervals` (at least one) equal steps.
    pub(crate) fn new(from: f64, to: f64, intervals: usize, f: impl Fn(f64) -> [f64; N]) -> Self {
        Self::new_in(Vec::new(), from, to, intervals, f)
    }

    /// [`LagrangeTable::new`] in the storage of `points` (its contents dropped): a table
    /// tabulated again and again need not allocate each time.
    pub(crate) fn new_in(
        mut points: Vec<[f64; N]>,
        from: f64,
        to: f64,
        intervals: usize,
        f: impl Fn(f64) -> [f64; N],
    ) -> Self {
        let intervals = intervals.max(1);
        let h = (to - from) / intervals as f64;
        points.clear();
        points.extend((0..intervals + 3).map(|j| f(from + (j as f64 - 1.0) * h)));
        LagrangeTable {
            from,
            inv_h: 1.0 / h,
            intervals,
            points,
        }
    }

    /// The table's storage, for [`LagrangeTable::new_in`]; the table is empty after.
    pub(crate) fn take_points(&mut self) -> Vec<[f64; N]> {
        std::mem::take(&mut self.points)
    }

    /// The interpolated values at x, which the caller keeps within [from, to] (outside, the end
    /// intervals' cubics are extended).
    #[inline]
    pub(crate) fn at(&self, x: f64) -> [f64; N] {
        let u = ((x - self.from) * self.inv_h).clamp(0.0, self.intervals as f64);
        // Through i32: the saturating conversion to usize costs several times as much.
        let i = (u as i32 as usize).min(self.intervals - 1);
        let f = u - i as f64;
        // The weights of the points at −1, 0, 1, 2 steps from i.
        let (fm1, fm2, fp1) = (f - 1.0, f - 2.0, f + 1.0);
        let w = [
            -f * fm1 * fm2 * (1.0 / 6.0),
            fp1 * fm1 * fm2 * 0.5,
            -fp1 * f * fm2 * 0.5,
            fp1 * f * fm1 * (1.0 / 6.0),
        ];
        let mut out = [0.0; N];
        for (point, wk) in self.points[i..i + 4].iter().zip(w) {
            for (o, &v) in out.iter_mut().zip(point) {
                *o += wk * v;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cubic is reproduced exactly, at the ends of the range too; a quartic within the bound.
    #[test]
    fn cubics_are_exact_and_the_error_bound_holds() {
        let cubic = |x: f64| [1.0 - 2.0 * x + 0.5 * x * x * x, x * x];
        let table = LagrangeTable::new(-1.0, 2.0, 7, cubic);
        for i in 0..=300 {
            let x = -1.0 + 3.0 * i as f64 / 300.0;
            let (got, want) = (table.at(x), cubic(x));
            for k in 0..2 {
                assert!(
                    (got[k] - want[k]).abs() < 1e-12,
                    "x {x}: {got:?} vs {want:?}"
                );
            }
        }
        let h: f64 = 3.0 / 7.0;
        let quartic = LagrangeTable::new(-1.0, 2.0, 7, |x| [x.powi(4)]);
        let bound = LAGRANGE_ERROR * h.powi(4) * 24.0;
        for i in 0..=300 {
            let x = -1.0 + 3.0 * i as f64 / 300.0;
            assert!((quartic.at(x)[0] - x.powi(4)).abs() <= bound * (1.0 + 1e-9));
        }
    }
}
