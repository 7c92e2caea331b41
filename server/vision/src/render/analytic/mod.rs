//! A second, independent scene renderer: exact area coverage of each tag's polygons, no
//! supersampling. It exists so that no accuracy or NEES claim rests on one renderer (issue 15);
//! it shares with [`crate::render`] only the camera model, the tag bitmaps, the marker geometry
//! and the output types, none of its rasterisation.
//!
//! # Method
//!
//! 1. **Geometry.** Every board is a white plate (its tags' bitmaps plus
//!    `plate_margin_cells` of plate; 0 leaves only the bitmap's own quiet zone) against a uniform
//!    background; every black bitmap cell is a square in the marker plane. Through a pinhole
//!    camera a plane square is an exact quadrilateral in the image (a homography maps lines to
//!    lines), so each cell becomes a 4-vertex polygon. With lens distortion each cell edge is
//!    split into `n` equal parts in the marker plane, the same `n` for the whole tag so that
//!    neighbouring cells share their vertices exactly; `n` doubles until the chord's midpoint is
//!    within ½·[`CHORD_TOLERANCE_PX`] of the projected curve on every segment, so the straight
//!    segments are within [`CHORD_TOLERANCE_PX`] = 1e-4 px of the true edge (tested by dense
//!    sampling of the curve).
//! 2. **Coverage.** Each pixel's value is the exact fraction of its square each polygon covers
//!    (Sutherland–Hodgman clipping against the pixel, then the shoelace area; see `polygon`):
//!    plate and cells combine linearly, `background·(1 − A_plate) + white·(A_plate − A_black) +
//!    black·A_black`, which is exact since the cells tile the plate without overlap. Boards are
//!    composited far to near by their coverage, exact except in pixels where one board's edge
//!    crosses another's. Error: rounding only, < 1e-12 of a pixel's area.
//! 3. **Optics.** With a PSF the coverage is computed on `psf_subcells`² exact sub-cells per pixel,
//!    convolved with the PSF's integral over each sub-cell, and summed back to pixels (see `psf`):
//!    a lattice quadrature of the pixel-integrated, blurred scene. The sum of light is kept
//!    exactly, and an edge's centroid exactly (symmetric kernels; an edge's position from the
//!    sum of a row's coverage comes back to 1e-9 px with or without blur); the profile's shape
//!    error is second order in 1/`psf_subcells`. Measured against closed-form edge profiles
//!    (`tests/analytic_render.rs`), at 8 sub-cells it is at most 6e-4 of the contrast for
//!    Gaussian σ ≥ 0.4 px and disks r ≥ 0.8 px, 8e-4 for a 1.5 px box (0.15–0.2 grey levels at
//!    full contrast); at 4 sub-cells 5e-3, at 2 about 2e-2. The default
//!    ([`Psf::default_subcells`]: 8, or 4 once the blur's σ reaches 1.5 px, where 4 sub-cells
//!    already meet 6e-4) holds 8e-4 everywhere measured.
//! 4. **Sensor.** `255·signal^(1/gamma)`, plus Gaussian noise of σ `noise_grey_levels` (seeded),
//!    rounded to 8 bits.
//!
//! Pixel (u, v) covers [u − ½, u + ½] × [v − ½, v + ½]: (0, 0) is the centre of the top-left pixel.
//! Truth corners are the camera model's projections of the black squares' corners, in
//! AprilTag's order, in that convention.
//!
//! Limits: a board that lies partly behind the camera is refused (`StraddlesCamera`) rather than
//! clipped; a board wholly behind it is left out.

mod polygon;
mod psf;

pub use polygon::{Grid, pixel_coverage, signed_area};
pub use psf::Psf;

