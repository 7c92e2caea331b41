//! Synthetic scene renderer: what a real camera would record of a set of flat tag boards.
//!
//! Each pixel integrates the scene over its area by supersampling (N×N rays through the distorted
//! camera model, intersected with every board's plane), then the image goes through the physical
//! effects a real camera adds: optical blur (defocus, motion), uneven illumination, sensor response
//! (gamma), sensor noise, quantisation and JPEG compression. Tags are drawn from the C library's own
//! code tables. The true corner positions are returned beside the image so tests can compare the
//! *detector's* output with the truth; nothing downstream is ever handed the truth as a detection.
//!
//! Pixel (u, v) covers [u − ½, u + ½] × [v − ½, v + ½] (our convention: (0, 0) is the centre of the
//! top-left pixel).

pub mod analytic;
mod background;
mod effects;
pub mod fixed_camera;
pub mod placement;
pub mod tamper;

use image::GrayImage;
use nalgebra::{Isometry3, Point2, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::camera::CameraModel;
use crate::family::{TagBitmap, TagFamily, UnknownTag};
use crate::marker::{MarkerBoard, MarkerError};

/// A board placed in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedMarker {
    pub board: MarkerBoard,
    /// T_world_marker.
    pub pose: Isometry3<f64>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    pub markers: Vec<PlacedMarker>,
}

/// How the picture is taken. Reflectances and exposure are fractions of the sensor's full scale;
/// noise is in 8-bit grey levels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderSettings {
    /// Rays per pixel along each axis (N×N per pixel).
    pub supersampling: u32,
    pub black_reflectance: f64,
    pub white_reflectance: f64,
    /// Plate margin beyond the tags' bitmaps, in tag cells.
    pub plate_margin_cells: f64,
    /// Reflectance of the even background behind the plates (without `clutter`).
    pub background_reflectance: f64,
    /// Scales scene reflectance to sensor signal.
    pub exposure: f64,
    /// Relative change of illumination from the left to the right edge of the image (0 = even).
    pub illumination_gradient: f64,
    /// Display gamma: the 8-bit value is 255·signal^(1/gamma).
    pub gamma: f64,
    /// Defocus blur, Gaussian σ in pixels (0 = sharp).
    pub defocus_sigma_px: f64,
    /// Motion blur: length of the streak in pixels (0 = none) and its direction in the image.
    pub motion_blur_px: f64,
    pub motion_blur_angle_rad: f64,
    /// Signal-independent sensor noise, σ in grey levels.
    pub read_noise: f64,
    /// Photon noise: σ = shot_noise · sqrt(grey level).
    pub shot_noise: f64,
    /// Re-encode as JPEG at this quality (1–100), as a compressed camera stream would.
    pub jpeg_quality: Option<u8>,
    /// Draw a cluttered background (random shapes) instead of an even grey.
    pub clutter: bool,
    pub seed: u64,
    /// The clutter's seed (None: `seed`). A camera that does not move sees the same background
    /// in every frame: a simulator keeps this fixed while `seed` varies the sensor noise.
    pub background_seed: Option<u64>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings::clean()
    }
}

impl RenderSettings {
    /// Sharp, noise-free and high-contrast: the detector's best case.
    pub fn clean() -> Self {
        RenderSettings {
            supersampling: 4,
            black_reflectance: 0.05,
            white_reflectance: 0.85,
            plate_margin_cells: 1.0,
            background_reflectance: 0.35,
            exposure: 1.0,
            illumination_gradient: 0.0,
            gamma: 1.0,
            defocus_sigma_px: 0.0,
            motion_blur_px: 0.0,
            motion_blur_angle_rad: 0.0,
            read_noise: 0.0,
            shot_noise: 0.0,
            jpeg_quality: None,
            clutter: false,
            seed: 0,
            background_seed: None,
        }
    }

    /// A clean, static measurement camera as issue 15 describes it (the gate's and the clean
    /// calibration's frames, `digsight sim prototype --renderer clean`): [`RenderSettings::clean`]
    /// with a Gaussian blur of σ 0.6 px applied to the pixels and read noise σ 2 grey levels.
    pub fn sharp(seed: u64) -> Self {
        RenderSettings {
            defocus_sigma_px: 0.6,
            read_noise: 2.0,
            seed,
            ..RenderSettings::clean()
        }
    }

