//! The camera between the scene's light and the 8-bit image: optics, sensor, encoder.

use image::GrayImage;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};

use super::{RenderError, RenderSettings};

/// Keeps the sensor noise's random stream apart from the clutter's for the same seed.
const NOISE_STREAM: u64 = 0x7365_6e73_6f72_6e7a;

/// The sensor and the encoder on the light after the optics: the response curve, read and
/// photon noise from the settings' seed (one stream, in pixel order), quantisation, JPEG.
pub(super) fn sense(
    linear: &[f32],
    width: usize,
    height: usize,
    s: &RenderSettings,
) -> Result<GrayImage, RenderError> {
    let mut rng = StdRng::seed_from_u64(s.seed ^ NOISE_STREAM);
    let pixels: Vec<u8> = linear
        .iter()
        .map(|&lin| sense_pixel(lin, s, &mut rng))
        .collect();
    encode(pixels, width, height, s)
}

/// The light through the lens: uneven illumination, defocus and motion blur, on a buffer
/// `width` × `height` whose first column is column `columns.0` of an image `columns.1` wide
/// (the illumination depends on where across the image a column is).
pub(super) fn optics(
    mut radiance: Vec<f32>,
    width: usize,
    height: usize,
    columns: (usize, usize),
    s: &RenderSettings,
) -> Vec<f32> {
    illuminate(&mut radiance, width, columns, s);
    if s.defocus_sigma_px > 0.0 {
        gaussian_blur(&mut radiance, width, height, s.defocus_sigma_px);
    }
    if s.motion_blur_px > 0.0 {
        radiance = motion_blur(
            &radiance,
            width,
            height,
            s.motion_blur_px,
            s.motion_blur_angle_rad,
        );
    }
    radiance
}

/// How far (pixels) [`optics`] carries a pixel's light: the Gaussian kernel's radius and half the
/// motion streak, with a pixel for the streak's bilinear reads.
pub(super) fn optics_reach(s: &RenderSettings) -> usize {
    let defocus = if s.defocus_sigma_px > 0.0 {
        (3.0 * s.defocus_sigma_px).ceil() as usize
    } else {
        0
    };
    let motion = if s.motion_blur_px > 0.0 {
        (0.5 * s.motion_blur_px).ceil() as usize + 1
    } else {
        0
    };
    defocus + motion
}

/// The sensor and the encoder on the light after the optics, with sensor noise drawn row by row
/// from `seed` (rows in parallel, each its own small generator): the same noise, statistically,
/// as [`sense`]'s single stream, at a fraction of the time on a 1280×960 frame — a fixed
/// camera's frame is mostly this (`fixed_camera`).
pub(super) fn expose_rows(
    linear: &[f32],
    width: usize,
    height: usize,
    s: &RenderSettings,
    seed: u64,
) -> Result<GrayImage, RenderError> {
    use rand::RngCore;
    use rand::rngs::SmallRng;
    use rayon::prelude::*;
    let mut pixels = vec![0u8; linear.len()];
    let linear_response = s.gamma == 1.0;
    let even_noise = s.shot_noise == 0.0;
    if width > 0 {
        pixels
            .par_chunks_mut(width)
            .zip(linear.par_chunks(width))
            .enumerate()
            .for_each(|(v, (out, row))| {
                let mut rng = SmallRng::seed_from_u64(
                    (seed ^ NOISE_STREAM)
                        .wrapping_add((v as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)),
                );
                if linear_response && even_noise {
                    // The usual measurement camera: no curve, noise of one σ, drawn four
                    // pixels to a 64-bit number from the table of normal quantiles.
                    let table = normal_quantiles();
                    let sigma = s.read_noise as f32;
                    for (out, row) in out.chunks_mut(4).zip(row.chunks(4)) {
                        let bits = rng.next_u64();
                        for (k, (o, &lin)) in out.iter_mut().zip(row).enumerate() {
                            let z = table[(bits >> (16 * k)) as u16 as usize];
                            let v = 255.0 * lin.clamp(0.0, 1.0) + sigma * z;
                            // Rounds half up: `as` truncates the non-negative value.
                            *o = (v + 0.5).clamp(0.0, 255.0) as u8;
                        }
                    }
                } else {
                    for (o, &lin) in out.iter_mut().zip(row) {
                        *o = sense_pixel(lin, s, &mut rng);
                    }
                }
            });
    }
    encode(pixels, width, height, s)
}

/// Bins of [`normal_quantiles`]: one per 16-bit index.
const QUANTILE_BINS: usize = 1 << 16;

/// The standard normal's quantiles at the middles of 65 536 bins of equal probability: a
/// uniform 16-bit index gives a normal draw. Its variance is within 0.01 % of 1; the tails are
/// cut at 4.3σ, beyond which one draw in 58 000 would fall, which no test of a detector
/// or an edge fit can tell from the sensor's.
fn normal_quantiles() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let cdf = |z: f64| 0.5 * libm::erfc(-z / std::f64::consts::SQRT_2);
        (0..QUANTILE_BINS)
            .map(|i| {
                let p = (i as f64 + 0.5) / QUANTILE_BINS as f64;
                let (mut lo, mut hi) = (-6.0, 6.0);
                for _ in 0..48 {
                    let mid = 0.5 * (lo + hi);
                    if cdf(mid) < p { lo = mid } else { hi = mid }
                }
                (0.5 * (lo + hi)) as f32
            })
            .collect()
    })
}