use image::GrayImage;
use nalgebra::{Isometry3, Point2, Point3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::{Rendered, Scene, TruthTag};
use crate::camera::{CameraError, CameraModel, MIN_DEPTH};
use crate::family::UnknownTag;
use crate::marker::MarkerError;

/// Largest distance (pixels) between a distorted cell edge and the straight segments that stand
/// in for it.
pub const CHORD_TOLERANCE_PX: f64 = 1e-4;
/// Most parts a cell edge may be split into; a lens that bends a cell's edge more is refused.
pub const MAX_SUBDIVISIONS: u32 = 1024;

/// How the picture is taken. Reflectances are fractions of the sensor's full scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalyticSettings {
    pub black_reflectance: f64,
    pub white_reflectance: f64,
    /// What lies around the plates.
    pub background_reflectance: f64,
    /// Reflectance of a board seen from behind.
    pub back_reflectance: f64,
    /// Plate beyond the tags' bitmaps, in tag cells (0: only the bitmap's quiet zone).
    pub plate_margin_cells: f64,
    pub psf: Psf,
    /// Sub-cells per pixel axis for the PSF's quadrature (1–16); None chooses by the blur's size
    /// ([`Psf::default_subcells`]). Unused without a PSF.
    pub psf_subcells: Option<u32>,
    /// Display gamma: the 8-bit value is 255·signal^(1/gamma).
    pub gamma: f64,
    /// Sensor noise, σ in grey levels.
    pub noise_grey_levels: f64,
    pub seed: u64,
}