    /// An outdoor camera: defocus, modest contrast, uneven light, sensor noise, JPEG and a
    /// cluttered background, chosen so the detector's corner noise (spread over repeated renders
    /// of a static scene, as the paper's fig. 11 measures it) is in the 0.1–0.2 px the paper found
    /// on real cameras. `tests/corner_noise.rs` measures and asserts it.
    ///
    /// The sensor is linear (gamma 1), as measurement cameras are configured: with a display gamma
    /// a blurred edge's grey-level midpoint moves off the true edge, which shrinks or grows every
    /// tag by a fraction of a pixel (measured 0.4–0.8 px of corner bias at gamma 2.2 and 1–2 px
    /// blur) — a bias, not noise, that no covariance would cover.
    pub fn outdoor(seed: u64) -> Self {
        RenderSettings {
            supersampling: 4,
            black_reflectance: 0.12,
            white_reflectance: 0.55,
            plate_margin_cells: 1.0,
            background_reflectance: 0.35,
            exposure: 1.0,
            illumination_gradient: 0.25,
            gamma: 1.0,
            defocus_sigma_px: 2.0,
            motion_blur_px: 0.0,
            motion_blur_angle_rad: 0.0,
            read_noise: 8.0,
            shot_noise: 0.0,
            jpeg_quality: Some(75),
            clutter: true,
            seed,
            background_seed: None,
        }
    }

    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    pub fn validate(&self) -> Result<(), RenderError> {
        let bad =
            |field: &'static str, expected: &'static str| RenderError::Setting { field, expected };
        if !(1..=16).contains(&self.supersampling) {
            return Err(bad("supersampling", "1 to 16 rays per axis"));
        }
        let unit = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
        if !unit(self.black_reflectance) || !unit(self.white_reflectance) {
            return Err(bad("black/white_reflectance", "fractions in [0, 1]"));
        }
        if !unit(self.background_reflectance) {
            return Err(bad("background_reflectance", "a fraction in [0, 1]"));
        }
        let non_negative = [
            ("plate_margin_cells", self.plate_margin_cells),
            ("exposure", self.exposure),
            ("defocus_sigma_px", self.defocus_sigma_px),
            ("motion_blur_px", self.motion_blur_px),
            ("read_noise", self.read_noise),
            ("shot_noise", self.shot_noise),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, "a finite number >= 0"));
            }
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0) {
            return Err(bad("gamma", "a number > 0"));
        }
        if !(self.illumination_gradient.is_finite() && self.illumination_gradient.abs() < 1.0) {
            return Err(bad("illumination_gradient", "a number in (-1, 1)"));
        }
        if self.jpeg_quality.is_some_and(|q| !(1..=100).contains(&q)) {
            return Err(bad("jpeg_quality", "1 to 100"));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    #[error("render setting `{field}`: expected {expected}")]
    Setting {
        field: &'static str,
        expected: &'static str,
    },
    #[error("marker {index} of the scene is invalid")]
    Marker {
        index: usize,
        #[source]
        source: MarkerError,
    },
    #[error(transparent)]
    Tag(#[from] UnknownTag),
    #[error("invalid camera: {0}")]
    Camera(String),
    #[error("JPEG round trip failed: {0}")]
    Jpeg(String),
}

/// The true image position of one tag's corners (AprilTag's order, our pixel convention).
#[derive(Debug, Clone, PartialEq)]
pub struct TruthTag {
    /// Index into `Scene::markers`.
    pub marker: usize,
    pub family: TagFamily,
    pub id: u32,
    pub corners: [Point2<f64>; 4],
    /// All four corners in front of the camera and on the sensor, and the face turned to it.
    pub in_view: bool,
}

#[derive(Debug, Clone)]
pub struct Rendered {
    pub image: GrayImage,
    pub truth: Vec<TruthTag>,
}

impl Rendered {
    pub fn truth_for(&self, family: TagFamily, id: u32) -> Option<&TruthTag> {
        self.truth.iter().find(|t| t.family == family && t.id == id)
    }
}

/// Renders what a camera at `t_world_camera` sees of the scene.
pub fn render(
    camera: &CameraModel,
    t_world_camera: &Isometry3<f64>,
    scene: &Scene,
    settings: &RenderSettings,
) -> Result<Rendered, RenderError> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let lit = through_the_lens(camera, t_world_camera, &scene.markers, settings)?;
    let image = effects::sense(&lit.optics, w, h, settings)?;
    Ok(Rendered {
        image,
        truth: truth(camera, t_world_camera, scene),
    })
}

