//! Faults made in a rendered image, for the tests of the estimator's outlier gate: a tag whose
//! corner is off (a bent plate, a corner mis-located by the detector) and a tag moved on its
//! board. The image changes, not the detections: the real detector and refinement then measure
//! the fault as they would on a camera's image.
//!
//! Pixels are resampled bilinearly (our convention: (0, 0) the centre of the top-left pixel),
//! which softens the moved part by a fraction of a pixel's blur; the rest of the image is
//! untouched.

use image::{GrayImage, Luma};
use nalgebra::{Point2, Vector2};

/// Bilinear sample at `p`, clamped at the border.
fn sample(image: &GrayImage, p: Point2<f64>) -> f64 {
    let (w, h) = (image.width() as i64, image.height() as i64);
    let (x0, y0) = (p.x.floor(), p.y.floor());
    let (fx, fy) = (p.x - x0, p.y - y0);
    let at = |x: i64, y: i64| {
        let (x, y) = (x.clamp(0, w - 1) as u32, y.clamp(0, h - 1) as u32);
        f64::from(image.get_pixel(x, y).0[0])
    };
    let (x0, y0) = (x0 as i64, y0 as i64);
    let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
    let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Pixel bounds `[u0, u1] × [v0, v1]` of the quadrilateral grown by `margin` px, in the image.
fn bounds(image: &GrayImage, corners: &[Point2<f64>; 4], margin: f64) -> (u32, u32, u32, u32) {
    let (mut lo, mut hi) = (corners[0], corners[0]);
    for c in corners {
        lo = lo.inf(c);
        hi = hi.sup(c);
    }
    let clamp = |v: f64, n: u32| v.clamp(0.0, f64::from(n - 1)) as u32;
    (
        clamp((lo.x - margin).floor(), image.width()),
        clamp((hi.x + margin).ceil(), image.width()),
        clamp((lo.y - margin).floor(), image.height()),
        clamp((hi.y + margin).ceil(), image.height()),
    )
}

/// Writes `source(q)` at every pixel q of the bounds for which it is Some.
fn resample(
    image: &GrayImage,
    (u0, u1, v0, v1): (u32, u32, u32, u32),
    source: impl Fn(Point2<f64>) -> Option<Point2<f64>>,
) -> GrayImage {
    let mut out = image.clone();
    for v in v0..=v1 {
        for u in u0..=u1 {
            if let Some(p) = source(Point2::new(f64::from(u), f64::from(v))) {
                let g = sample(image, p).round().clamp(0.0, 255.0) as u8;
                out.put_pixel(u, v, Luma([g]));
            }
        }
    }
    out
}

/// Moves corner `k` of the tag whose image corners are `corners` by `d` px, keeping all four
/// edges straight: the triangle beyond the diagonal through its two neighbours (and the image
/// around it, up to `margin` px beyond the tag) is stretched by the affine map that fixes that
/// diagonal and takes the corner to `corners[k] + d` — the tag a plate bent along that diagonal
/// shows. No rigid pose of a flat tag fits the result exactly.
pub fn move_corner(
    image: &GrayImage,
    corners: &[Point2<f64>; 4],
    k: usize,
    d: Vector2<f64>,
    margin: f64,
) -> GrayImage {
    let (a, c, b) = (corners[(k + 3) % 4], corners[k % 4], corners[(k + 1) % 4]);
    let along = (b - a).normalize();
    let mut normal = Vector2::new(-along.y, along.x);
    if normal.dot(&(c - a)) < 0.0 {
        normal = -normal;
    }
    let height = normal.dot(&(c - a));
    // Forward: q = p + d s(p), s(p) = n·(p − a)/h; so s(q) = s(p)(1 + n·d/h).
    let gain = 1.0 + normal.dot(&d) / height;
    resample(image, bounds(image, corners, margin), |q| {
        let s = normal.dot(&(q - a)) / height;
        (s > 0.0).then(|| q - d * (s / gain))
    })
}

/// Moves everything within `margin` px of the tag's bounding box by `d` px: the tag moved on its
/// board (or its whole corner set mis-located). `margin` must stay inside the board's even white
/// surround for the result to look like a real view.
pub fn shift_tag(
    image: &GrayImage,
    corners: &[Point2<f64>; 4],
    d: Vector2<f64>,
    margin: f64,
) -> GrayImage {
    resample(image, bounds(image, corners, margin), |q| Some(q - d))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dark square on white with corners at the given pixels, by area sampling.
    fn square(corners: &[Point2<f64>; 4]) -> GrayImage {
        let inside = |p: Point2<f64>| {
            (0..4).all(|i| {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                let e = b - a;
                e.x * (p.y - a.y) - e.y * (p.x - a.x) >= 0.0
            })
        };
        GrayImage::from_fn(64, 64, |u, v| {
            let mut dark = 0;
            for i in 0..8 {
                for j in 0..8 {
                    let p = Point2::new(
                        f64::from(u) - 0.5 + (f64::from(i) + 0.5) / 8.0,
                        f64::from(v) - 0.5 + (f64::from(j) + 0.5) / 8.0,
                    );
                    dark += usize::from(inside(p));
                }
            }
            Luma([(230 - dark * 200 / 64) as u8])
        })
    }

    #[test]
    fn a_moved_corner_is_where_the_warp_says_and_the_others_stay() {
        // Counter-clockwise in the image as AprilTag orders them (y down).
        let corners = [
            Point2::new(20.0, 44.0),
            Point2::new(44.0, 44.0),
            Point2::new(44.0, 20.0),
            Point2::new(20.0, 20.0),
        ];
        let image = square(&corners);
        let d = Vector2::new(2.0, -1.0);
        let moved = move_corner(&image, &corners, 1, d, 8.0);
        let mut expected = corners;
        expected[1] += d;
        let truth = square(&expected);
        // Bilinear resampling of an area-sampled edge: within a few grey levels of the square
        // drawn with the corner moved.
        let worst = moved
            .pixels()
            .zip(truth.pixels())
            .map(|(a, b)| (i32::from(a.0[0]) - i32::from(b.0[0])).abs())
            .max()
            .unwrap();
        assert!(worst <= 40, "largest difference {worst} grey levels");
        let mean = moved
            .pixels()
            .zip(truth.pixels())
            .map(|(a, b)| f64::from((i32::from(a.0[0]) - i32::from(b.0[0])).abs()))
            .sum::<f64>()
            / (64.0 * 64.0);
        assert!(mean < 1.0, "mean difference {mean}");
        // The half beyond the diagonal 0–2 is untouched.
        assert_eq!(moved.get_pixel(25, 30), image.get_pixel(25, 30));
        let shifted = shift_tag(&image, &corners, Vector2::new(1.0, 0.0), 4.0);
        assert_eq!(shifted.get_pixel(45, 30), image.get_pixel(44, 30));
    }
}
