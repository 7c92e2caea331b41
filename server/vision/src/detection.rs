//! AprilTag 3 detection through the C library, behind a safe owner of its objects.
//!
//! Corners are returned in our pixel convention ((0, 0) at the centre of the top-left pixel); the
//! C library puts (0, 0) at the top-left pixel's outer corner, so its coordinates are 0.5 px larger.

use apriltag_sys as sys;
use image::GrayImage;
use nalgebra::{Point2, SMatrix};
use serde::{Deserialize, Serialize};

use crate::family::{FamilyHandle, TagFamily};
use crate::noise::{flat_tile_range, white_black_diff_for};
use crate::tracking::Region;

/// Our pixel coordinate = AprilTag's − this.
pub const APRILTAG_PIXEL_OFFSET: f64 = 0.5;

/// Largest Hamming distance the detector may correct. The C library's decode table grows
/// combinatorially with it (tag36h11 at 3 takes hundreds of MB), and a higher value mainly adds
/// false positives.
pub const MAX_CORRECTABLE_BITS: u8 = 3;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorSettings {
    pub families: Vec<TagFamily>,
    /// Detect quads on an image decimated by this factor (1 = full resolution); corners are then
    /// refined on the full image when `refine_edges` is on.
    pub quad_decimate: f32,
    /// Gaussian blur (σ, pixels) of the image before quad detection; 0 = none.
    pub quad_sigma: f32,
    pub nthreads: usize,
    /// Snap each quad edge to the strongest gradient in the full-resolution image.
    pub refine_edges: bool,
    pub decode_sharpening: f64,
    /// Bit errors corrected when decoding (0..=MAX_CORRECTABLE_BITS).
    pub max_hamming: u8,
    /// Image tiles whose grey range is below this are left out of quad detection. Sensor noise in
    /// flat areas otherwise floods the segmentation with specks (the range of a tile and its
    /// neighbours is about 5σ of flat noise). `"auto"` (the default) measures that range on the
    /// flattest tenth of each image's tiles and sets 1.6× it (≈ 7σ of flat noise), within 5–60
    /// ([`crate::noise`]); a number fixes it.
    pub min_white_black_diff: WhiteBlackDiff,
}

/// [`DetectorSettings::min_white_black_diff`]: from each image's noise, or fixed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WhiteBlackDiff {
    #[default]
    Auto,
    Fixed(u8),
}

impl WhiteBlackDiff {
    /// The threshold for `image`, detected at decimation `decimate`.
    pub fn for_image(self, image: &GrayImage, decimate: f32) -> u8 {
        match self {
            WhiteBlackDiff::Fixed(t) => t,
            WhiteBlackDiff::Auto => white_black_diff_for(flat_tile_range(image, decimate)),
        }
    }
}

impl Serialize for WhiteBlackDiff {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            WhiteBlackDiff::Auto => s.serialize_str("auto"),
            WhiteBlackDiff::Fixed(t) => s.serialize_u8(*t),
        }
    }
}