/// A scene's light through the lens, and what went into it.
struct Lit {
    /// The background's light alone.
    background: Vec<f32>,
    rasters: Vec<BoardRaster>,
    /// The whole picture after the optics (illumination, blur), before the sensor.
    optics: Vec<f32>,
}

/// The background and the `markers`' plates (their rays jittered by the settings' seed), through
/// the optics.
fn through_the_lens(
    camera: &CameraModel,
    t_world_camera: &Isometry3<f64>,
    markers: &[PlacedMarker],
    settings: &RenderSettings,
) -> Result<Lit, RenderError> {
    settings.validate()?;
    camera
        .validate()
        .map_err(|e| RenderError::Camera(e.to_string()))?;
    let rasters = rasters(camera, t_world_camera, markers, settings, 0)?;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let background = background::render(w, h, settings);
    let mut radiance = background.clone();
    draw_boards(
        camera,
        &rasters.iter().collect::<Vec<_>>(),
        settings.supersampling,
        settings.seed,
        &mut radiance,
        Window::whole(w, h),
    );
    let optics = effects::optics(radiance, w, h, (0, w), settings);
    Ok(Lit {
        background,
        rasters,
        optics,
    })
}

/// The rasters of `markers`, the first of them marker `first` of the scene (for errors).
fn rasters(
    camera: &CameraModel,
    t_world_camera: &Isometry3<f64>,
    markers: &[PlacedMarker],
    settings: &RenderSettings,
    first: usize,
) -> Result<Vec<BoardRaster>, RenderError> {
    markers
        .iter()
        .enumerate()
        .map(|(i, m)| BoardRaster::new(camera, t_world_camera, m, settings, first + i))
        .collect()
}

/// What one board needs for ray casting, in the camera's terms.
struct BoardRaster {
    /// Camera centre in the marker frame.
    origin: Vector3<f64>,
    /// Rotation from camera to marker coordinates.
    r_marker_camera: nalgebra::Rotation3<f64>,
    front_facing: bool,
    half_plate: (f64, f64),
    board: MarkerBoard,
    bitmaps: Vec<std::sync::Arc<TagBitmap>>,
    cell: f64,
    reflectance: (f64, f64),
    /// Pixel rows and columns the board can cover: [u0, u1) × [v0, v1).
    bbox: Option<(usize, usize, usize, usize)>,
}

/// Reflectance of a board's back.
const BACK_REFLECTANCE: f64 = 0.3;

impl BoardRaster {
    fn new(
        camera: &CameraModel,
        t_world_camera: &Isometry3<f64>,
        marker: &PlacedMarker,
        settings: &RenderSettings,
        index: usize,
    ) -> Result<Self, RenderError> {
        let board = &marker.board;
        board
            .validate()
            .map_err(|source| RenderError::Marker { index, source })?;
        let t_marker_camera = marker.pose.inverse() * t_world_camera;
        let origin = t_marker_camera.translation.vector;
        let cell = board.tag_size / board.family.width_at_border() as f64;
        let (hx, hy) = board.half_extent();
        let margin = settings.plate_margin_cells * cell;
        let half_plate = (hx + margin, hy + margin);
        let bitmaps = board
            .ids
            .iter()
            .map(|&id| board.family.cached_bitmap(id))
            .collect::<Result<Vec<_>, _>>()?;
        let t_camera_marker = t_marker_camera.inverse();
        Ok(BoardRaster {
            origin,
            r_marker_camera: t_marker_camera.rotation.to_rotation_matrix(),
            // The marker's z points into the board, so its front faces cameras at negative z.
            front_facing: origin.z < 0.0,
            half_plate,
            bbox: plate_bbox(camera, &t_camera_marker, half_plate),
            board: board.clone(),
            bitmaps,
            cell,
            reflectance: (settings.black_reflectance, settings.white_reflectance),
        })
    }