impl Default for AnalyticSettings {
    fn default() -> Self {
        AnalyticSettings {
            black_reflectance: 0.05,
            white_reflectance: 0.85,
            background_reflectance: 0.35,
            back_reflectance: 0.3,
            plate_margin_cells: 1.0,
            psf: Psf::None,
            psf_subcells: None,
            gamma: 1.0,
            noise_grey_levels: 0.0,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalyticError {
    #[error("analytic render setting `{field}`: expected {expected}")]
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
    #[error("invalid camera")]
    Camera(#[from] CameraError),
    #[error("marker {index} lies partly behind the camera; this renderer does not clip it")]
    StraddlesCamera { index: usize },
    #[error(
        "marker {index}: the lens bends its edges more than {MAX_SUBDIVISIONS} segments per cell \
         edge can follow within {CHORD_TOLERANCE_PX} px"
    )]
    Subdivision { index: usize },
}

impl AnalyticSettings {
    pub fn validate(&self) -> Result<(), AnalyticError> {
        let bad = |field, expected| Err(AnalyticError::Setting { field, expected });
        let unit = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
        let reflectances = [
            self.black_reflectance,
            self.white_reflectance,
            self.background_reflectance,
            self.back_reflectance,
        ];
        if !reflectances.into_iter().all(unit) {
            return bad("*_reflectance", "fractions in [0, 1]");
        }
        if !(self.plate_margin_cells.is_finite() && self.plate_margin_cells >= 0.0) {
            return bad("plate_margin_cells", "a finite number >= 0");
        }
        if !self.psf.is_valid() {
            return bad("psf", "a finite, positive size");
        }
        if self.psf_subcells.is_some_and(|s| !(1..=16).contains(&s)) {
            return bad("psf_subcells", "1 to 16 per pixel axis");
        }
        if !(self.gamma.is_finite() && self.gamma > 0.0) {
            return bad("gamma", "a number > 0");
        }
        if !(self.noise_grey_levels.is_finite() && self.noise_grey_levels >= 0.0) {
            return bad("noise_grey_levels", "a finite number >= 0");
        }
        Ok(())
    }
}

/// One board's shapes in the image, pixel coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardPolygons {
    /// Index into `Scene::markers`.
    pub marker: usize,
    /// Distance from the camera centre to the board's centre, metres (compositing order).
    pub distance: f64,
    pub front_facing: bool,
    pub plate: Vec<Point2<f64>>,
    /// Every black cell of every tag (none for a board seen from behind).
    pub black_cells: Vec<Vec<Point2<f64>>>,
    /// Segments per cell edge of each tag (1 without distortion), and per plate edge.
    pub cell_subdivisions: Vec<u32>,
    pub plate_subdivisions: u32,
}

/// The light reaching each pixel before the sensor: linear, fraction of full scale, row-major.
#[derive(Debug, Clone)]
pub struct LinearRender {
    pub width: usize,
    pub height: usize,
    pub signal: Vec<f64>,
    pub truth: Vec<TruthTag>,
}

/// Renders what a camera at `t_world_camera` sees: the same call as [`crate::render::render`].
pub fn render(
    camera: &CameraModel,
    t_world_camera: &Isometry3<f64>,
    scene: &Scene,
    settings: &AnalyticSettings,
) -> Result<Rendered, AnalyticError> {
    let linear = render_linear(camera, t_world_camera, scene, settings)?;
    expose(&linear, settings)
}

/// The sensor: gamma, noise and 8-bit quantisation of a linear render (only `gamma`,
/// `noise_grey_levels` and `seed` of the settings are used, so one linear render can be exposed
/// with many noise seeds).
pub fn expose(
    linear: &LinearRender,
    settings: &AnalyticSettings,
) -> Result<Rendered, AnalyticError> {
    settings.validate()?;
    let mut rng = StdRng::seed_from_u64(settings.seed);
    let pixels: Vec<u8> = linear
        .signal
        .iter()
        .map(|&s| {
            let mut v = 255.0 * s.clamp(0.0, 1.0).powf(1.0 / settings.gamma);
            if settings.noise_grey_levels > 0.0 {
                let z: f64 = StandardNormal.sample(&mut rng);
                v += settings.noise_grey_levels * z;
            }
            v.round().clamp(0.0, 255.0) as u8
        })
        .collect();
    let image = GrayImage::from_raw(linear.width as u32, linear.height as u32, pixels).ok_or(
        AnalyticError::Setting {
            field: "image",
            expected: "a buffer of width × height pixels",
        },
    )?;
    Ok(Rendered {
        image,
        truth: linear.truth.clone(),
    })
}

/// The exact, blurred light on the sensor, before gamma, noise and quantisation.
pub fn render_linear(
    camera: &CameraModel,
    t_world_camera: &Isometry3<f64>,
    scene: &Scene,
    settings: &AnalyticSettings,
) -> Result<LinearRender, AnalyticError> {
    settings.validate()?;
    let mut boards = scene_polygons(camera, t_world_camera, scene, settings)?;
    // Far to near, so nearer boards cover farther ones.
    boards.sort_by(|a, b| b.distance.total_cmp(&a.distance));
    let (width, height) = (camera.width as usize, camera.height as usize);
    let mut signal = vec![settings.background_reflectance; width * height];

    let (s, kernel) = match settings.psf {
        Psf::None => (1usize, Psf::None.kernel(1.0)),
        psf => {
            let s = settings.psf_subcells.unwrap_or(psf.default_subcells()) as usize;
            (s, psf.kernel(1.0 / s as f64))
        }
    };
    let h = 1.0 / s as f64;
    let reach = kernel.reach();
    let reach_px = reach as f64 * h;

    let truth = truth(camera, t_world_camera, scene);
    // Pixels a board's light can reach: its plate's box grown by the PSF's reach. Boards whose
    // boxes meet are drawn together (the nearer covers the farther); the others each on a grid
    // of their own, so two small tags far apart do not cost the whole image between them.
    let boxes: Vec<Option<PixelBox>> = boards
        .iter()
        .map(|b| PixelBox::around(&b.plate, reach_px, width, height))
        .collect();
    let mut clusters: Vec<(PixelBox, Vec<usize>)> = boxes
        .iter()
        .enumerate()
        .filter_map(|(i, b)| b.map(|b| (b, vec![i])))
        .collect();
    let mut merged = true;
    while merged {
        merged = false;
        'pairs: for i in 0..clusters.len() {
            for j in i + 1..clusters.len() {
                if clusters[i].0.meets(&clusters[j].0, reach_px) {
                    let (other, members) = clusters.swap_remove(j);
                    clusters[i].0 = clusters[i].0.union(&other);
                    clusters[i].1.extend(members);
                    merged = true;
                    break 'pairs;
                }
            }
        }
    }
    for (area, mut members) in clusters {
        // Far to near within the cluster, as the boards are sorted.
        members.sort_unstable();
        let (u0, u1, v0, v1) = (area.u0, area.u1, area.v0, area.v1);
        // Sub-cell grid: the output pixels plus the kernel's reach on every side.
        let grid = Grid {
            x0: u0 as f64 - 0.5 - reach_px,
            y0: v0 as f64 - 0.5 - reach_px,
            cell: h,
            nx: (u1 - u0) * s + 2 * reach,
            ny: (v1 - v0) * s + 2 * reach,
        };
        let cells = grid.nx * grid.ny;
        let mut light = vec![settings.background_reflectance; cells];
        let mut plate = vec![0.0; cells];
        let mut black = vec![0.0; cells];
        for board in members.iter().map(|&i| &boards[i]) {
            plate.fill(0.0);
            black.fill(0.0);
            polygon::accumulate(&board.plate, &grid, 1.0, &mut plate);
            for cell in &board.black_cells {
                polygon::accumulate(cell, &grid, 1.0, &mut black);
            }
            let face = if board.front_facing {
                settings.white_reflectance
            } else {
                settings.back_reflectance
            };
            for ((l, &a), &b) in light.iter_mut().zip(&plate).zip(&black) {
                *l = *l * (1.0 - a) + face * (a - b) + settings.black_reflectance * b;
            }
        }
        let blurred = kernel.apply(&light, grid.nx, grid.ny);
        let ox = grid.nx - 2 * reach;
        let inv = 1.0 / (s * s) as f64;
        for v in v0..v1 {
            for u in u0..u1 {
                let (i0, j0) = ((u - u0) * s, (v - v0) * s);
                let mut sum = 0.0;
                for j in j0..j0 + s {
                    sum += blurred[j * ox + i0..j * ox + i0 + s].iter().sum::<f64>();
                }
                signal[v * width + u] = sum * inv;
            }
        }
    }
    Ok(LinearRender {
        width,
        height,
        signal,
        truth,
    })
}