impl<'de> Deserialize<'de> for WhiteBlackDiff {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = WhiteBlackDiff;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(
                    "a grey-level difference 0 to 255, or \"auto\" (from each image's noise)",
                )
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Self::Value, E> {
                u8::try_from(v)
                    .map(WhiteBlackDiff::Fixed)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(v), &self))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Self::Value, E> {
                u64::try_from(v)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(v), &self))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                match v {
                    "auto" => Ok(WhiteBlackDiff::Auto),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

impl Default for DetectorSettings {
    fn default() -> Self {
        DetectorSettings {
            families: vec![TagFamily::Tag36h11],
            quad_decimate: 2.0,
            quad_sigma: 0.0,
            nthreads: 1,
            refine_edges: true,
            decode_sharpening: 0.25,
            max_hamming: 2,
            min_white_black_diff: WhiteBlackDiff::Auto,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectorError {
    #[error("detector setting `{field}` = {value}: expected {expected}")]
    Setting {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error("image of {width}x{height} px is too large for the AprilTag library")]
    ImageTooLarge { width: u32, height: u32 },
}

impl DetectorSettings {
    pub fn validate(&self) -> Result<(), DetectorError> {
        let bad = |field, value: String, expected| {
            Err(DetectorError::Setting {
                field,
                value,
                expected,
            })
        };
        if self.families.is_empty() {
            return bad("families", "[]".into(), "at least one tag family");
        }
        if !(self.quad_decimate.is_finite() && self.quad_decimate >= 1.0) {
            return bad(
                "quad_decimate",
                self.quad_decimate.to_string(),
                "a number >= 1",
            );
        }
        if !(self.quad_sigma.is_finite() && self.quad_sigma >= 0.0) {
            return bad("quad_sigma", self.quad_sigma.to_string(), "a number >= 0");
        }
        if self.nthreads == 0 || self.nthreads > 64 {
            return bad("nthreads", self.nthreads.to_string(), "1 to 64 threads");
        }
        if !self.decode_sharpening.is_finite() || self.decode_sharpening < 0.0 {
            return bad(
                "decode_sharpening",
                self.decode_sharpening.to_string(),
                "a number >= 0",
            );
        }
        if self.max_hamming > MAX_CORRECTABLE_BITS {
            return bad("max_hamming", self.max_hamming.to_string(), "0 to 3 bits");
        }
        Ok(())
    }
}

/// One decoded tag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub family: TagFamily,
    pub id: u32,
    /// Bits corrected to decode it.
    pub hamming: u32,
    /// Mean difference between the bit values and the black/white threshold: low means doubtful.
    pub decision_margin: f32,
    /// Tag centre (image of the homography's origin), our pixel convention.
    #[serde(with = "point_array")]
    pub center: Point2<f64>,
    /// The black square's corners in AprilTag's order (counter-clockwise in the image, starting
    /// bottom-left of the upright tag), our pixel convention.
    #[serde(with = "corner_arrays")]
    pub corners: [Point2<f64>; 4],
    /// Covariance of the corners (px², ordered u₀, v₀, u₁, v₁, …) when a refinement measured it
    /// ([`crate::refine_corners`]); None for the detector's own corners, whose noise only a
    /// site-wide σ_u describes.
    #[serde(skip)]
    pub corner_covariance: Option<SMatrix<f64, 8, 8>>,
    /// The part of `corner_covariance` that does not shrink when frames of a static scene are
    /// averaged: what the refinement's edge model could not explain in the image
    /// ([`crate::Refined::standing_covariance`]). A single-frame solve uses the whole
    /// `corner_covariance`; a fit over many frames of one static view must not divide this part
    /// by the number of frames. None where `corner_covariance` is.
    #[serde(skip)]
    pub corner_standing_covariance: Option<SMatrix<f64, 8, 8>>,
}

/// The AprilTag 3 detector. It owns the C detector and its families and frees them on drop.
/// Not `Sync`: one detector per thread (cameras are detected in parallel by owning one each).
pub struct Detector {
    settings: DetectorSettings,
    td: *mut sys::apriltag_detector_t,
    // Freed after the detector, which points into them.
    families: Vec<FamilyHandle>,
}

// SAFETY: the detector's C objects are owned exclusively and used from one thread at a time.
unsafe impl Send for Detector {}

impl Detector {
    pub fn new(settings: DetectorSettings) -> Result<Self, DetectorError> {
        settings.validate()?;
        let mut families: Vec<TagFamily> = settings.families.clone();
        families.sort();
        families.dedup();
        // SAFETY: create returns a detector with default parameters, which we then own.
        let td = unsafe { sys::apriltag_detector_create() };
        assert!(
            !td.is_null(),
            "the AprilTag library could not allocate a detector"
        );
        let mut detector = Detector {
            settings,
            td,
            families: Vec::new(),
        };
        for family in families {
            let handle = FamilyHandle::new(family);
            // SAFETY: td and the family are valid; the family outlives the detector (see Drop).
            unsafe {
                sys::apriltag_detector_add_family_bits(
                    td,
                    handle.ptr,
                    detector.settings.max_hamming as i32,
                )
            };
            detector.families.push(handle);
        }
        detector.apply_settings();
        Ok(detector)
    }

    fn apply_settings(&mut self) {
        let s = &self.settings;
        // SAFETY: td is a valid detector owned by self.
        let td = unsafe { &mut *self.td };
        td.quad_decimate = s.quad_decimate;
        td.quad_sigma = s.quad_sigma;
        td.nthreads = s.nthreads as i32;
        td.refine_edges = s.refine_edges;
        td.decode_sharpening = s.decode_sharpening;
    }

    /// The flat-area threshold the last [`Detector::detect`] used (grey levels).
    pub fn last_white_black_diff(&self) -> u8 {
        // SAFETY: td is a valid detector owned by self.
        unsafe { (*self.td).qtp.min_white_black_diff as u8 }
    }

    pub fn settings(&self) -> &DetectorSettings {
        &self.settings
    }

    /// Detects every tag of the configured families, sorted by family, id and position.
    pub fn detect(&mut self, image: &GrayImage) -> Result<Vec<Detection>, DetectorError> {
        let (width, height) = image.dimensions();
        if width > i32::MAX as u32 / 2 || height > i32::MAX as u32 / 2 {
            return Err(DetectorError::ImageTooLarge { width, height });
        }
        self.set_threshold(image);
        let mut out = self.detect_view(image, None);
        sort_detections(&mut out);
        Ok(out)
    }

    /// [`Detector::detect`] in each of `regions` of `image` (clipped to it) only: what a tracked
    /// frame searches ([`crate::tracking`]). The flat-area threshold is the whole image's, and
    /// the coordinates are the whole image's.
    pub fn detect_regions(
        &mut self,
        image: &GrayImage,
        regions: &[Region],
    ) -> Result<Vec<Detection>, DetectorError> {
        let (width, height) = image.dimensions();
        if width > i32::MAX as u32 / 2 || height > i32::MAX as u32 / 2 {
            return Err(DetectorError::ImageTooLarge { width, height });
        }
        self.set_threshold(image);
        let mut out = Vec::new();
        for r in regions {
            let x = r.x.min(width);
            let y = r.y.min(height);
            let clipped = Region {
                x,
                y,
                width: r.width.min(width - x),
                height: r.height.min(height - y),
            };
            if clipped.width > 0 && clipped.height > 0 {
                out.extend(self.detect_view(image, Some(clipped)));
            }
        }
        sort_detections(&mut out);
        Ok(out)
    }

    fn set_threshold(&mut self, image: &GrayImage) {
        let threshold = self
            .settings
            .min_white_black_diff
            .for_image(image, self.settings.quad_decimate);
        // SAFETY: td is a valid detector owned by self; the field is read per detection.
        unsafe { (*self.td).qtp.min_white_black_diff = threshold as i32 };
    }

    /// The C detector on `image` or one region of it (inside the image), in its coordinates.
    fn detect_view(&mut self, image: &GrayImage, region: Option<Region>) -> Vec<Detection> {
        let (width, height) = image.dimensions();
        let r = region.unwrap_or(Region {
            x: 0,
            y: 0,
            width,
            height,
        });
        debug_assert!(r.x + r.width <= width && r.y + r.height <= height);
        let start = r.y as usize * width as usize + r.x as usize;
        // The C library only reads the input image, so it can look at our buffer directly; a
        // region is the same buffer with the image's stride.
        let mut im = sys::image_u8_t {
            width: r.width as i32,
            height: r.height as i32,
            stride: width as i32,
            buf: image.as_raw()[start..].as_ptr() as *mut u8,
        };
        let offset = nalgebra::Vector2::new(f64::from(r.x), f64::from(r.y));
        // SAFETY: im describes rows of `stride` bytes inside a live buffer (the region lies
        // inside the image); td is valid. The returned array and its detections are ours and
        // freed below.
        unsafe {
            let zarray = sys::apriltag_detector_detect(self.td, &mut im);
            let n = (*zarray).size as usize;
            let items = std::slice::from_raw_parts(
                (*zarray).data as *const *mut sys::apriltag_detection_t,
                n,
            );
            let out: Vec<Detection> = items.iter().map(|&d| self.convert(&*d, offset)).collect();
            sys::apriltag_detections_destroy(zarray);
            out
        }
    }

    fn convert(&self, d: &sys::apriltag_detection_t, offset: nalgebra::Vector2<f64>) -> Detection {
        let family = self
            .families
            .iter()
            .find(|h| h.ptr == d.family)
            .map(|h| h.family)
            .unwrap_or(self.settings.families[0]);
        let ours = |p: [f64; 2]| {
            Point2::new(p[0] - APRILTAG_PIXEL_OFFSET, p[1] - APRILTAG_PIXEL_OFFSET) + offset
        };
        Detection {
            family,
            id: d.id as u32,
            hamming: d.hamming as u32,
            decision_margin: d.decision_margin,
            center: ours(d.c),
            corners: [ours(d.p[0]), ours(d.p[1]), ours(d.p[2]), ours(d.p[3])],
            corner_covariance: None,
            corner_standing_covariance: None,
        }
    }
}

/// The C library's order depends on its worker threads; ours must not.
fn sort_detections(out: &mut [Detection]) {
    out.sort_by(|a, b| {
        (a.family, a.id)
            .cmp(&(b.family, b.id))
            .then(a.center.x.total_cmp(&b.center.x))
            .then(a.center.y.total_cmp(&b.center.y))
    });
}

impl Drop for Detector {
    fn drop(&mut self) {
        // SAFETY: td came from apriltag_detector_create and is destroyed once, before the
        // families it refers to (dropped afterwards with self.families).
        unsafe { sys::apriltag_detector_destroy(self.td) };
    }
}

mod point_array {
    use nalgebra::Point2;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(p: &Point2<f64>, s: S) -> Result<S::Ok, S::Error> {
        [p.x, p.y].serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Point2<f64>, D::Error> {
        let [x, y] = <[f64; 2]>::deserialize(d)?;
        Ok(Point2::new(x, y))
    }
}

mod corner_arrays {
    use nalgebra::Point2;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(c: &[Point2<f64>; 4], s: S) -> Result<S::Ok, S::Error> {
        c.map(|p| [p.x, p.y]).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[Point2<f64>; 4], D::Error> {
        let c = <[[f64; 2]; 4]>::deserialize(d)?;
        Ok(c.map(|[x, y]| Point2::new(x, y)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_errors_name_the_field() {
        let s = DetectorSettings {
            quad_decimate: 0.5,
            ..Default::default()
        };
        let msg = s.validate().unwrap_err().to_string();
        assert!(
            msg.contains("quad_decimate") && msg.contains(">= 1"),
            "{msg}"
        );
        let s = DetectorSettings {
            max_hamming: 4,
            ..Default::default()
        };
        assert!(
            s.validate()
                .unwrap_err()
                .to_string()
                .contains("max_hamming")
        );
    }

    #[test]
    fn blank_image_has_no_detections() {
        let mut d = Detector::new(DetectorSettings::default()).unwrap();
        let img = GrayImage::from_pixel(320, 240, image::Luma([128]));
        assert!(d.detect(&img).unwrap().is_empty());
    }
}