    /// The pixels the plate can cover.
    fn window(&self) -> Option<Window> {
        self.bbox.map(|(u0, u1, v0, v1)| Window { u0, u1, v0, v1 })
    }

    /// Where a camera ray (x, y, 1) meets the plate.
    fn hit(&self, ray: &Vector3<f64>) -> Option<Hit> {
        let d = self.r_marker_camera * ray;
        if d.z.abs() < 1e-12 {
            return None;
        }
        let s = -self.origin.z / d.z;
        if s <= 0.0 {
            return None;
        }
        let x = self.origin.x + s * d.x;
        let y = self.origin.y + s * d.y;
        if x.abs() > self.half_plate.0 || y.abs() > self.half_plate.1 {
            return None;
        }
        let board = self as *const BoardRaster as usize;
        if !self.front_facing {
            return Some(Hit {
                depth: s,
                reflectance: BACK_REFLECTANCE,
                patch: (board, u32::MAX, 0, 0),
            });
        }
        let (reflectance, (tag, i, j)) = self.reflectance_at(x, y);
        Some(Hit {
            depth: s,
            reflectance,
            patch: (board, tag, i, j),
        })
    }

    /// The reflectance at (x, y) on the plate, and the cell it is in: its tag's index and the
    /// cell's column and row in that tag's grid (extended over the plate's margin).
    fn reflectance_at(&self, x: f64, y: f64) -> (f64, (u32, i64, i64)) {
        let b = &self.board;
        let pitch = b.pitch();
        let col = floor(x / pitch + b.cols as f64 / 2.0);
        let row = floor(y / pitch + b.rows as f64 / 2.0);
        let col = col.clamp(0.0, b.cols as f64 - 1.0);
        let row = row.clamp(0.0, b.rows as f64 - 1.0);
        let cx = (col - (b.cols as f64 - 1.0) / 2.0) * pitch;
        let cy = (row - (b.rows as f64 - 1.0) / 2.0) * pitch;
        let bitmap = &self.bitmaps[row as usize * b.cols as usize + col as usize];
        let half = bitmap.width as f64 / 2.0;
        let i = floor((x - cx) / self.cell + half);
        let j = floor((y - cy) / self.cell + half);
        let inside = |v: f64| v >= 0.0 && v < bitmap.width as f64;
        let white = !(inside(i) && inside(j)) || bitmap.is_white(i as usize, j as usize);
        let cell = (
            (row as usize * b.cols as usize + col as usize) as u32,
            i as i64,
            j as i64,
        );
        if white {
            (self.reflectance.1, cell)
        } else {
            (self.reflectance.0, cell)
        }
    }
}

/// Where a ray meets a plate: its depth along the ray, the reflectance there, and the patch of
/// the plate it is in (the board, and a cell of one of its tags' grids, or the board's back).
/// Each patch is convex and of one reflectance, so a pixel whose four corners meet one patch,
/// nearest, is covered by it wholly.
#[derive(Debug, Clone, Copy)]
struct Hit {
    depth: f64,
    reflectance: f64,
    patch: (usize, u32, i64, i64),
}

/// ⌊x⌋ without the library call `f64::floor` is on a baseline x86-64 (no SSE4.1): the renderer
/// takes four a ray. Exact for |x| < 2⁶³, which a cell index is.
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if !x.is_finite() {
        x
    } else if t > x {
        t - 1.0
    } else {
        t
    }
}