/// A range of output pixels, `u0..u1` × `v0..v1`.
#[derive(Debug, Clone, Copy)]
struct PixelBox {
    u0: usize,
    u1: usize,
    v0: usize,
    v1: usize,
}

impl PixelBox {
    /// The pixels whose light the polygon can reach through a PSF of `reach_px`; None if it
    /// lies outside the image.
    fn around(polygon: &[Point2<f64>], reach_px: f64, width: usize, height: usize) -> Option<Self> {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in polygon {
            lo = [lo[0].min(p.x), lo[1].min(p.y)];
            hi = [hi[0].max(p.x), hi[1].max(p.y)];
        }
        let span = |lo: f64, hi: f64, n: usize| -> Option<(usize, usize)> {
            let a = (lo - reach_px - 0.5).ceil().max(0.0);
            let b = (hi + reach_px + 0.5).floor().min(n as f64 - 1.0);
            (a.is_finite() && b.is_finite() && a <= b).then_some((a as usize, b as usize + 1))
        };
        let ((u0, u1), (v0, v1)) = (span(lo[0], hi[0], width)?, span(lo[1], hi[1], height)?);
        Some(PixelBox { u0, u1, v0, v1 })
    }

    /// Whether light drawn for one box can reach the other's pixels.
    fn meets(&self, other: &PixelBox, reach_px: f64) -> bool {
        let gap = |a0: usize, a1: usize, b0: usize, b1: usize| {
            (b0 as f64 - a1 as f64).max(a0 as f64 - b1 as f64)
        };
        let margin = 2.0 * reach_px + 1.0;
        gap(self.u0, self.u1, other.u0, other.u1) < margin
            && gap(self.v0, self.v1, other.v0, other.v1) < margin
    }

    fn union(&self, other: &PixelBox) -> PixelBox {
        PixelBox {
            u0: self.u0.min(other.u0),
            u1: self.u1.max(other.u1),
            v0: self.v0.min(other.v0),
            v1: self.v1.max(other.v1),
        }
    }
}

