//! The optics' point-spread function, applied to the exact coverage on a grid of `s` sub-cells
//! per pixel axis.
//!
//! Each sub-cell holds the exact area integral of the scene over it, and the PSF is replaced by
//! point masses at the sub-cell lattice, each the PSF's exact integral over its sub-cell (Gaussian
//! and box by their closed-form 1-D integrals, the disk by polygon clipping of an equal-area
//! 720-gon). Summing the s×s blurred sub-cells of a pixel then gives
//! Σₖ wₖ · coverage(pixel shifted by kh), h = 1/s: the pixel-integrated, blurred scene with the
//! PSF's integral done by a lattice quadrature. Its error is second order in h (the PSF's first
//! moment in every sub-cell cancels against its mirror image) and is measured against
//! closed-form edge profiles in `tests/analytic_render.rs`.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::polygon::{Grid, accumulate};
use nalgebra::Point2;

/// The optics' blur. Radii and widths are in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Psf {
    /// A perfect lens: each pixel is the exact area coverage.
    None,
    /// Gaussian of standard deviation σ.
    Gaussian { sigma_px: f64 },
    /// Uniform disk (defocus) of this radius. Per-axis variance r²/4: a disk of radius 2σ has a
    /// Gaussian σ's second moment.
    Disk { radius_px: f64 },
    /// Uniform square of this edge (e.g. a sensor's optical low-pass filter).
    Box { width_px: f64 },
}

/// Mass beyond ±5σ of a Gaussian, 5.7e-7, is cut and the kernel renormalised.
const GAUSSIAN_REACH_SIGMAS: f64 = 5.0;
/// Vertices of the polygon that stands in for the disk: an equal-area 720-gon is within
/// 6.4e-6·r of the circle everywhere (its vertices π²/3N² outside, its edges π²/6N² inside).
const DISK_VERTICES: usize = 720;

impl Psf {
    /// Whether the parameters are finite and positive.
    pub(super) fn is_valid(&self) -> bool {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        match *self {
            Psf::None => true,
            Psf::Gaussian { sigma_px } => ok(sigma_px),
            Psf::Disk { radius_px } => ok(radius_px),
            Psf::Box { width_px } => ok(width_px),
        }
    }

    /// The standard deviation along one axis, pixels: σ for the Gaussian, r/2 for the disk,
    /// w/√12 for the box.
    pub fn sigma_px(&self) -> f64 {
        match *self {
            Psf::None => 0.0,
            Psf::Gaussian { sigma_px } => sigma_px,
            Psf::Disk { radius_px } => 0.5 * radius_px,
            Psf::Box { width_px } => width_px / 12f64.sqrt(),
        }
    }

    /// Sub-cells per pixel axis that keep the quadrature's profile error within 8e-4 of the
    /// contrast (measured in `tests/analytic_render.rs`): the error falls with the blur, so a
    /// wide PSF needs fewer, and costs a quarter as much at 4 as at 8.
    pub fn default_subcells(&self) -> u32 {
        if self.sigma_px() >= 1.5 { 4 } else { 8 }
    }

    /// The kernel on a lattice of spacing `h` pixels.
    pub(super) fn kernel(&self, h: f64) -> Kernel {
        match *self {
            Psf::None => Kernel::Separable(vec![1.0]),
            Psf::Gaussian { sigma_px } => {
                let r = (GAUSSIAN_REACH_SIGMAS * sigma_px / h).ceil() as i64;
                let cdf = |x: f64| 0.5 * libm::erfc(-x / (sigma_px * std::f64::consts::SQRT_2));
                Kernel::Separable(normalised(
                    (-r..=r)
                        .map(|k| {
                            let (a, b) = ((k as f64 - 0.5) * h, (k as f64 + 0.5) * h);
                            // Φ(b) − Φ(a) from the nearer tail, where erfc keeps its digits.
                            if a >= 0.0 {
                                cdf(-a) - cdf(-b)
                            } else {
                                cdf(b) - cdf(a)
                            }
                        })
                        .collect(),
                ))
            }
            Psf::Box { width_px } => {
                let half = 0.5 * width_px;
                let r = (half / h + 0.5).ceil() as i64;
                Kernel::Separable(normalised(
                    (-r..=r)
                        .map(|k| {
                            let (a, b) = ((k as f64 - 0.5) * h, (k as f64 + 0.5) * h);
                            (b.min(half) - a.max(-half)).max(0.0) / width_px
                        })
                        .collect(),
                ))
            }
            Psf::Disk { radius_px } => {
                let r = (radius_px / h + 0.5).ceil() as usize;
                let n = 2 * r + 1;
                // Circumradius of the regular N-gon whose area is πr².
                let step = std::f64::consts::TAU / DISK_VERTICES as f64;
                let rho = radius_px * (step / step.sin()).sqrt();
                let polygon: Vec<Point2<f64>> = (0..DISK_VERTICES)
                    .map(|k| {
                        let t = k as f64 * step;
                        Point2::new(rho * t.cos(), rho * t.sin())
                    })
                    .collect();
                let grid = Grid {
                    x0: -(r as f64 + 0.5) * h,
                    y0: -(r as f64 + 0.5) * h,
                    cell: h,
                    nx: n,
                    ny: n,
                };
                let mut weights = vec![0.0; n * n];
                accumulate(&polygon, &grid, 1.0, &mut weights);
                Kernel::Full {
                    size: n,
                    weights: normalised(weights),
                }
            }
        }
    }
}

