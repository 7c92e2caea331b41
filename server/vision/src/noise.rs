//! How much an image's flat areas vary, measured on the image itself, and the detector's
//! flat-area threshold that follows from it.
//!
//! AprilTag leaves out of its segmentation every 4×4 tile whose grey range over the tile and its
//! eight neighbours (144 pixels) is under `min_white_black_diff`. In a flat area that range is
//! the noise's: about 5σ on average and rarely over 7σ. Below it, noise specks flood the
//! segmentation and the detector spends most of a frame on them (an outdoor frame of σ 8: 44 ms
//! at 5 against 28 ms at 40); above it, tiles that a tag's edge crosses are still kept as long as
//! the tag's contrast is more than a couple of σ, since their range is the contrast plus the
//! noise's spread. So the threshold is set from the image, frame by frame: from the range the
//! flattest of its tiles show.

use image::GrayImage;

/// AprilTag's tiles: 4×4 pixels of the decimated image, their range taken over the tile and its
/// eight neighbours.
const TILE: usize = 4;

/// The grey range AprilTag sees in the flattest tenth of `image`'s tiles: the image decimated as
/// the detector does (every `decimate`-th pixel; 1.5, which the detector averages, counts as 1;
/// a `quad_sigma` blur before thresholding is not mimicked, so with one the range comes out
/// higher than the detector's and the threshold errs high), each 4×4 tile's maximum and
/// minimum dilated over its 3×3 neighbourhood, the 10th percentile of max − min. Flat noise of
/// σ gives about 4.2σ; and unlike a noise estimate from the finest detail (a Laplacian), it sees
/// the noise that JPEG leaves at coarser scales — on the outdoor renders (noise 8, JPEG 75) a
/// Laplacian finds σ ≈ 1 while the flat tiles' range is 32.
pub fn flat_tile_range(image: &GrayImage, decimate: f32) -> f64 {
    let step = (decimate.floor() as usize).max(1);
    let (w, h) = (image.width() as usize, image.height() as usize);
    let (tw, th) = (w.div_ceil(step) / TILE, h.div_ceil(step) / TILE);
    if tw < 3 || th < 3 {
        return 0.0;
    }
    let px = image.as_raw();
    // Tile ranges for the tile rows centred every CENTRE_ROW_STEP rows: each needs its own row
    // and the two beside it, so half the image is read. A tenth of some 3 000 tiles is plenty.
    let mut lo = vec![u8::MAX; 3 * tw];
    let mut hi = vec![0u8; 3 * tw];
    let mut row = vec![0u8; tw * TILE];
    let mut histogram = [0u32; 256];
    for centre in (1..th - 1).step_by(CENTRE_ROW_STEP) {
        lo.fill(u8::MAX);
        hi.fill(0);
        for (k, ty) in (centre - 1..=centre + 1).enumerate() {
            let (lo, hi) = (&mut lo[k * tw..][..tw], &mut hi[k * tw..][..tw]);
            for dy in 0..TILE {
                // The decimated row, gathered so that each tile's four pixels are contiguous.
                let source = &px[(ty * TILE + dy) * step * w..][..w];
                for (r, &v) in row.iter_mut().zip(source.iter().step_by(step)) {
                    *r = v;
                }
                for ((tile, l), h) in row.chunks_exact(TILE).zip(lo.iter_mut()).zip(hi.iter_mut()) {
                    let (a, b) = tile
                        .iter()
                        .fold((u8::MAX, 0u8), |(a, b), &v| (a.min(v), b.max(v)));
                    *l = (*l).min(a);
                    *h = (*h).max(b);
                }
            }
        }
        // Each tile's range over its 3×3 neighbourhood.
        for tx in 1..tw - 1 {
            let (mut a, mut b) = (u8::MAX, 0u8);
            for k in 0..3 {
                for x in tx - 1..=tx + 1 {
                    a = a.min(lo[k * tw + x]);
                    b = b.max(hi[k * tw + x]);
                }
            }
            histogram[(b - a) as usize] += 1;
        }
    }
    let n: u32 = histogram.iter().sum();
    let tenth = (n as f64 * FLAT_FRACTION).ceil() as u32;
    let mut below = 0;
    for (range, &count) in histogram.iter().enumerate() {
        below += count;
        if below >= tenth {
            return range as f64;
        }
    }
    255.0
}