/// Every board's plate and black cells as image polygons.
pub fn scene_polygons(
    camera: &CameraModel,
    t_world_camera: &Isometry3<f64>,
    scene: &Scene,
    settings: &AnalyticSettings,
) -> Result<Vec<BoardPolygons>, AnalyticError> {
    camera.validate()?;
    let t_camera_world = t_world_camera.inverse();
    let mut out = Vec::new();
    for (index, marker) in scene.markers.iter().enumerate() {
        let board = &marker.board;
        board
            .validate()
            .map_err(|source| AnalyticError::Marker { index, source })?;
        let t_camera_marker = t_camera_world * marker.pose;
        let cell = board.tag_size / board.family.width_at_border() as f64;
        let (hx, hy) = board.half_extent();
        let margin = settings.plate_margin_cells * cell;
        let (px, py) = (hx + margin, hy + margin);
        let plate_corners = [(-px, -py), (px, -py), (px, py), (-px, py)];
        let depths = plate_corners.map(|(x, y)| (t_camera_marker * Point3::new(x, y, 0.0)).z);
        if depths.iter().all(|&z| z < MIN_DEPTH) {
            continue;
        }
        if depths.iter().any(|&z| z < MIN_DEPTH) {
            return Err(AnalyticError::StraddlesCamera { index });
        }
        let projector = Projector {
            camera,
            t_camera_marker: &t_camera_marker,
        };
        // The marker's z points into the board: its face is turned to cameras at negative z.
        let front_facing = (t_camera_marker.inverse().translation.vector.z) < 0.0;
        let plate_n = projector.subdivisions(index, &|n| {
            let mut segs = Vec::new();
            for k in 0..4 {
                let (a, b) = (plate_corners[k], plate_corners[(k + 1) % 4]);
                segs.extend(split(a, b, n));
            }
            segs
        })?;
        let mut plate = Vec::with_capacity(4 * plate_n as usize);
        for k in 0..4 {
            let (a, b) = (plate_corners[k], plate_corners[(k + 1) % 4]);
            for t in 0..plate_n {
                let f = t as f64 / plate_n as f64;
                plate.push(projector.at(a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))?);
            }
        }
        let mut black_cells = Vec::new();
        let mut cell_subdivisions = Vec::new();
        if front_facing {
            for tag in board.tags() {
                let bitmap = board.family.cached_bitmap(tag.id)?;
                let w = bitmap.width;
                let half = w as f64 / 2.0;
                // Lattice point (a, b) of a tag split n ways per cell, in the marker plane; built
                // from integers so that cells sharing an edge share its vertices bit for bit.
                let lattice = |a: usize, b: usize, n: usize| {
                    (
                        tag.centre.x + (a as f64 / n as f64 - half) * cell,
                        tag.centre.y + (b as f64 / n as f64 - half) * cell,
                    )
                };
                let n = projector.subdivisions(index, &|n| {
                    let n = n as usize;
                    let mut segs = Vec::new();
                    for line in 0..=w {
                        for k in 0..w * n {
                            segs.push((lattice(line * n, k, n), lattice(line * n, k + 1, n)));
                            segs.push((lattice(k, line * n, n), lattice(k + 1, line * n, n)));
                        }
                    }
                    segs
                })? as usize;
                cell_subdivisions.push(n as u32);
                let side = w * n + 1;
                let mut points = vec![None; side * side];
                let mut at = |a: usize, b: usize| -> Result<Point2<f64>, AnalyticError> {
                    if let Some(p) = points[b * side + a] {
                        return Ok(p);
                    }
                    let (x, y) = lattice(a, b, n);
                    let p = projector.at(x, y)?;
                    points[b * side + a] = Some(p);
                    Ok(p)
                };
                for row in 0..w {
                    for col in 0..w {
                        if bitmap.is_white(col, row) {
                            continue;
                        }
                        let (a0, b0) = (col * n, row * n);
                        let (a1, b1) = (a0 + n, b0 + n);
                        let mut poly = Vec::with_capacity(4 * n);
                        for k in 0..n {
                            poly.push(at(a0 + k, b0)?);
                        }
                        for k in 0..n {
                            poly.push(at(a1, b0 + k)?);
                        }
                        for k in 0..n {
                            poly.push(at(a1 - k, b1)?);
                        }
                        for k in 0..n {
                            poly.push(at(a0, b1 - k)?);
                        }
                        black_cells.push(poly);
                    }
                }
            }
        }
        out.push(BoardPolygons {
            marker: index,
            distance: t_camera_marker.translation.vector.norm(),
            front_facing,
            plate,
            black_cells,
            cell_subdivisions,
            plate_subdivisions: plate_n,
        });
    }
    Ok(out)
}