/// Pixel box that holds the plate's image, or None when none of it can be seen.
fn plate_bbox(
    camera: &CameraModel,
    t_camera_marker: &Isometry3<f64>,
    (hx, hy): (f64, f64),
) -> Option<(usize, usize, usize, usize)> {
    const STEPS: usize = 16;
    let (w, h) = (camera.width as f64, camera.height as f64);
    let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    let corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)];
    for k in 0..4 {
        let (a, b) = (corners[k], corners[(k + 1) % 4]);
        for s in 0..STEPS {
            let t = s as f64 / STEPS as f64;
            let p = Point3::new(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), 0.0);
            let pc = t_camera_marker * p;
            match camera.project(&pc) {
                Ok(px) => {
                    lo = lo.inf(&px);
                    hi = hi.sup(&px);
                }
                // Part of the plate is behind the camera: it may cover anything in view.
                Err(_) => return Some((0, w as usize, 0, h as usize)),
            }
        }
    }
    // Distortion can bend an edge beyond its sampled points; a few pixels of slack cover it.
    let pad = 3.0;
    let u0 = (lo.x - pad).floor().max(0.0);
    let v0 = (lo.y - pad).floor().max(0.0);
    let u1 = (hi.x + pad).ceil().min(w);
    let v1 = (hi.y + pad).ceil().min(h);
    (u0 < u1 && v0 < v1).then_some((u0 as usize, u1 as usize, v0 as usize, v1 as usize))
}

/// Supersamples each pixel the boards may cover with N×N jittered (stratified) rays. A regular
/// grid would quantise every straight edge's position to 1/N px — a bias of up to 1/(2N) px that
/// no amount of blur removes; a random position within each stratum makes the coverage an unbiased
/// estimate, and its small error is different from pixel to pixel, so it averages out along an
/// edge.
/// `radiance` holds `window` of the image (row-major, the window's width), the background's
/// light there; the boards are drawn over it.
fn draw_boards(
    camera: &CameraModel,
    boards: &[&BoardRaster],
    n: u32,
    seed: u64,
    radiance: &mut [f32],
    window: Window,
) {
    let n = n as usize;
    let inv_n = 1.0 / n as f64;
    let inv_samples = 1.0 / (n * n) as f64;
    radiance
        .par_chunks_mut(window.width())
        .enumerate()
        .for_each(|(row_index, row)| {
            let v = window.v0 + row_index;
            let covering: Vec<&BoardRaster> = boards
                .iter()
                .copied()
                .filter(|b| b.bbox.is_some_and(|(_, _, v0, v1)| v >= v0 && v < v1))
                .collect();
            if covering.is_empty() {
                return;
            }
            let mut here: Vec<&BoardRaster> = Vec::with_capacity(covering.len());
            let mut before: Vec<&BoardRaster> = Vec::with_capacity(covering.len());
            // The previous pixel's right corners (top, bottom), while the plates stay the same.
            let mut left: Option<[Option<Hit>; 2]> = None;
            for (column, value) in row.iter_mut().enumerate() {
                let u = window.u0 + column;
                here.clear();
                here.extend(
                    covering
                        .iter()
                        .copied()
                        .filter(|b| b.bbox.is_some_and(|(u0, u1, _, _)| u >= u0 && u < u1)),
                );
                if here.is_empty() {
                    left = None;
                    continue;
                }
                let same_plates = here.len() == before.len()
                    && here.iter().zip(&before).all(|(a, b)| std::ptr::eq(*a, *b));
                if !same_plates {
                    left = None;
                    before.clone_from(&here);
                }
                let [top_left, bottom_left] = left.unwrap_or_else(|| {
                    [
                        corner_hit(camera, &here, u, v, false, false),
                        corner_hit(camera, &here, u, v, false, true),
                    ]
                });
                let right = [
                    corner_hit(camera, &here, u, v, true, false),
                    corner_hit(camera, &here, u, v, true, true),
                ];
                left = Some(right);
                // Inside one cell (most of a plate's pixels) the rays would all agree.
                let patch = top_left.map(|h| h.patch);
                if patch.is_some()
                    && [bottom_left, right[0], right[1]]
                        .iter()
                        .all(|h| h.map(|h| h.patch) == patch)
                {
                    *value = top_left.map_or(0.0, |h| h.reflectance) as f32;
                    continue;
                }
                let background = *value as f64;
                let mut jitter = PixelRng::new(seed, u, v);
                let mut sum = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        let dx = (j as f64 + jitter.next_unit()) * inv_n - 0.5;
                        let dy = (i as f64 + jitter.next_unit()) * inv_n - 0.5;
                        let pixel = Point2::new(u as f64 + dx, v as f64 + dy);
                        sum += match camera.unproject(&pixel) {
                            Ok(ray) => {
                                nearest_hit(&here, &ray).map_or(background, |h| h.reflectance)
                            }
                            Err(_) => background,
                        };
                    }
                }
                *value = (sum * inv_samples) as f32;
            }
        });
}