/// Tile rows between the rows whose tiles are counted (a 1280×960 frame at decimate 2: 20 rows
/// of 158 tiles).
const CENTRE_ROW_STEP: usize = 6;

/// The share of tiles taken as flat: any scene has a tenth of its area without edges.
const FLAT_FRACTION: f64 = 0.1;

/// The flat-area threshold for a flat-tile range `range`: [`RANGE_GAIN`]× it, kept within
/// [`MIN_WHITE_BLACK_DIFF`, `MAX_WHITE_BLACK_DIFF`].
pub fn white_black_diff_for(range: f64) -> u8 {
    let t = (RANGE_GAIN * range).round();
    t.clamp(MIN_WHITE_BLACK_DIFF as f64, MAX_WHITE_BLACK_DIFF as f64) as u8
}

/// The threshold over the flattest tenth's range: about 7σ of flat noise, which nearly no flat
/// tile reaches (at the median flat tile's 5σ, half the flat tiles still flood the segmentation:
/// the clean renders' noise 2 took 38 ms a frame at 11 against 22 ms at 14).
pub const RANGE_GAIN: f64 = 1.6;
/// The floor: AprilTag's own advice for clean images, and the project's old default.
pub const MIN_WHITE_BLACK_DIFF: u8 = 5;
/// The ceiling: a tag of contrast 60 grey levels is still kept in any noise.
pub const MAX_WHITE_BLACK_DIFF: u8 = 60;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn noisy(w: u32, h: u32, sigma: f64, seed: u64, base: impl Fn(u32, u32) -> f64) -> GrayImage {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let normal = Normal::new(0.0, sigma).unwrap();
        GrayImage::from_fn(w, h, |x, y| {
            let v = base(x, y) + normal.sample(&mut rng);
            image::Luma([v.round().clamp(0.0, 255.0) as u8])
        })
    }

    #[test]
    fn the_threshold_sits_above_the_range_of_flat_noise() {
        for sigma in [2.0, 4.0, 8.0] {
            // Uneven light: a brightness ramp and a gentle curve.
            let image = noisy(1280, 960, sigma, 7, |x, y| {
                60.0 + 0.05 * x as f64 + 40.0 * ((y as f64) / 960.0).powi(2)
            });
            let t = white_black_diff_for(flat_tile_range(&image, 2.0)) as f64;
            // 144 samples of flat noise: range 4.2σ at the tenth percentile, so about 6.7σ.
            assert!(
                t > 6.0 * sigma && t < 7.5 * sigma,
                "σ {sigma}: threshold {t}"
            );
        }
    }

    #[test]
    fn edges_and_texture_on_most_of_the_image_do_not_raise_it() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let cells: Vec<f64> = (0..64 * 64)
            .map(|_| rng.random_range(20.0..230.0))
            .collect();
        // Random 5-px cells (edges everywhere) on the left four fifths; flat light on the rest.
        let flat = noisy(1000, 600, 3.0, 11, |_, _| 128.0);
        let textured = noisy(1000, 600, 3.0, 11, |x, y| {
            if x < 800 {
                cells[((y / 5) % 64 * 64 + (x / 5) % 64) as usize]
            } else {
                128.0
            }
        });
        let (a, b) = (flat_tile_range(&flat, 2.0), flat_tile_range(&textured, 2.0));
        assert!((a - b).abs() <= 2.0, "flat {a}, textured {b}");
    }

    #[test]
    fn the_threshold_stays_within_its_bounds() {
        assert_eq!(white_black_diff_for(0.0), MIN_WHITE_BLACK_DIFF);
        assert_eq!(white_black_diff_for(10.0), 16);
        assert_eq!(white_black_diff_for(200.0), MAX_WHITE_BLACK_DIFF);
        assert_eq!(flat_tile_range(&GrayImage::new(8, 8), 2.0), 0.0);
        let flat = flat_tile_range(&GrayImage::from_pixel(64, 48, image::Luma([90])), 1.0);
        assert_eq!(flat, 0.0);
    }
}