type Segment = ((f64, f64), (f64, f64));

fn split(a: (f64, f64), b: (f64, f64), n: u32) -> Vec<Segment> {
    let p = |t: u32| {
        let f = t as f64 / n as f64;
        (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
    };
    (0..n).map(|t| (p(t), p(t + 1))).collect()
}

/// Marker-plane points to pixels.
struct Projector<'a> {
    camera: &'a CameraModel,
    t_camera_marker: &'a Isometry3<f64>,
}

impl Projector<'_> {
    fn at(&self, x: f64, y: f64) -> Result<Point2<f64>, AnalyticError> {
        Ok(self
            .camera
            .project(&(self.t_camera_marker * Point3::new(x, y, 0.0)))?)
    }

    /// Distance from the image of a marker segment's midpoint to the chord between the images of
    /// its ends.
    fn chord_error(&self, ((ax, ay), (bx, by)): Segment) -> Result<f64, AnalyticError> {
        let (a, b) = (self.at(ax, ay)?, self.at(bx, by)?);
        let m = self.at(0.5 * (ax + bx), 0.5 * (ay + by))?;
        let chord = b - a;
        let len = chord.norm();
        let off = m - a;
        Ok(if len > 0.0 {
            (chord.x * off.y - chord.y * off.x).abs() / len
        } else {
            off.norm()
        })
    }

    /// Parts per edge that keep every chord of `segments(n)` within tolerance: 1 for a pinhole,
    /// whose image of a straight edge is straight.
    fn subdivisions(
        &self,
        index: usize,
        segments: &dyn Fn(u32) -> Vec<Segment>,
    ) -> Result<u32, AnalyticError> {
        if self.camera.distortion.is_zero() {
            return Ok(1);
        }
        let mut n = 1;
        while n <= MAX_SUBDIVISIONS {
            let mut worst: f64 = 0.0;
            for seg in segments(n) {
                worst = worst.max(self.chord_error(seg)?);
            }
            // A short arc's largest distance from its chord is its midpoint's, to leading order;
            // half the tolerance covers the next order.
            if worst <= 0.5 * CHORD_TOLERANCE_PX {
                return Ok(n);
            }
            n *= 2;
        }
        Err(AnalyticError::Subdivision { index })
    }
}

/// True corner positions: the camera model's projections of each tag's black-square corners.
fn truth(camera: &CameraModel, t_world_camera: &Isometry3<f64>, scene: &Scene) -> Vec<TruthTag> {
    let t_camera_world = t_world_camera.inverse();
    let mut out = Vec::new();
    for (index, m) in scene.markers.iter().enumerate() {
        let t_camera_marker = t_camera_world * m.pose;
        let facing = t_camera_marker.inverse().translation.vector.z < 0.0;
        for tag in m.board.tags() {
            let projected = m
                .board
                .tag_corners(&tag)
                .map(|c| camera.project(&(t_camera_marker * c)).ok());
            let in_view = facing
                && projected
                    .iter()
                    .all(|p| p.is_some_and(|p| camera.contains(&p)));
            out.push(TruthTag {
                marker: index,
                family: m.board.family,
                id: tag.id,
                corners: projected.map(|p| p.unwrap_or(Point2::new(f64::NAN, f64::NAN))),
                in_view,
            });
        }
    }
    out
}
