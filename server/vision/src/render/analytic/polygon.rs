//! Exact area of a polygon over the cells of an axis-aligned grid: Sutherland–Hodgman clipping of
//! the polygon against each cell, then the shoelace formula.
//!
//! Sutherland–Hodgman is exact (up to rounding) for any simple subject polygon against a convex
//! window, even a non-convex subject: where it leaves degenerate edges along the window's border
//! they enclose no area. Each clipped piece is shifted to its cell's centre before the shoelace
//! sum, so the products it adds are of coordinates ≤ one cell, not of whole image coordinates
//! (which would cost ~1e-10 of a pixel's area to cancellation at u ≈ 1000).

use nalgebra::Point2;
use rayon::prelude::*;

type Xy = [f64; 2];

/// Signed area (positive when counter-clockwise in x-right/y-up maths orientation).
pub fn signed_area(polygon: &[Point2<f64>]) -> f64 {
    let pts: Vec<Xy> = polygon.iter().map(|p| [p.x, p.y]).collect();
    shoelace(&pts, [0.0, 0.0])
}

/// Signed area of `pts` computed about `origin`.
fn shoelace(pts: &[Xy], origin: Xy) -> f64 {
    let n = pts.len();
    if n < 3 {
        return 0.0;
    }
    let mut twice = 0.0;
    let mut prev = [pts[n - 1][0] - origin[0], pts[n - 1][1] - origin[1]];
    for p in pts {
        let cur = [p[0] - origin[0], p[1] - origin[1]];
        twice += prev[0] * cur[1] - cur[0] * prev[1];
        prev = cur;
    }
    0.5 * twice
}

/// Keeps the part of `input` on one side of the axis-aligned line `coord[axis] = bound`: the side
/// with larger coordinates when `keep_above`. One Sutherland–Hodgman pass.
fn clip_axis(input: &[Xy], axis: usize, bound: f64, keep_above: bool, out: &mut Vec<Xy>) {
    out.clear();
    let Some(&last) = input.last() else {
        return;
    };
    let inside = |p: &Xy| {
        if keep_above {
            p[axis] >= bound
        } else {
            p[axis] <= bound
        }
    };
    let other = 1 - axis;
    let (mut prev, mut prev_in) = (last, inside(&last));
    for &cur in input {
        let cur_in = inside(&cur);
        if cur_in != prev_in {
            let t = (bound - prev[axis]) / (cur[axis] - prev[axis]);
            let mut q = [0.0; 2];
            // The crossing lies on the line by construction: set it exactly, interpolate the rest.
            q[axis] = bound;
            q[other] = prev[other] + t * (cur[other] - prev[other]);
            out.push(q);
        }
        if cur_in {
            out.push(cur);
        }
        prev = cur;
        prev_in = cur_in;
    }
}

/// A row-major grid of square cells: cell (i, j) covers
/// [x0 + i·h, x0 + (i+1)·h] × [y0 + j·h, y0 + (j+1)·h].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub x0: f64,
    pub y0: f64,
    pub cell: f64,
    pub nx: usize,
    pub ny: usize,
}

impl Grid {
    /// The grid of whole pixels of a `width`×`height` image (our convention: pixel (u, v) covers
    /// [u − ½, u + ½] × [v − ½, v + ½]).
    pub fn pixels(width: usize, height: usize) -> Self {
        Grid {
            x0: -0.5,
            y0: -0.5,
            cell: 1.0,
            nx: width,
            ny: height,
        }
    }

    /// Range of cell indices along one axis that [lo, hi] touches, clamped to `0..n`.
    fn span(origin: f64, cell: f64, n: usize, lo: f64, hi: f64) -> Option<(usize, usize)> {
        let a = ((lo - origin) / cell).floor().max(0.0);
        let b = ((hi - origin) / cell).ceil().min(n as f64);
        (a.is_finite() && b.is_finite() && a < b).then_some((a as usize, b as usize))
    }
}

/// Scratch buffers of one row's clipping, kept between cells to avoid allocating per cell.
#[derive(Default)]
struct Scratch {
    slab_a: Vec<Xy>,
    slab: Vec<Xy>,
    piece_a: Vec<Xy>,
    piece: Vec<Xy>,
    /// Cells of the row an edge passes through.
    partial: Vec<bool>,
}