fn normalised(mut w: Vec<f64>) -> Vec<f64> {
    let total: f64 = w.iter().sum();
    for v in &mut w {
        *v /= total;
    }
    w
}

/// A PSF on the sub-cell lattice, symmetric about its centre.
pub(super) enum Kernel {
    /// The same 1-D weights along x and y.
    Separable(Vec<f64>),
    /// `size × size` weights, row-major.
    Full { size: usize, weights: Vec<f64> },
}

impl Kernel {
    /// Sub-cells the kernel reaches from its centre.
    pub(super) fn reach(&self) -> usize {
        match self {
            Kernel::Separable(w) => w.len() / 2,
            Kernel::Full { size, .. } => size / 2,
        }
    }

    /// "Valid" convolution: an `nx × ny` input gives `(nx − 2r) × (ny − 2r)` outputs, every one
    /// with its whole kernel inside the input (r = `reach`). The kernels are symmetric, so
    /// correlation and convolution are the same.
    pub(super) fn apply(&self, input: &[f64], nx: usize, ny: usize) -> Vec<f64> {
        let r = self.reach();
        let (ox, oy) = (nx - 2 * r, ny - 2 * r);
        match self {
            Kernel::Separable(w) if w.len() == 1 => input.to_vec(),
            Kernel::Separable(w) => {
                let mut rows = vec![0.0; ny * ox];
                rows.par_chunks_mut(ox).enumerate().for_each(|(j, out)| {
                    let line = &input[j * nx..(j + 1) * nx];
                    for (i, o) in out.iter_mut().enumerate() {
                        *o = w
                            .iter()
                            .zip(&line[i..i + w.len()])
                            .map(|(a, b)| a * b)
                            .sum();
                    }
                });
                let mut out = vec![0.0; oy * ox];
                out.par_chunks_mut(ox).enumerate().for_each(|(j, line)| {
                    for (k, wk) in w.iter().enumerate() {
                        let src = &rows[(j + k) * ox..(j + k + 1) * ox];
                        for (o, s) in line.iter_mut().zip(src) {
                            *o += wk * s;
                        }
                    }
                });
                out
            }
            Kernel::Full { size, weights } => {
                let rows = kernel_rows(*size, weights);
                // Prefix sums along x: a run of equal weights costs one difference.
                let mut prefix = vec![0.0; ny * (nx + 1)];
                prefix
                    .par_chunks_mut(nx + 1)
                    .enumerate()
                    .for_each(|(j, p)| {
                        let mut acc = 0.0;
                        for (i, v) in input[j * nx..(j + 1) * nx].iter().enumerate() {
                            acc += v;
                            p[i + 1] = acc;
                        }
                    });
                let mut out = vec![0.0; oy * ox];
                out.par_chunks_mut(ox).enumerate().for_each(|(j, line)| {
                    for row in &rows {
                        let src = &input[(j + row.b) * nx..(j + row.b + 1) * nx];
                        let p = &prefix[(j + row.b) * (nx + 1)..(j + row.b + 1) * (nx + 1)];
                        for (i, o) in line.iter_mut().enumerate() {
                            let mut acc = 0.0;
                            if let Some((a0, a1, w)) = row.run {
                                acc += w * (p[i + a1] - p[i + a0]);
                            }
                            for &(a, w) in &row.partial {
                                acc += w * src[i + a];
                            }
                            *o += acc;
                        }
                    }
                });
                out
            }
        }
    }
}

/// One row of a 2-D kernel: the run of cells wholly inside the disk (columns `a0..a1`, one
/// weight) and the cut cells at its ends.
struct KernelRow {
    b: usize,
    run: Option<(usize, usize, f64)>,
    partial: Vec<(usize, f64)>,
}

fn kernel_rows(size: usize, weights: &[f64]) -> Vec<KernelRow> {
    let full = weights.iter().cloned().fold(0.0, f64::max);
    let is_full = |w: f64| (w - full).abs() <= 1e-12 * full;
    (0..size)
        .filter_map(|b| {
            let line = &weights[b * size..(b + 1) * size];
            let inside: Vec<usize> = (0..size).filter(|&a| is_full(line[a])).collect();
            // The disk is convex: its whole cells in a row are contiguous.
            let run = match (inside.first(), inside.last()) {
                (Some(&a0), Some(&a1)) => Some((a0, a1 + 1, full)),
                _ => None,
            };
            let partial: Vec<(usize, f64)> = (0..size)
                .filter(|&a| line[a] != 0.0 && !run.is_some_and(|(a0, a1, _)| a >= a0 && a < a1))
                .map(|a| (a, line[a]))
                .collect();
            (run.is_some() || !partial.is_empty()).then_some(KernelRow { b, run, partial })
        })
        .collect()
}