/// A rectangle of the image's pixels: columns [u0, u1), rows [v0, v1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Window {
    u0: usize,
    u1: usize,
    v0: usize,
    v1: usize,
}

impl Window {
    fn whole(width: usize, height: usize) -> Self {
        Window {
            u0: 0,
            u1: width,
            v0: 0,
            v1: height,
        }
    }

    fn width(&self) -> usize {
        self.u1 - self.u0
    }

    fn height(&self) -> usize {
        self.v1 - self.v0
    }

    /// This window grown by `by` pixels on every side, within a `width` × `height` image.
    fn grown(&self, by: usize, width: usize, height: usize) -> Self {
        Window {
            u0: self.u0.saturating_sub(by),
            u1: (self.u1 + by).min(width),
            v0: self.v0.saturating_sub(by),
            v1: (self.v1 + by).min(height),
        }
    }

    fn union(&self, other: &Window) -> Self {
        Window {
            u0: self.u0.min(other.u0),
            u1: self.u1.max(other.u1),
            v0: self.v0.min(other.v0),
            v1: self.v1.max(other.v1),
        }
    }

    fn overlaps(&self, other: &Window) -> bool {
        self.u0 < other.u1 && other.u0 < self.u1 && self.v0 < other.v1 && other.v0 < self.v1
    }
}

/// A small counter-based generator (SplitMix64) keyed by the pixel, so rows can be rendered in
/// parallel and every render of the same seed is identical.
struct PixelRng(u64);

impl PixelRng {
    fn new(seed: u64, u: usize, v: usize) -> Self {
        PixelRng(seed ^ ((u as u64) << 32 | v as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
    }

    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn nearest_hit(boards: &[&BoardRaster], ray: &Vector3<f64>) -> Option<Hit> {
    boards
        .iter()
        .filter_map(|b| b.hit(ray))
        .min_by(|a, b| a.depth.total_cmp(&b.depth))
}

/// The nearest plate a pixel's corner (u − ½ or u + ½ by `right`, v ± ½ by `bottom`) sees.
fn corner_hit(
    camera: &CameraModel,
    boards: &[&BoardRaster],
    u: usize,
    v: usize,
    right: bool,
    bottom: bool,
) -> Option<Hit> {
    let offset = |far: bool| if far { 0.5 } else { -0.5 };
    let corner = Point2::new(u as f64 + offset(right), v as f64 + offset(bottom));
    camera
        .unproject(&corner)
        .ok()
        .and_then(|ray| nearest_hit(boards, &ray))
}

fn truth(camera: &CameraModel, t_world_camera: &Isometry3<f64>, scene: &Scene) -> Vec<TruthTag> {
    let t_camera_world = t_world_camera.inverse();
    let mut out = Vec::new();
    for (index, m) in scene.markers.iter().enumerate() {
        let t_camera_marker = t_camera_world * m.pose;
        let front = (t_camera_marker.inverse().translation.vector.z) < 0.0;
        for tag in m.board.tags() {
            let projected = m
                .board
                .tag_corners(&tag)
                .map(|c| camera.project(&(t_camera_marker * c)));
            let in_view = front
                && projected
                    .iter()
                    .all(|p| p.as_ref().is_ok_and(|p| camera.contains(p)));
            let corners = projected.map(|p| p.unwrap_or(Point2::new(f64::NAN, f64::NAN)));
            out.push(TruthTag {
                marker: index,
                family: m.board.family,
                id: tag.id,
                corners,
                in_view,
            });
        }
    }
    out
}