/// Adds `weight × (fraction of each cell's area the polygon covers)` to `buf` (row-major,
/// `grid.nx × grid.ny`). Either orientation of the polygon counts as positive cover. Rows are
/// independent, so they are clipped in parallel.
pub fn accumulate(polygon: &[Point2<f64>], grid: &Grid, weight: f64, buf: &mut [f64]) {
    if polygon.len() < 3 {
        return;
    }
    let subject: Vec<Xy> = polygon.iter().map(|p| [p.x, p.y]).collect();
    let orientation = shoelace(&subject, subject[0]).signum();
    if orientation == 0.0 {
        return;
    }
    let (lo, hi) = bounds(&subject);
    let h = grid.cell;
    let Some((j0, j1)) = Grid::span(grid.y0, h, grid.ny, lo[1], hi[1]) else {
        return;
    };
    let scale = orientation * weight / (h * h);
    buf[j0 * grid.nx..j1 * grid.nx]
        .par_chunks_mut(grid.nx)
        .enumerate()
        .for_each_init(Scratch::default, |s, (dj, row)| {
            let y_lo = grid.y0 + (j0 + dj) as f64 * h;
            let y_hi = y_lo + h;
            clip_axis(&subject, 1, y_lo, true, &mut s.slab_a);
            clip_axis(&s.slab_a, 1, y_hi, false, &mut s.slab);
            if s.slab.len() < 3 {
                return;
            }
            let (slo, shi) = bounds(&s.slab);
            let Some((i0, i1)) = Grid::span(grid.x0, h, grid.nx, slo[0], shi[0]) else {
                return;
            };
            let y_mid = y_lo + 0.5 * h;
            // Cells no edge of the slab passes through (other than its top and bottom, which are
            // the row's own) are wholly inside or wholly outside: one clip settles a whole run of
            // them. The margin keeps a cell from being skipped by rounding at its border.
            s.partial.clear();
            s.partial.resize(i1 - i0, false);
            let n = s.slab.len();
            for k in 0..n {
                let (p, q) = (s.slab[k], s.slab[(k + 1) % n]);
                let on_band = (p[1] == y_lo && q[1] == y_lo) || (p[1] == y_hi && q[1] == y_hi);
                if on_band {
                    continue;
                }
                let a = ((p[0].min(q[0]) - grid.x0) / h - 1e-9).floor();
                let b = ((p[0].max(q[0]) - grid.x0) / h + 1e-9).floor();
                let a = a.max(i0 as f64) as usize;
                let b = b.min((i1 - 1) as f64);
                if b >= a as f64 {
                    s.partial[a - i0..=b as usize - i0].fill(true);
                }
            }
            let mut run: Option<f64> = None;
            for (i, value) in row.iter_mut().enumerate().take(i1).skip(i0) {
                let cover = |s: &mut Scratch| {
                    let x_lo = grid.x0 + i as f64 * h;
                    let x_hi = x_lo + h;
                    clip_axis(&s.slab, 0, x_lo, true, &mut s.piece_a);
                    clip_axis(&s.piece_a, 0, x_hi, false, &mut s.piece);
                    scale * shoelace(&s.piece, [x_lo + 0.5 * h, y_mid])
                };
                *value += if s.partial[i - i0] {
                    run = None;
                    cover(s)
                } else {
                    *run.get_or_insert_with(|| cover(s))
                };
            }
        });
}

fn bounds(pts: &[Xy]) -> (Xy, Xy) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in pts {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

/// The fraction of pixel (u, v)'s square that `polygon` (pixel coordinates) covers.
pub fn pixel_coverage(polygon: &[Point2<f64>], u: i64, v: i64) -> f64 {
    let grid = Grid {
        x0: u as f64 - 0.5,
        y0: v as f64 - 0.5,
        cell: 1.0,
        nx: 1,
        ny: 1,
    };
    let mut buf = [0.0];
    accumulate(polygon, &grid, 1.0, &mut buf);
    buf[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_triangle_over_a_pixel_has_its_analytic_area() {
        // The right triangle (0,0)-(1,0)-(0,1) shifted by (-½, -½) covers half of pixel (0, 0).
        let t = [
            Point2::new(-0.5, -0.5),
            Point2::new(0.5, -0.5),
            Point2::new(-0.5, 0.5),
        ];
        assert!((pixel_coverage(&t, 0, 0) - 0.5).abs() < 1e-15);
        let mut reversed = t;
        reversed.reverse();
        assert!((pixel_coverage(&reversed, 0, 0) - 0.5).abs() < 1e-15);
        assert_eq!(pixel_coverage(&t, 1, 0), 0.0);
    }
}
