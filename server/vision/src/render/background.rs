//! What lies behind the markers: an even grey, or clutter that gives the detector's quad finder
//! the false edges and corners a jobsite has.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::RenderSettings;

const CLUTTER_SHAPES: usize = 80;
/// Keeps the clutter's random stream apart from the sensor noise's for the same seed.
const CLUTTER_STREAM: u64 = 0x6261_636b_6772_6f75;

/// Reflectance of the background, row-major, `width * height`.
pub(super) fn render(width: usize, height: usize, settings: &RenderSettings) -> Vec<f32> {
    let mut out = vec![settings.background_reflectance as f32; width * height];
    if !settings.clutter || width == 0 || height == 0 {
        return out;
    }
    let seed = settings.background_seed.unwrap_or(settings.seed);
    let mut rng = StdRng::seed_from_u64(seed ^ CLUTTER_STREAM);
    // A horizon: brighter sky above, darker ground below, at a random height.
    let horizon = rng.random_range(0.2..0.6) * height as f64;
    let (sky, ground) = (rng.random_range(0.5..0.8), rng.random_range(0.15..0.35));
    for (v, row) in out.chunks_mut(width).enumerate() {
        let t = ((v as f64 - horizon) / (0.05 * height as f64)).tanh() * 0.5 + 0.5;
        row.fill((sky * (1.0 - t) + ground * t) as f32);
    }
    for _ in 0..CLUTTER_SHAPES {
        let cx = rng.random_range(0.0..width as f64);
        let cy = rng.random_range(0.0..height as f64);
        let rx = rng.random_range(3.0..0.08 * width as f64);
        let ry = rng.random_range(3.0..0.08 * width as f64);
        let value = rng.random_range(0.05..0.9) as f32;
        let ellipse = rng.random_bool(0.5);
        let v0 = (cy - ry).max(0.0) as usize;
        let v1 = ((cy + ry).ceil() as usize).min(height);
        let u0 = (cx - rx).max(0.0) as usize;
        let u1 = ((cx + rx).ceil() as usize).min(width);
        for v in v0..v1 {
            for u in u0..u1 {
                let (dx, dy) = ((u as f64 - cx) / rx, (v as f64 - cy) / ry);
                if !ellipse || dx * dx + dy * dy <= 1.0 {
                    out[v * width + u] = value;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clutter follows `background_seed` when it is given, not the noise's `seed`: a fixed
    /// camera sees one background while its noise changes.
    #[test]
    fn the_background_seed_fixes_the_clutter() {
        let settings = |seed, background_seed| RenderSettings {
            seed,
            background_seed,
            ..RenderSettings::outdoor(0)
        };
        let a = render(64, 48, &settings(1, Some(7)));
        let b = render(64, 48, &settings(2, Some(7)));
        let c = render(64, 48, &settings(2, Some(8)));
        let d = render(64, 48, &settings(2, None));
        let e = render(64, 48, &settings(1, None));
        assert_eq!(a, b, "same background seed, other noise seed: same clutter");
        assert_ne!(b, c, "another background seed: other clutter");
        assert_ne!(d, e, "without one the clutter follows the seed, as before");
    }
}