/// One pixel's 8-bit value: the response curve, read and photon noise, quantisation.
fn sense_pixel(lin: f32, s: &RenderSettings, rng: &mut impl rand::Rng) -> u8 {
    let lin = lin.clamp(0.0, 1.0) as f64;
    let mut v = 255.0
        * if s.gamma == 1.0 {
            lin
        } else {
            lin.powf(1.0 / s.gamma)
        };
    if s.read_noise > 0.0 || s.shot_noise > 0.0 {
        let sigma = (s.read_noise.powi(2) + s.shot_noise.powi(2) * v).sqrt();
        let z: f64 = StandardNormal.sample(rng);
        v += sigma * z;
    }
    v.round().clamp(0.0, 255.0) as u8
}

/// The 8-bit image, through the JPEG encoder and back when the settings say so.
fn encode(
    pixels: Vec<u8>,
    width: usize,
    height: usize,
    s: &RenderSettings,
) -> Result<GrayImage, RenderError> {
    let image = GrayImage::from_raw(width as u32, height as u32, pixels)
        .ok_or_else(|| RenderError::Jpeg("image buffer has the wrong size".into()))?;
    match s.jpeg_quality {
        Some(q) => jpeg_round_trip(&image, q),
        None => Ok(image),
    }
}

/// Irradiance falls off linearly across the image, as with a low sun from one side.
fn illuminate(
    radiance: &mut [f32],
    width: usize,
    (first, image_width): (usize, usize),
    s: &RenderSettings,
) {
    if s.illumination_gradient == 0.0 && s.exposure == 1.0 {
        return;
    }
    let gains: Vec<f32> = (first..first + width)
        .map(|u| {
            let t = u as f64 / image_width.max(1) as f64 - 0.5;
            (s.exposure * (1.0 + s.illumination_gradient * t)) as f32
        })
        .collect();
    for row in radiance.chunks_mut(width) {
        for (v, g) in row.iter_mut().zip(&gains) {
            *v *= g;
        }
    }
}

fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil() as i64;
    let weights: Vec<f64> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = weights.iter().sum();
    weights.iter().map(|w| (w / total) as f32).collect()
}

/// Separable Gaussian with edge pixels repeated beyond the border.
pub(super) fn gaussian_blur(buf: &mut [f32], width: usize, height: usize, sigma: f64) {
    let k = gaussian_kernel(sigma);
    let r = (k.len() / 2) as i64;
    let mut tmp = vec![0.0f32; buf.len()];
    for v in 0..height {
        let row = &buf[v * width..(v + 1) * width];
        for u in 0..width {
            let mut acc = 0.0;
            for (i, w) in k.iter().enumerate() {
                let x = (u as i64 + i as i64 - r).clamp(0, width as i64 - 1) as usize;
                acc += w * row[x];
            }
            tmp[v * width + u] = acc;
        }
    }
    for v in 0..height {
        for u in 0..width {
            let mut acc = 0.0;
            for (i, w) in k.iter().enumerate() {
                let y = (v as i64 + i as i64 - r).clamp(0, height as i64 - 1) as usize;
                acc += w * tmp[y * width + u];
            }
            buf[v * width + u] = acc;
        }
    }
}

/// Average of the image shifted along a straight streak (bilinear samples, one per half pixel).
fn motion_blur(buf: &[f32], width: usize, height: usize, length: f64, angle: f64) -> Vec<f32> {
    let steps = (2.0 * length).ceil().max(1.0) as usize + 1;
    let (dx, dy) = (angle.cos(), angle.sin());
    let sample = |x: f64, y: f64| -> f32 {
        let x = x.clamp(0.0, (width - 1) as f64);
        let y = y.clamp(0.0, (height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let top = buf[y0 * width + x0] * (1.0 - fx) + buf[y0 * width + x1] * fx;
        let bottom = buf[y1 * width + x0] * (1.0 - fx) + buf[y1 * width + x1] * fx;
        top * (1.0 - fy) + bottom * fy
    };
    let mut out = vec![0.0f32; buf.len()];
    for v in 0..height {
        for u in 0..width {
            let mut acc = 0.0;
            for k in 0..steps {
                let t = (k as f64 / (steps - 1).max(1) as f64 - 0.5) * length;
                acc += sample(u as f64 + t * dx, v as f64 + t * dy);
            }
            out[v * width + u] = acc / steps as f32;
        }
    }
    out
}

fn jpeg_round_trip(image: &GrayImage, quality: u8) -> Result<GrayImage, RenderError> {
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality)
        .encode_image(image)
        .map_err(|e| RenderError::Jpeg(e.to_string()))?;
    let decoded = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
        .map_err(|e| RenderError::Jpeg(e.to_string()))?;
    Ok(decoded.into_luma8())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_blur_keeps_mean_and_spreads_a_step_by_sigma() {
        let (w, h) = (64, 8);
        let mut buf: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 32 { 0.0 } else { 1.0 })
            .collect();
        let mean_before: f32 = buf.iter().sum::<f32>() / buf.len() as f32;
        gaussian_blur(&mut buf, w, h, 2.0);
        let mean_after: f32 = buf.iter().sum::<f32>() / buf.len() as f32;
        assert!((mean_before - mean_after).abs() < 1e-4);
        // A blurred step crosses one half exactly at the step (between pixels 31 and 32), and
        // one pixel away it is Φ(±0.5 px / σ)-ish: monotone and symmetric.
        let row = &buf[4 * w..5 * w];
        assert!((row[31] + row[32] - 1.0).abs() < 1e-4);
        assert!(row[30] < row[31] && row[32] < row[33]);
    }
}
