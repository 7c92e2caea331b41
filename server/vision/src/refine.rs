//! Sub-pixel corner refinement: each edge of the tag's black square fitted with a blurred-step
//! model, the corners re-made as the intersections of the fitted lines.
//!
//! Why: AprilTag 3's own edge refinement reads the image at whole pixels and takes a
//! gradient-weighted mean along each edge normal, so its corners carry a bias that depends on the
//! edge's sub-pixel phase and on the blur (0.1–0.35 px on our renders, up to 0.24 px on perfectly
//! sharp ones). A bias does not average out over frames and no covariance covers it, and at 10 m
//! a 0.2 px error in a 80-px tag is a 2.5 cm error in depth. Here every edge is modelled as what a
//! linear camera records of a straight step edge — an error function across it, between a black
//! and a white level that may vary along it — and fitted by least squares to bilinear samples.
//! The fitted step's centre is the edge, whatever the blur and the pixel phase.
//!
//! The window across the edge reaches into the data bits one cell inside the black border, whose
//! colours are known once the tag is decoded: the model includes that second, inner step (blurred
//! along the edge as well), so a far tag's few pixels per cell do not bias the fit.
//!
//! Lines are straight only without lens distortion, so the fit works in ideal (undistorted) pixel
//! coordinates and samples the recorded image through the camera model.

use image::GrayImage;
use nalgebra::{Point2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use crate::camera::CameraModel;
use crate::detection::Detection;
use crate::family::{TagBitmap, TagFamily};
use crate::normal::normal_cdf_pdf;
use crate::pixel_footprint::{RecordedToIdeal, StepKernel, footprint_widths};
use crate::step_table::StepTable;
use std::f64::consts::SQRT_2;
use std::sync::atomic::{AtomicUsize, Ordering};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineSettings {
    /// The camera's response: the grey level is 255·(light)^(1/gamma). Samples are linearised
    /// before fitting, since the step model holds for light, not for gamma-encoded values.
    pub gamma: f64,
    /// Fits whose step is narrower than this many grey levels (after linearising, on the 0–255
    /// scale) are refused: there is no edge to speak of.
    pub min_contrast: f64,
    /// A fitted edge may move this far (ideal pixels) from the detector's; further means the fit
    /// locked onto something else.
    pub max_shift_px: f64,
    /// Ratio of the corners' real spread to the spread the edge fits predict from their own
    /// residuals, which take neighbouring samples as independent (bilinear sampling, blur and JPEG
    /// make them less so). Measured, by the paper's fig. 11 method, in
    /// `server/vision/tests/corner_covariance.rs`.
    pub covariance_scale: f64,
    /// Independent σ (px) added to every corner coordinate for what the edge model leaves: the
    /// residual bias measured on rendered tags is 0.01–0.05 px (`tests/corner_refinement.rs`).
    /// Without it, a far tag's fit claims some corner combinations to a hundredth of a pixel, and
    /// a 0.05 px bias in them fails every consistency check the estimator makes.
    pub bias_floor_px: f64,
    /// Width of the white quiet zone around the black square, in tag cells, out to where the
    /// background (whatever the tag is mounted on) begins. 1 is AprilTag's minimum and what the
    /// usual field print and calibration board have; a site whose tags sit on wider white plates
    /// may say so (1 + the plate's margin in cells). The edge model places the background's step
    /// there, so it must not be set wider than the white really is; on a plate wider than it says,
    /// the fitted background simply comes out white.
    pub quiet_zone_cells: f64,
    /// Fit the background beyond the quiet zone as a second step (`fit_edge`): what a tag
    /// printed with only its quiet zone, on dark steel, needs (corner bias 0.29 → 0.018 px at
    /// 2 px blur, `tests/quiet_zone.rs`). Off by default for now: on a wide white plate each
    /// edge is then fitted twice, 26–38 % more time a frame, which the live tests' 10 Hz cannot
    /// yet afford; issue 15 turns it on once choosing the model costs nothing.
    pub quiet_zone_background: bool,
    /// Fit each edge to the recorded pixels themselves instead of bilinear samples along profiles,
    /// with the step model averaged over each pixel's footprint (`fit_window`, `PixelModel`).
    /// Why: bilinear interpolation is a triangle filter whose shape depends on the sub-pixel
    /// phase, and a pixel records the area integral of the blurred step, which the plain step
    /// model ignores; on sharp images the two leave a phase-dependent corner error, which for a
    /// static camera is a standing one (RMS 0.035–0.043 → 0.003–0.008 px at blur σ 0.4 px on
    /// the analytic renders, `tests/analytic_refinement.rs`; 0.020–0.036 → 0.019–0.032 px at σ 2,
    /// where what is left is not the sampling). On by default (issue 15): its covariance holds
    /// as the profile fit's does (NEES/8 0.82–1.14 over the outdoor renders of
    /// `tests/corner_covariance.rs`, the profile fit's 0.82–1.24), its standing error is 0.002–
    /// 0.009 px on sharp edges where the profile fit's is 0.010–0.030 (`tests/standing_error.rs`),
    /// and it costs 0.76–0.94× the profile fit's time on the 10 m tag (`benches/detection.rs`;
    /// 1.1× through a distorted lens, where each pixel's footprint is its own). `false` keeps
    /// the profile fit, for comparison.
    pub pixel_model: bool,
    /// On an edge of more than `MAX_EDGE_PIXELS` pixels (a tag nearer than about 13 m in the
    /// paper's camera: 1 300 an edge at 10 m), iterate the pixel model's fit on evenly spread bands of them and finish
    /// it with two Gauss–Newton steps on all of them (`polish`): the whole edge's precision for
    /// three passes over it instead of six or seven. `false` iterates on every pixel, for
    /// comparison (`tests/corner_refinement.rs` holds the two within 5e-4 px).
    pub thin_large_edges: bool,
    /// In a sequence of frames ([`refine_detections_from`], the live pipeline and `sim bench`),
    /// start each tag's edge fits from where the same tag's ended in the last frame instead of
    /// from the image alone: the same minimum (`tests/corner_refinement.rs` and, on the second
    /// renderer, `tests/analytic_refinement.rs` hold the two within 5e-4 px) in fewer passes.
    /// `false` starts every frame afresh, for comparison.
    pub warm_start: bool,
    /// Build the edge windows and the cells' geometry on the refined corners rather than the
    /// detector's: the model places the black ring's inner step and the data ring's cells from
    /// the corners it starts from, and a fit built on corners 0.6 px off keeps about 8 % of that
    /// error (0.05 px on a gamma camera at 10 m, `tests/analytic_refinement.rs`). A fit whose
    /// first stage ends more than 0.05 px and 3σ from the corners it was built on has its
    /// windows and cells built again on its own and is finished there (`needs_reanchoring`,
    /// [`refine_corners_from`]: the polish over every pixel runs once either way); in a sequence
    /// a tag that has not moved is built on the last frame's refined corners, which usually
    /// saves even that. `false` builds on the detector's corners once, for comparison.
    pub anchor_on_refined: bool,
}

impl Default for RefineSettings {
    fn default() -> Self {
        RefineSettings {
            gamma: 1.0,
            min_contrast: 8.0,
            max_shift_px: 3.0,
            covariance_scale: 1.0,
            bias_floor_px: 0.01,
            quiet_zone_cells: 1.0,
            quiet_zone_background: false,
            pixel_model: true,
            thin_large_edges: true,
            warm_start: true,
            anchor_on_refined: true,
        }
    }
}

/// Why a detection could not be refined. The detector's corners then stand as they are.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RefineError {
    #[error("{0} tags have their data bits outside the black square: no clean outer edge to fit")]
    ReversedBorder(TagFamily),
    #[error("the tag is too small to refine ({0:.1} px per cell)")]
    TooSmall(f64),
    #[error("edge {edge}: {reason}")]
    Edge { edge: usize, reason: &'static str },
    #[error("corner {0} is outside what the camera model can map")]
    Camera(usize),
    #[error("the family has no tag {0}")]
    UnknownTag(u32),
    #[error("quiet_zone_cells must be a finite number > 0 (got {0})")]
    QuietZone(f64),
}

/// What the fit found for one edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeFit {
    /// Blur of the step, σ in ideal pixels.
    pub sigma_px: f64,
    /// White minus black level, linear grey levels (0–255 scale).
    pub contrast: f64,
    /// RMS of the fit's residuals, grey levels.
    pub residual_rms: f64,
    /// Profile samples used.
    pub samples: usize,
    /// The background beyond the quiet zone minus the white level, at the edge's middle, linear
    /// grey levels: about 0 on a white plate wider than `RefineSettings::quiet_zone_cells`,
    /// negative on dark steel. None when the window could not reach past the quiet zone.
    pub background_step: Option<f64>,
    /// Whether the edge comes from the model with the background's step; false when there was
    /// none in reach or the background came out white, and the edge was fitted without it.
    pub background_modelled: bool,
    /// Depth of the tag's cells across the edge, ideal pixels.
    pub cell_px: f64,
    /// RMS of the residuals' structure that is coherent along the edge (the same at the same
    /// offset across it) and odd about the fitted edge, grey levels, noise removed
    /// ([`coherent_misfit`]): a symmetric blur of the wrong shape (a defocus disk against the
    /// model's Gaussian) leaves this, and it does not move the edge.
    pub misfit_shape: f64,
    /// The even part of that structure: an asymmetric profile (an undeclared gamma, light that
    /// changes across the edge), which does.
    pub misfit_asymmetric: f64,
    /// The standing error of the edge's position, σ in ideal pixels ([`standing_error_px`]).
    pub standing_px: f64,
    /// Samples the fit evaluated the model at, over all its passes: its cost, which a good
    /// start ([`RefineSettings::warm_start`]) and thinning cut.
    pub evaluations: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// Corners in AprilTag's order, our pixel convention.
    pub corners: [Point2<f64>; 4],
    /// Covariance of the corners, px², ordered (u₀, v₀, u₁, v₁, …): propagated from the four edge
    /// fits, so corners that share an edge are correlated — strongly, and negatively along the
    /// edge's normal (an edge fitted a little rotated moves its two ends opposite ways). Scaled
    /// by `RefineSettings::covariance_scale`, plus `bias_floor_px` and `standing_covariance`.
    /// What a solve from this one image should whiten with.
    pub covariance: SMatrix<f64, 8, 8>,
    /// The part of `covariance` that fresh noise does not change: the edges' standing error,
    /// from what the edge model could not explain in the image (`EdgeFit::standing_px`). A
    /// static camera keeps it frame after frame, so averaging frames never shrinks it.
    pub standing_covariance: SMatrix<f64, 8, 8>,
    pub edges: [EdgeFit; 4],
    /// Where the four edge fits ended: the next frame's refinement of the tag starts there
    /// ([`refine_corners_from`]).
    pub start: FitStart,
}

/// Where one tag's four edge fits ended, for [`refine_corners_from`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitStart {
    edges: [EdgeStart; 4],
    /// The detector's corners and the refined ones of that frame.
    detected: [Point2<f64>; 4],
    corners: [Point2<f64>; 4],
}

impl FitStart {
    /// The corners to build this frame's fit on, if the tag has not moved since: the last
    /// refined ones, which are nearer the truth than the detector's (whose error is what
    /// `RefineSettings::anchor_on_refined` would otherwise take a second fit to shed).
    fn anchor_for(&self, detected: &[Point2<f64>; 4]) -> Option<[Point2<f64>; 4]> {
        (largest_move(&self.detected, detected) <= STILL_PX).then_some(self.corners)
    }
}

/// The fits of one camera's tags in the last frame, by family and id: what a sequence of frames
/// ([`refine_detections_from`]) starts each tag's next fits from. A tag seen again then starts
/// near its minimum, with its blur and levels known, and takes fewer passes (5–30 % fewer
/// pixel evaluations, `tests/corner_refinement.rs`); the minimum is the same either way. Holds
/// the tags refined in the last frame only.
#[derive(Debug, Clone, Default)]
pub struct FitMemory {
    tags: std::collections::HashMap<(TagFamily, u32), FitStart>,
}

impl FitMemory {
    /// Forgets every tag (a new sequence, or another camera pose).
    pub fn clear(&mut self) {
        self.tags.clear();
    }

    /// Tags remembered.
    pub fn len(&self) -> usize {
        self.tags.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tags.is_empty()
    }
}

/// A detection [`refine_detections`] did not refine, and what became of it.
#[derive(Debug, Clone, PartialEq)]
pub struct NotRefined {
    pub family: TagFamily,
    pub id: u32,
    /// True: left out, its edges could not be fitted. False: kept with the detector's corners.
    pub dropped: bool,
    pub error: RefineError,
}

/// Refines every detection of one image, the policy the estimator relies on: a refined tag gets
/// its corners and their measured covariance; a tag whose edges cannot be fitted (cut by the
/// image border, washed out, a fit that wandered off) is dropped, since AprilTag's corners there
/// are guesses; a tag the edge model does not cover (data bits outside its border, a tiny tag)
/// keeps AprilTag's corners and no covariance, for the site's σ_u. Returns those not refined.
///
/// The tags are refined in parallel on rayon's pool: one camera often sees most of the tags (a
/// benchmark board of four against the stick's one), and the refinement is most of a frame.
pub fn refine_detections(
    image: &GrayImage,
    camera: &CameraModel,
    detections: &mut Vec<Detection>,
    settings: &RefineSettings,
) -> Vec<NotRefined> {
    refine_detections_from(
        image,
        camera,
        detections,
        settings,
        &mut FitMemory::default(),
    )
}

/// [`refine_detections`] for one frame of a sequence: each tag's fits start from where `memory`
/// says the last ones ended, and `memory` is left holding this frame's.
pub fn refine_detections_from(
    image: &GrayImage,
    camera: &CameraModel,
    detections: &mut Vec<Detection>,
    settings: &RefineSettings,
    memory: &mut FitMemory,
) -> Vec<NotRefined> {
    use rayon::prelude::*;
    let mut results = detections
        .par_iter()
        .map(|d| {
            let start = settings
                .warm_start
                .then(|| memory.tags.get(&(d.family, d.id)))
                .flatten();
            refine_corners_from(image, camera, d, settings, start)
        })
        .collect::<Vec<_>>()
        .into_iter();
    let mut not_refined = Vec::new();
    // Only this frame's fits are kept: a tag out of view for a while comes back anywhere, in
    // other light, and starts from its image as a new one does.
    memory.tags.clear();
    detections.retain_mut(|d| match results.next().expect("one result a detection") {
        Ok(r) => {
            d.corners = r.corners;
            d.corner_covariance = Some(r.covariance);
            d.corner_standing_covariance = Some(r.standing_covariance);
            memory.tags.insert((d.family, d.id), r.start);
            true
        }
        Err(error) => {
            let dropped = matches!(error, RefineError::Edge { .. });
            not_refined.push(NotRefined {
                family: d.family,
                id: d.id,
                dropped,
                error,
            });
            !dropped
        }
    });
    not_refined
}

/// Smallest cell (pixels) whose edges can be fitted: below it the step's white side runs into the
/// next edge before the blur has settled.
const MIN_CELL_PX: f64 = 2.5;
/// Profiles stay this far (in cells) from the corners, where the neighbouring edge's blur bends
/// the profile away from a single step.
const CORNER_CLEARANCE_CELLS: f64 = 0.9;
/// Longest half-profile and most profiles per edge: enough for a near tag without wasting time.
const MAX_REACH_PX: f64 = 12.0;
/// Outwards the window reaches this far past the quiet zone's outer boundary (cells, and at
/// least `MIN_PAST_QUIET_ZONE_PX`), so the background beyond it is observed. No further: what
/// lies beyond is unknown (a plate's edge, clutter, a neighbouring tag), and on the renders' usual
/// two cells of white on clutter a 0.6-cell reach saw the clutter's blur and spread the corners
/// of far tags by 5–10 %...
const PAST_QUIET_ZONE_CELLS: f64 = 0.4;
/// ...within this many pixels (about the inner reach's 12 px scaled by 1.4/0.9, this window's
/// cells over the old one's)...
const MAX_REACH_OUT_PX: f64 = 20.0;
/// ...and models the outer step only if it sees at least this many pixels beyond it; otherwise
/// the zone is wider than the window and the window stays inside the white, as far out as the
/// inner one reaches in.
const MIN_PAST_QUIET_ZONE_PX: f64 = 2.0;
const MAX_PROFILES: usize = 120;
const PROFILE_SPACING_PX: f64 = 1.5;
const SAMPLE_STEP_PX: f64 = 1.0;
const MAX_ITERATIONS: usize = 30;

/// Refines one detection's corners in `image`, seen through `camera`.
pub fn refine_corners(
    image: &GrayImage,
    camera: &CameraModel,
    detection: &Detection,
    settings: &RefineSettings,
) -> Result<Refined, RefineError> {
    refine_corners_from(image, camera, detection, settings, None)
}

/// [`refine_corners`] with each edge's fit started from `start`, where the same tag's ended in
/// the last frame ([`Refined::start`]); without, from the image alone.
///
/// The fit runs in two stages. Each edge is first fitted on the windows and cell geometry built
/// on the anchor — the last frame's refined corners for a still tag, else AprilTag's — a large
/// edge only on its thinned share of pixels. With `RefineSettings::anchor_on_refined`, if the
/// corners that gives moved from the anchor by more than its error allows, the geometry is built
/// again on them and each edge is finished there (a thinned edge polished on every pixel);
/// otherwise where it was. So a tag that moved pays for its windows twice, not for its fit. (A
/// still tag, seldom built again, is finished first and checked after.)
pub fn refine_corners_from(
    image: &GrayImage,
    camera: &CameraModel,
    detection: &Detection,
    settings: &RefineSettings,
    start: Option<&FitStart>,
) -> Result<Refined, RefineError> {
    let last_corners = start
        .filter(|_| settings.anchor_on_refined)
        .and_then(|s| s.anchor_for(&detection.corners));
    let anchor = last_corners.unwrap_or(detection.corners);
    let tag = TagCells::new(detection, settings)?;
    let sampler = Sampler {
        image,
        camera,
        gamma: settings.gamma,
    };
    let built = TagFrame::new(camera, &anchor)?;
    // A still tag is seldom built again: each edge is finished in the same task as its first
    // stage, where the four need not wait for each other (on two cores that wait cost a fifth
    // of a 5 m tag's time), and only built again past the check below.
    let still = last_corners.is_some();
    let first = each_edge(|k| {
        let g = built.edge(&tag, k)?;
        let edge_error = |reason| RefineError::Edge { edge: k, reason };
        let first =
            fit_edge(&sampler, &g, settings, start.map(|s| &s.edges[k])).map_err(edge_error)?;
        let finished = still
            .then(|| finish(&first, &g, settings).map_err(edge_error))
            .transpose()?;
        Ok(EdgeStage { g, first, finished })
    })?;
    let finished: Option<Vec<WindowFit>> = first.iter().map(|e| e.finished).collect();
    let finished = finished
        .map(|w| assemble(&w, detection, camera, settings))
        .transpose()?;
    let mut refined = None;
    if settings.anchor_on_refined {
        let (corners, sigma) = match &finished {
            // The last frame's corners carry noise of their own, as large as this fit's: the
            // two differ by √2 of it with nothing to correct.
            Some(r) => (r.corners, corner_sigmas(&r.covariance).map(|s| s * SQRT_2)),
            // The detector's carry an error that is worth correcting past the final fit's σ,
            // which the first stage's thinned shares tell.
            None => {
                let stage = provisional(&first, detection, camera, settings)?;
                (stage.corners, corner_sigmas(&stage.covariance))
            }
        };
        if needs_reanchoring(&corners, &sigma, &anchor) {
            // A failed second stage (a window moved off the image) leaves the first's, which is
            // as good as the detector's corners allow.
            refined = reanchored(&sampler, &tag, &first, &corners, detection, settings).ok();
        }
    }
    let refined = match (refined, finished) {
        (Some(r), _) | (None, Some(r)) => r,
        (None, None) => {
            let windows = each_edge(|k| {
                let stage = &first[k];
                finish(&stage.first, &stage.g, settings)
                    .map_err(|reason| RefineError::Edge { edge: k, reason })
            })?;
            assemble(&windows, detection, camera, settings)?
        }
    };
    for (k, c) in refined.corners.iter().enumerate() {
        if (c - detection.corners[k]).norm() > 2.0 * settings.max_shift_px {
            return Err(RefineError::Edge {
                edge: k,
                reason: "the refined corner moved too far",
            });
        }
    }
    Ok(refined)
}

/// A fit that ends further than this (px) from the corners its windows and cell geometry were
/// built on, and further than `REANCHOR_SIGMAS` of the difference's σ, is finished on the
/// geometry built on its own corners (`RefineSettings::anchor_on_refined`): what it keeps of the
/// anchor's error (about 8 %) is then under 0.004 px, or under a third of its noise. Built on the
/// detector's corners, whose error is what is to be shed, the fit is its first stage and the σ
/// the final fit's (the thinned shares' scaled to every pixel); built on the last frame's
/// refined corners it is the finished fit, and the σ √2 of its own, since those corners carry
/// noise as large: at 3σ of the fit alone a still board on outdoor frames (σ 0.07 px) was
/// fitted twice in 22 % of its frames.
const REANCHOR_PX: f64 = 0.05;
const REANCHOR_SIGMAS: f64 = 3.0;

fn needs_reanchoring(
    corners: &[Point2<f64>; 4],
    sigma: &[f64; 4],
    anchor: &[Point2<f64>; 4],
) -> bool {
    (0..4).any(|k| (corners[k] - anchor[k]).norm() > REANCHOR_PX.max(REANCHOR_SIGMAS * sigma[k]))
}

/// Each corner's larger σ in `covariance` (ordered as [`Refined::covariance`]).
fn corner_sigmas(covariance: &SMatrix<f64, 8, 8>) -> [f64; 4] {
    std::array::from_fn(|k| {
        covariance[(2 * k, 2 * k)]
            .max(covariance[(2 * k + 1, 2 * k + 1)])
            .sqrt()
    })
}

fn largest_move(a: &[Point2<f64>; 4], b: &[Point2<f64>; 4]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f64::max)
}

/// `f` for each of the four edges, in parallel, so that a camera with one tag in view still uses
/// both cores; the first edge's error in order is the one returned.
fn each_edge<T: Send>(
    f: impl Fn(usize) -> Result<T, RefineError> + Sync + Send,
) -> Result<Vec<T>, RefineError> {
    use rayon::prelude::*;
    let results: Vec<Result<T, RefineError>> = (0..4usize).into_par_iter().map(f).collect();
    results.into_iter().collect()
}

/// One edge after the first stage: the geometry it was built on, its fit there and, for a still
/// tag, that fit finished.
struct EdgeStage<'a> {
    g: EdgeGeometry<'a>,
    first: FirstPass,
    finished: Option<WindowFit>,
}

/// What a tag's cells are, whichever corners its fit is built on.
struct TagCells {
    family: TagFamily,
    bitmap: std::sync::Arc<TagBitmap>,
    /// Cells along the black square's side.
    cells: usize,
    quiet_zone_cells: f64,
}

impl TagCells {
    fn new(detection: &Detection, settings: &RefineSettings) -> Result<Self, RefineError> {
        let family = detection.family;
        let quiet_zone_cells = settings.quiet_zone_cells;
        if !(quiet_zone_cells.is_finite() && quiet_zone_cells > 0.0) {
            return Err(RefineError::QuietZone(quiet_zone_cells));
        }
        if family.reversed_border() {
            return Err(RefineError::ReversedBorder(family));
        }
        let bitmap = family
            .cached_bitmap(detection.id)
            .map_err(|_| RefineError::UnknownTag(detection.id))?;
        Ok(TagCells {
            family,
            bitmap,
            cells: family.width_at_border() as usize,
            quiet_zone_cells,
        })
    }
}

/// The tag's black square in ideal pixels as built on one set of corners (recorded pixels,
/// AprilTag's order): where the edges' windows and the cells' geometry are placed.
struct TagFrame {
    ideal: [Point2<f64>; 4],
    centre: Vector2<f64>,
    lengths: [f64; 4],
    to_image: TagHomography,
}

impl TagFrame {
    fn new(camera: &CameraModel, corners: &[Point2<f64>; 4]) -> Result<Self, RefineError> {
        let mut ideal = [Point2::origin(); 4];
        for (i, c) in corners.iter().enumerate() {
            ideal[i] = camera
                .undistort_pixel(c)
                .map_err(|_| RefineError::Camera(i))?;
        }
        let to_image = TagHomography::from_corners(&ideal).ok_or(RefineError::Edge {
            edge: 0,
            reason: "the detected quad is degenerate",
        })?;
        Ok(TagFrame {
            ideal,
            centre: ideal.iter().map(|p| p.coords).sum::<Vector2<f64>>() / 4.0,
            lengths: std::array::from_fn(|k| (ideal[(k + 1) % 4] - ideal[k]).norm()),
            to_image,
        })
    }

    fn edge<'a>(&'a self, tag: &TagCells, k: usize) -> Result<EdgeGeometry<'a>, RefineError> {
        let cells = tag.cells;
        let cell_along = self.lengths[k] / cells as f64;
        // Across this edge the cells are as deep as the neighbouring edges are long.
        let cell_across =
            (self.lengths[(k + 1) % 4] + self.lengths[(k + 3) % 4]) / (2.0 * cells as f64);
        let cell = cell_along.min(cell_across);
        if cell < MIN_CELL_PX {
            return Err(RefineError::TooSmall(cell));
        }
        Ok(EdgeGeometry {
            a: self.ideal[k],
            b: self.ideal[(k + 1) % 4],
            centre: self.centre,
            cell_along,
            cell_across,
            inner_white: inner_ring(&tag.bitmap, tag.family, k),
            to_image: &self.to_image,
            edge: k,
            cells,
            quiet_zone_cells: tag.quiet_zone_cells,
        })
    }
}

/// The corners of the first stage's fits and their covariance, each thinned edge's scaled to its
/// whole edge's pixels (`Pending::share`): enough to tell whether the tag must be built again.
fn provisional(
    first: &[EdgeStage],
    detection: &Detection,
    camera: &CameraModel,
    settings: &RefineSettings,
) -> Result<Refined, RefineError> {
    let windows: [WindowFit; 4] = std::array::from_fn(|k| {
        let f = &first[k].first;
        let mut w = f.fit;
        if let Some(pending) = &f.pending {
            w.edge.offset_covariance *= pending.share;
        }
        w
    });
    assemble(&windows, detection, camera, settings)
}

/// The second stage on the geometry built on `corners`: each edge from where its first stage
/// ended, a thinned edge only polished (its minimum moves by a fraction of the corners' move,
/// well within the polish's reach), the others fitted again from that start.
fn reanchored(
    sampler: &Sampler,
    tag: &TagCells,
    first: &[EdgeStage],
    corners: &[Point2<f64>; 4],
    detection: &Detection,
    settings: &RefineSettings,
) -> Result<Refined, RefineError> {
    let frame = TagFrame::new(sampler.camera, corners)?;
    let windows = each_edge(|k| {
        let g = frame.edge(tag, k)?;
        refit(sampler, &first[k].first, &g, settings)
            .map_err(|reason| RefineError::Edge { edge: k, reason })
    })?;
    assemble(&windows, detection, sampler.camera, settings)
}

/// The tag's corners and their covariance from its four edges' fits.
fn assemble(
    windows: &[WindowFit],
    detection: &Detection,
    camera: &CameraModel,
    settings: &RefineSettings,
) -> Result<Refined, RefineError> {
    let fitted: [FittedEdge; 4] = std::array::from_fn(|k| windows[k].edge);
    let edges: [EdgeFit; 4] = std::array::from_fn(|k| windows[k].fit);
    let edge_starts = std::array::from_fn(|k| windows[k].start);
    let offsets: [Vector2<f64>; 4] = fitted.map(|f| f.offset);
    let corners = corners_from(&fitted, &offsets, camera)?;
    // d corners / d (e0, e1) of each edge, by central differences: the intersection and the
    // distortion are smooth and cheap, the fit is not repeated.
    let mut jacobian = SMatrix::<f64, 8, 8>::zeros();
    const H: f64 = 1e-4;
    for col in 0..8 {
        let (mut plus, mut minus) = (offsets, offsets);
        plus[col / 2][col % 2] += H;
        minus[col / 2][col % 2] -= H;
        let (a, b) = (
            corners_from(&fitted, &plus, camera)?,
            corners_from(&fitted, &minus, camera)?,
        );
        for k in 0..4 {
            let d = (a[k] - b[k]) / (2.0 * H);
            jacobian[(2 * k, col)] = d.x;
            jacobian[(2 * k + 1, col)] = d.y;
        }
    }
    let mut lines_cov = SMatrix::<f64, 8, 8>::zeros();
    // The standing error is taken as independent at the edge's two ends (the phase ripple and
    // the neighbouring steps differ there): e0 is their mean, e1 their difference.
    let mut lines_standing = SMatrix::<f64, 8, 8>::zeros();
    for (k, f) in fitted.iter().enumerate() {
        lines_cov
            .fixed_view_mut::<2, 2>(2 * k, 2 * k)
            .copy_from(&f.offset_covariance);
        lines_standing[(2 * k, 2 * k)] = 0.5 * f.standing_px.powi(2);
        lines_standing[(2 * k + 1, 2 * k + 1)] = 2.0 * f.standing_px.powi(2);
    }
    let standing_covariance = jacobian * lines_standing * jacobian.transpose();
    let covariance =
        jacobian * lines_cov * jacobian.transpose() * settings.covariance_scale.powi(2)
            + SMatrix::<f64, 8, 8>::identity() * settings.bias_floor_px.powi(2)
            + standing_covariance;
    Ok(Refined {
        corners,
        covariance,
        standing_covariance,
        edges,
        start: FitStart {
            edges: edge_starts,
            detected: detection.corners,
            corners,
        },
    })
}

/// The corners (recorded pixels) where the fitted edges meet, for given edge offsets.
fn corners_from(
    fitted: &[FittedEdge],
    offsets: &[Vector2<f64>; 4],
    camera: &CameraModel,
) -> Result<[Point2<f64>; 4], RefineError> {
    let lines: [Line; 4] = std::array::from_fn(|k| fitted[k].line(&offsets[k]));
    let mut corners = [Point2::origin(); 4];
    for (k, corner) in corners.iter_mut().enumerate() {
        // Corner k is where edge k−1 (ending there) meets edge k (starting there).
        let p = lines[(k + 3) % 4]
            .intersect(&lines[k])
            .ok_or(RefineError::Edge {
                edge: k,
                reason: "neighbouring edges are parallel",
            })?;
        let xn = camera.pixel_to_normalized(&p);
        *corner = camera.normalized_to_pixel(&camera.distort(&xn));
    }
    Ok(corners)
}

/// A fitted edge: the detector's edge moved across itself by e0 at its middle and turned so the
/// move changes by e1 from end to end.
#[derive(Clone, Copy)]
struct FittedEdge {
    a: Point2<f64>,
    along: Vector2<f64>,
    normal: Vector2<f64>,
    length: f64,
    /// (e0, e1), ideal pixels.
    offset: Vector2<f64>,
    /// Their covariance from the fit, px².
    offset_covariance: nalgebra::Matrix2<f64>,
    /// σ of e0's standing error, px.
    standing_px: f64,
}

impl FittedEdge {
    fn line(&self, e: &Vector2<f64>) -> Line {
        Line {
            point: self.a + 0.5 * self.length * self.along + e[0] * self.normal,
            direction: (self.length * self.along + e[1] * self.normal).normalize(),
        }
    }
}

/// Reads the recorded image at ideal pixel positions, linearised.
struct Sampler<'a> {
    image: &'a GrayImage,
    camera: &'a CameraModel,
    gamma: f64,
}

impl Sampler<'_> {
    fn at(&self, ideal: &Point2<f64>) -> Option<f64> {
        let xn = self.camera.pixel_to_normalized(ideal);
        let p = self.camera.normalized_to_pixel(&self.camera.distort(&xn));
        let (w, h) = self.image.dimensions();
        if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= (w - 1) as f64 && p.y <= (h - 1) as f64) {
            return None;
        }
        // Our convention puts pixel centres at whole coordinates, so bilinear weights come
        // straight from the fractional part.
        let (x0, y0) = (p.x.floor() as u32, p.y.floor() as u32);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (p.x - x0 as f64, p.y - y0 as f64);
        let g = |x, y| self.linear(self.image.get_pixel(x, y).0[0]);
        let top = g(x0, y0) * (1.0 - fx) + g(x1, y0) * fx;
        let bottom = g(x0, y1) * (1.0 - fx) + g(x1, y1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }

    fn linear(&self, v: u8) -> f64 {
        if self.gamma == 1.0 {
            v as f64
        } else {
            255.0 * (v as f64 / 255.0).powf(self.gamma)
        }
    }
}

/// A line through `point` along `direction` (unit), ideal pixels.
#[derive(Debug, Clone, Copy, Default)]
struct Line {
    point: Point2<f64>,
    direction: Vector2<f64>,
}

impl Line {
    fn intersect(&self, other: &Line) -> Option<Point2<f64>> {
        let cross = |a: &Vector2<f64>, b: &Vector2<f64>| a.x * b.y - a.y * b.x;
        let denom = cross(&self.direction, &other.direction);
        if denom.abs() < 1e-9 {
            return None;
        }
        let t = cross(&(other.point - self.point), &other.direction) / denom;
        Some(self.point + t * self.direction)
    }
}

/// Colours of the cells one ring inside the black border along edge `k`, from the edge's start
/// corner to its end corner (`true` = white). The first and last are border cells, always black.
/// Edges run as the corners do: bottom (0 → 1), right (1 → 2), top (2 → 3), left (3 → 0).
fn inner_ring(bitmap: &TagBitmap, family: TagFamily, k: usize) -> Vec<bool> {
    let w = family.width_at_border() as usize;
    let o = (family.total_width() as usize - w) / 2;
    (0..w)
        .map(|j| {
            let (col, row) = match k {
                0 => (o + j, o + w - 2),
                1 => (o + w - 2, o + w - 1 - j),
                2 => (o + w - 1 - j, o + 1),
                _ => (o + 1, o + j),
            };
            bitmap.is_white(col, row)
        })
        .collect()
}

/// One edge of the black square in ideal pixels, and what lies inside it.
struct EdgeGeometry<'a> {
    a: Point2<f64>,
    b: Point2<f64>,
    centre: Vector2<f64>,
    /// Mean cell size along and across the edge, pixels: for windows and sanity limits.
    cell_along: f64,
    cell_across: f64,
    inner_white: Vec<bool>,
    /// Where the tag's cells lie in the image under perspective, from the detector's corners.
    to_image: &'a TagHomography,
    edge: usize,
    cells: usize,
    /// Width of the white quiet zone outside the black square, cells.
    quiet_zone_cells: f64,
}

impl EdgeGeometry<'_> {
    /// Corner `k` of the black square in tag coordinates ([−1, 1]², AprilTag's order and y down).
    fn tag_corner(k: usize) -> Vector2<f64> {
        [
            Vector2::new(-1.0, 1.0),
            Vector2::new(1.0, 1.0),
            Vector2::new(1.0, -1.0),
            Vector2::new(-1.0, -1.0),
        ][k % 4]
    }

    /// The tag-coordinate point a fraction `u` along the edge, moved `depth` cells inwards.
    fn tag_point(&self, u: f64, depth: f64) -> Vector2<f64> {
        let (p, q) = (Self::tag_corner(self.edge), Self::tag_corner(self.edge + 1));
        let on_edge = p + u * (q - p);
        let inward = -on_edge.component_mul(&Vector2::new(
            ((q - p).y != 0.0) as i32 as f64,
            ((q - p).x != 0.0) as i32 as f64,
        ));
        on_edge + inward * depth * 2.0 / self.cells as f64
    }

    /// Positions along the edge (pixels from `a`) of the inner ring's cell boundaries, seen where
    /// the inner step is: perspective makes far cells shorter.
    fn inner_boundaries(&self, along: &Vector2<f64>) -> Vec<f64> {
        (0..=self.cells)
            .map(|j| {
                let q = self
                    .to_image
                    .map(&self.tag_point(j as f64 / self.cells as f64, 1.0));
                (q - self.a).dot(along)
            })
            .collect()
    }

    /// Depth (pixels, across the edge) of the black border ring at the profile through `base`.
    fn ring_depth(&self, base: &Point2<f64>, normal: &Vector2<f64>) -> f64 {
        let u = self.to_image.edge_fraction(self, base);
        let inner = self.to_image.map(&self.tag_point(u, 1.0));
        (base - inner).dot(normal)
    }

    /// Width (pixels, across the edge) of the white quiet zone at the profile through `base`.
    fn quiet_zone_width(&self, base: &Point2<f64>, normal: &Vector2<f64>) -> f64 {
        let u = self.to_image.edge_fraction(self, base);
        let outer = self
            .to_image
            .map(&self.tag_point(u, -self.quiet_zone_cells));
        (outer - base).dot(normal)
    }
}

/// The plane homography from tag coordinates ([−1, 1]², y down) to ideal pixels, fixed by the
/// four corners.
struct TagHomography {
    h: nalgebra::Matrix3<f64>,
    inverse: nalgebra::Matrix3<f64>,
}

impl TagHomography {
    fn from_corners(corners: &[Point2<f64>; 4]) -> Option<Self> {
        let mut a = SMatrix::<f64, 8, 8>::zeros();
        let mut rhs = SVector::<f64, 8>::zeros();
        for (k, corner) in corners.iter().enumerate() {
            let x = EdgeGeometry::tag_corner(k);
            let (u, v) = (corner.x, corner.y);
            let r = 2 * k;
            a.fixed_view_mut::<1, 8>(r, 0).copy_from_slice(&[
                x.x,
                x.y,
                1.0,
                0.0,
                0.0,
                0.0,
                -u * x.x,
                -u * x.y,
            ]);
            a.fixed_view_mut::<1, 8>(r + 1, 0).copy_from_slice(&[
                0.0,
                0.0,
                0.0,
                x.x,
                x.y,
                1.0,
                -v * x.x,
                -v * x.y,
            ]);
            rhs[r] = u;
            rhs[r + 1] = v;
        }
        let sol = a.lu().solve(&rhs)?;
        let h = nalgebra::Matrix3::new(
            sol[0], sol[1], sol[2], sol[3], sol[4], sol[5], sol[6], sol[7], 1.0,
        );
        Some(TagHomography {
            inverse: h.try_inverse()?,
            h,
        })
    }

    fn map(&self, x: &Vector2<f64>) -> Point2<f64> {
        let p = self.h * nalgebra::Vector3::new(x.x, x.y, 1.0);
        Point2::new(p.x / p.z, p.y / p.z)
    }

    /// Where along edge `g` (0 at its start, 1 at its end) an image point near it lies.
    fn edge_fraction(&self, g: &EdgeGeometry, image: &Point2<f64>) -> f64 {
        let p = self.inverse * nalgebra::Vector3::new(image.x, image.y, 1.0);
        let x = Vector2::new(p.x / p.z, p.y / p.z);
        let (a, b) = (
            EdgeGeometry::tag_corner(g.edge),
            EdgeGeometry::tag_corner(g.edge + 1),
        );
        ((x - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0)
    }
}

/// One profile sample: its profile, its position along the edge (τ ∈ [−½, ½]), its offset across
/// it (pixels, positive outwards into the white quiet zone) and the linear grey level there.
struct Sample {
    profile: usize,
    tau: f64,
    s: f64,
    value: f64,
}

/// Parameters of the edge model, in order: edge offset e0 and its change along the edge e1,
/// black level b0, b1, white level w0, w1, ln σ, background level g0, g1 (beyond the quiet zone).
type Params = SVector<f64, NP>;
const NP: usize = 9;
/// The background level's parameters, pinned to the white level when the model has no outer step.
const BACKGROUND: [usize; 2] = [7, 8];

/// The blurred image of one straight stretch of the border, seen across it:
///
/// I(τ, s) = B(τ) + (W(τ) − B(τ))·[Φ((s − e)/σ) + D(t)·(1 − Φ((s − e + c)/σ))]
///         + (G(τ) − W(τ))·Φ((s − e − q)/σ)
///
/// with B, W, G and e linear in τ, c the cell depth across the edge, and D(t) ∈ [0, 1] the inner
/// ring's white fraction at t along the edge, blurred along it by the same σ (a 2-D Gaussian blur
/// of a product of a step across and a pattern along is the product of the two blurred).
///
/// The last term is the quiet zone's outer boundary, q (the zone's width, from the tag's geometry
/// and `RefineSettings::quiet_zone_cells`) outside the black edge, with the background's level G
/// beyond it. Why: the usual print has only AprilTag's one-cell white zone and is mounted on dark
/// steel. With blur the background bleeds into the white samples the fit needs to see the white
/// level, and a model that takes them for a flat plateau moves the edge outwards to explain the
/// darker tail — every tag shrinks, 0.04 px at σ 1 px and 0.3 px at σ 2 px. Modelled, the
/// background's step takes its own blur tail and the black edge is where it is. G is free (steel,
/// clutter, or more white plate) and the window reaches past q so that G is always observed: on
/// a wide white plate it simply comes out white. When the zone is wider than the window can
/// reach there is no outer step to model, and G is pinned to W; when G comes out white, the edge
/// is fitted again that way (`fit_edge` says why).
struct EdgeModel<'a> {
    geometry: &'a EdgeGeometry<'a>,
    /// Position along the edge (pixels from its start) of each profile.
    profile_t: Vec<f64>,
    /// Depth of the black ring across the edge at each profile, pixels.
    profile_depth: Vec<f64>,
    /// Inner ring cell boundaries along the edge, pixels from its start.
    boundaries: Vec<f64>,
    /// Width of the white quiet zone across the edge at each profile, pixels.
    quiet_width: Vec<f64>,
    /// Whether the window reaches past the quiet zone, so the model has its outer step.
    outer: bool,
}

impl EdgeModel<'_> {
    /// D(t) and dD/d(ln σ) for every profile.
    fn inner_fractions(&self, sigma: f64) -> Vec<(f64, f64)> {
        let g = self.geometry;
        self.profile_t
            .iter()
            .map(|&t| {
                let (mut d, mut dd) = (0.0, 0.0);
                for (j, &white) in g.inner_white.iter().enumerate() {
                    if !white {
                        continue;
                    }
                    let z0 = (t - self.boundaries[j]) / sigma;
                    let z1 = (t - self.boundaries[j + 1]) / sigma;
                    let ((c0, f0), (c1, f1)) = (normal_cdf_pdf(z0), normal_cdf_pdf(z1));
                    d += c0 - c1;
                    dd += -f0 * z0 + f1 * z1;
                }
                (d, dd)
            })
            .collect()
    }

    fn eval(&self, p: &Params, sample: &Sample, inner: (f64, f64)) -> (f64, Params) {
        let tau = sample.tau;
        let e = p[0] + p[1] * tau;
        let black = p[2] + p[3] * tau;
        let white = p[4] + p[5] * tau;
        let step = white - black;
        let sigma = p[6].exp();
        let (d, dd) = inner;
        let z1 = (sample.s - e) / sigma;
        let z2 = (sample.s - e + self.profile_depth[sample.profile]) / sigma;
        let ((c1, f1), (c2, f2)) = (normal_cdf_pdf(z1), normal_cdf_pdf(z2));
        let shape = c1 + d * (1.0 - c2);
        let mut d_e = step * (-f1 + d * f2) / sigma;
        let mut d_sigma = step * (-f1 * z1 + d * f2 * z2 + dd * (1.0 - c2));
        let mut value = black + step * shape;
        let mut outer = 0.0;
        if self.outer {
            let z3 = (sample.s - e - self.quiet_width[sample.profile]) / sigma;
            let (c3, f3) = normal_cdf_pdf(z3);
            let rise = p[7] + p[8] * tau - white;
            outer = c3;
            value += rise * c3;
            d_e -= rise * f3 / sigma;
            d_sigma -= rise * f3 * z3;
        }
        let jac = Params::from([
            d_e,
            d_e * tau,
            1.0 - shape,
            (1.0 - shape) * tau,
            shape - outer,
            (shape - outer) * tau,
            d_sigma,
            outer,
            outer * tau,
        ]);
        (value, jac)
    }

    /// Parameters the fit estimates: all but the background's when there is no outer step.
    fn free(&self) -> usize {
        if self.outer {
            NP
        } else {
            NP - BACKGROUND.len()
        }
    }
}

/// Without the outer step the background's parameters are pinned: the normal equations' matrix
/// with them made harmless (unit diagonal, no coupling), so solving and inverting leave them
/// where they are.
fn pin_background(outer: bool, h: &mut SMatrix<f64, NP, NP>, grad: &mut Params) {
    if outer {
        return;
    }
    for k in BACKGROUND {
        h.row_mut(k).fill(0.0);
        h.column_mut(k).fill(0.0);
        h[(k, k)] = 1.0;
        grad[k] = 0.0;
    }
}

/// Fits one edge (its first stage, [`refine_corners_from`]). Where the window can reach past the
/// quiet zone it fits the model with the background's step first; if the background then comes
/// out white (a plate wider than the setting says), the edge is fitted again without that step
/// and with the window inside the white, since two free levels where one would do cost precision
/// when the blur is a large part of a cell (on 4–7 px cells at σ 2 px the corners' spread grows
/// by up to a fifth).
fn fit_edge(
    sampler: &Sampler,
    g: &EdgeGeometry,
    settings: &RefineSettings,
    start: Option<&EdgeStart>,
) -> Result<FirstPass, &'static str> {
    let quiet_px = g.quiet_zone_cells * g.cell_across;
    if !settings.quiet_zone_background || quiet_px + MIN_PAST_QUIET_ZONE_PX > MAX_REACH_OUT_PX {
        return fit_window(sampler, g, settings, false, start);
    }
    match fit_window(sampler, g, settings, true, start) {
        Ok(w) if !w.fit.background_white => Ok(w),
        Ok(w) => {
            let mut inside = fit_window(sampler, g, settings, false, start)?;
            inside.fit.fit.background_step = w.fit.fit.background_step;
            Ok(inside)
        }
        // Without the step the fit is what it was before the background was modelled.
        Err(_) => fit_window(sampler, g, settings, false, start),
    }
}

/// A background within this fraction of the contrast of the white (or within 3σ of it) counts
/// as white: ignoring it moves the edge by under a hundredth of a pixel at σ 2 px (0.3 px per
/// unit of contrast, measured on 9-px cells).
const WHITE_BACKGROUND_FRACTION: f64 = 0.03;

#[derive(Clone, Copy)]
struct WindowFit {
    edge: FittedEdge,
    fit: EdgeFit,
    /// The model had the background's step and found the background indistinguishable from white.
    background_white: bool,
    start: EdgeStart,
}

/// One edge's first stage: a fit concluded on every pixel, or, for a large edge, on its thinned
/// share with the polish on every pixel still to come.
struct FirstPass {
    /// On the thinned share when `pending`: its covariance is that share's.
    fit: WindowFit,
    pending: Option<Pending>,
}

/// A thinned edge's fit waiting to be polished on every pixel.
struct Pending {
    model: PixelModel,
    /// The thinned share's minimum.
    p: Params,
    frame: EdgeFrame,
    /// The share's pixels over the edge's: the share's covariance times this is about the
    /// whole edge's.
    share: f64,
}

/// The first stage's fit of an edge made final on the geometry it was built on: a thinned edge
/// polished on every pixel.
fn finish(
    first: &FirstPass,
    g: &EdgeGeometry,
    settings: &RefineSettings,
) -> Result<WindowFit, &'static str> {
    match &first.pending {
        None => Ok(first.fit),
        Some(pending) => polish_thinned(
            &pending.model,
            pending.p,
            g,
            &pending.frame,
            settings,
            &first.fit,
        ),
    }
}

/// The first stage's fit of an edge made final on another geometry, `g`, built on the corners
/// that stage gave.
fn refit(
    sampler: &Sampler,
    first: &FirstPass,
    g: &EdgeGeometry,
    settings: &RefineSettings,
) -> Result<WindowFit, &'static str> {
    let Some(pending) = &first.pending else {
        let again = fit_edge(sampler, g, settings, Some(&first.fit.start))?;
        let mut fit = finish(&again, g, settings)?;
        fit.fit.evaluations += first.fit.fit.evaluations;
        return Ok(fit);
    };
    let outer = pending.model.outer;
    let reach = Reach::new(g, outer)?;
    let model = pixel_model(sampler, g, &reach, outer)?;
    let p = first
        .fit
        .start
        .guess(g, &reach.frame, outer)
        .ok_or("the edge's model changed")?;
    polish_thinned(&model, p, g, &reach.frame, settings, &first.fit)
}

/// The edge's thinned minimum `p` polished on every pixel of `model` and concluded there, with
/// the thinned fit's evaluations counted and what it found of the background kept.
fn polish_thinned(
    model: &PixelModel,
    p: Params,
    g: &EdgeGeometry,
    frame: &EdgeFrame,
    settings: &RefineSettings,
    thinned: &WindowFit,
) -> Result<WindowFit, &'static str> {
    let (p, at) = polish(model, p)?;
    let mut fit = conclude(model, p, &at, g, settings, frame, Stage::Final)?;
    fit.fit.evaluations += thinned.fit.evaluations;
    if !model.outer {
        // Fitted inside the white after the model with the background found it white: that
        // model's step.
        fit.fit.background_step = thinned.fit.background_step;
    }
    Ok(fit)
}

/// Where one edge's window lies: the edge's directions, how far the window reaches in and out
/// of the black square, the clearance it keeps from the corners, and where the initial guess
/// reads the white and the background.
struct Reach {
    frame: EdgeFrame,
    reach_in: f64,
    reach_out: f64,
    clearance: f64,
    usable: f64,
    white_out: f64,
    background_from: Option<f64>,
}

impl Reach {
    /// With `outer`, the window takes in the quiet zone's outer step and the background beyond
    /// it; without, it stays inside the white.
    fn new(g: &EdgeGeometry, outer: bool) -> Result<Self, &'static str> {
        let length = (g.b - g.a).norm();
        let along = (g.b - g.a) / length;
        let mut normal = Vector2::new(-along.y, along.x);
        let mid = g.a + 0.5 * (g.b - g.a);
        if normal.dot(&(mid.coords - g.centre)) < 0.0 {
            normal = -normal;
        }
        // Inside: the black border ring and a third of the data ring beyond it, whose colours
        // the model knows; outside: the white quiet zone and some of the background beyond, or,
        // when the zone is wider than the window, most of what the window can reach of the white.
        let reach_in = (1.35 * g.cell_across).min(MAX_REACH_PX);
        let quiet_px = g.quiet_zone_cells * g.cell_across;
        let reach_out = if outer {
            (quiet_px + (PAST_QUIET_ZONE_CELLS * g.cell_across).max(MIN_PAST_QUIET_ZONE_PX))
                .min(MAX_REACH_OUT_PX)
        } else {
            (0.9 * quiet_px).min(MAX_REACH_PX)
        };
        let clearance = CORNER_CLEARANCE_CELLS * g.cell_along;
        let usable = length - 2.0 * clearance;
        if usable <= 0.0 {
            return Err("no room between the corners");
        }
        Ok(Reach {
            frame: EdgeFrame {
                along,
                normal,
                length,
            },
            reach_in,
            reach_out,
            clearance,
            usable,
            white_out: (0.9 * quiet_px).min(reach_out),
            background_from: outer.then_some(quiet_px + 0.3 * g.cell_across),
        })
    }
}

/// The pixel model of the edge `g` over the window `reach` places.
fn pixel_model(
    sampler: &Sampler,
    g: &EdgeGeometry,
    reach: &Reach,
    outer: bool,
) -> Result<PixelModel, &'static str> {
    let window = Window {
        t_from: reach.clearance,
        t_to: reach.frame.length - reach.clearance,
        s_from: -reach.reach_in,
        s_to: reach.reach_out,
    };
    let (samples, rows, expected) = pixel_samples(sampler, g, &reach.frame, &window)?;
    // A tag cut by the image border: the part that is missing is where the fit would be least
    // constrained, and AprilTag's corners there are guesses.
    if samples.len() < 40 || samples.len() * 20 < expected * 19 {
        return Err("the edge runs off the image");
    }
    Ok(PixelModel {
        one_footprint: one_footprint(&samples),
        samples,
        transitions: transitions(&g.inner_white, &g.inner_boundaries(&reach.frame.along)),
        outer,
        rows,
        evaluated: AtomicUsize::new(0),
    })
}

/// Fits the edge model over one window ([`Reach::new`]). The samples are bilinear reads along
/// profiles normal to the edge, or, with `RefineSettings::pixel_model`, the recorded pixels in
/// the same window.
fn fit_window(
    sampler: &Sampler,
    g: &EdgeGeometry,
    settings: &RefineSettings,
    outer: bool,
    start: Option<&EdgeStart>,
) -> Result<FirstPass, &'static str> {
    let reach = Reach::new(g, outer)?;
    if settings.pixel_model {
        let model = pixel_model(sampler, g, &reach, outer)?;
        let thinned = settings
            .thin_large_edges
            .then(|| model.thinned(reach.clearance))
            .flatten();
        // From the last frame's fit if there is one; if a check refuses where that leads, from
        // the samples, as for a tag seen for the first time.
        let warm = start
            .and_then(|s| s.guess(g, &reach.frame, outer))
            .and_then(|p| fit_pixels(&model, thinned.as_ref(), p, g, settings, &reach.frame).ok());
        let (fit, pending) = match warm {
            Some(fitted) => fitted,
            None => {
                let p = initial_guess(
                    &model.samples,
                    |s| (s.s, s.value),
                    g.cell_across,
                    reach.reach_in,
                    reach.white_out,
                    reach.background_from,
                );
                fit_pixels(&model, thinned.as_ref(), p, g, settings, &reach.frame)?
            }
        };
        return Ok(FirstPass {
            fit,
            pending: pending.map(|m| Pending {
                model,
                p: m.p,
                frame: reach.frame,
                share: m.share,
            }),
        });
    }
    let Reach {
        frame,
        reach_in,
        reach_out,
        clearance,
        usable,
        white_out,
        background_from,
    } = reach;
    let EdgeFrame {
        along,
        normal,
        length,
    } = frame;
    let profiles = ((usable / PROFILE_SPACING_PX).round() as usize).clamp(4, MAX_PROFILES);
    let mut samples = Vec::new();
    let mut expected = 0usize;
    let mut profile_t = Vec::with_capacity(profiles);
    let mut profile_depth = Vec::with_capacity(profiles);
    let mut quiet_width = Vec::with_capacity(profiles);
    for i in 0..profiles {
        let t = clearance + usable * (i as f64 + 0.5) / profiles as f64;
        let tau = t / length - 0.5;
        let base = g.a + t * along;
        profile_t.push(t);
        profile_depth.push(g.ring_depth(&base, &normal));
        quiet_width.push(g.quiet_zone_width(&base, &normal));
        let mut s = -reach_in;
        while s <= reach_out + 1e-9 {
            expected += 1;
            if let Some(value) = sampler.at(&(base + s * normal)) {
                samples.push(Sample {
                    profile: i,
                    tau,
                    s,
                    value,
                });
            }
            s += SAMPLE_STEP_PX;
        }
    }
    // A tag cut by the image border: the part that is missing is where the fit would be
    // least constrained, and AprilTag's corners there are guesses.
    if samples.len() < 40 || samples.len() * 20 < expected * 19 {
        return Err("the edge runs off the image");
    }
    let model = EdgeModel {
        geometry: g,
        profile_t,
        profile_depth,
        boundaries: g.inner_boundaries(&along),
        quiet_width,
        outer,
    };
    let p = initial_guess(
        &samples,
        |s| (s.s, s.value),
        g.cell_across,
        reach_in,
        white_out,
        background_from,
    );
    let fit = solve(
        &ProfileFit {
            model: &model,
            samples: &samples,
            evaluated: std::cell::Cell::new(0),
        },
        p,
        g,
        settings,
        &frame,
    )?;
    Ok(FirstPass { fit, pending: None })
}

/// The pixel model's fit of an edge from the guess `p`. An edge with a thinned share of its
/// pixels (`thin`) is iterated and concluded on that share, and returned with the share's
/// minimum and size for the polish on all of them ([`Pending`]); any other edge is iterated on
/// every pixel.
fn fit_pixels(
    model: &PixelModel,
    thinned: Option<&PixelModel>,
    p: Params,
    g: &EdgeGeometry,
    settings: &RefineSettings,
    frame: &EdgeFrame,
) -> Result<(WindowFit, Option<ThinnedMinimum>), &'static str> {
    let Some(thinned) = thinned else {
        return Ok((solve(model, p, g, settings, frame)?, None));
    };
    let (p, at) = minimise(thinned, p, settings)?;
    let fit = conclude(thinned, p, &at, g, settings, frame, Stage::Thinned)?;
    let share = thinned.len() as f64 / model.len() as f64;
    Ok((fit, Some(ThinnedMinimum { p, share })))
}

/// Where a thinned edge's fit ended ([`Pending`]).
struct ThinnedMinimum {
    p: Params,
    share: f64,
}

/// Within this distance (ideal px) of its last position each end of the detector's edge counts
/// as still: the detector's own corners jitter by 0.03–0.35 px between frames of a tag that has
/// not moved (outdoor renders at 3.5 m), while the last fit's line is within its noise.
const STILL_PX: f64 = 1.0;

/// Where one edge's fit ended, to start the same edge's fit in the next frame from.
#[derive(Debug, Clone, Copy, PartialEq)]
struct EdgeStart {
    /// The detector's edge the fit was made across (ideal pixels).
    a: Point2<f64>,
    b: Point2<f64>,
    /// The fitted edge at `a` and at `b`.
    fitted: [Point2<f64>; 2],
    p: Params,
    outer: bool,
}

impl EdgeStart {
    fn new(g: &EdgeGeometry, frame: &EdgeFrame, p: Params, outer: bool) -> Self {
        EdgeStart {
            a: g.a,
            b: g.b,
            fitted: [
                g.a + (p[0] - 0.5 * p[1]) * frame.normal,
                g.b + (p[0] + 0.5 * p[1]) * frame.normal,
            ],
            p,
            outer,
        }
    }

    /// The start of this frame's fit of the edge `g`: the last fit's levels and blur, and, if the
    /// detector's edge has not moved, the last fitted line (a still tag's minimum moves only by
    /// the noise); if it has, the last offsets from the detector's edge (its error on a tag
    /// changes slowly). None for a fit of the other model (with or without the background).
    fn guess(&self, g: &EdgeGeometry, frame: &EdgeFrame, outer: bool) -> Option<Params> {
        if self.outer != outer {
            return None;
        }
        let mut p = self.p;
        if (self.a - g.a).norm() <= STILL_PX && (self.b - g.b).norm() <= STILL_PX {
            let (s0, s1) = (
                (self.fitted[0] - g.a).dot(&frame.normal),
                (self.fitted[1] - g.b).dot(&frame.normal),
            );
            p[0] = 0.5 * (s0 + s1);
            p[1] = s1 - s0;
        }
        Some(p)
    }
}

/// The edge's directions in ideal pixels: `along` from `a` to `b`, `normal` outwards.
#[derive(Clone, Copy)]
struct EdgeFrame {
    along: Vector2<f64>,
    normal: Vector2<f64>,
    length: f64,
}

/// What the Levenberg–Marquardt solve needs of an edge model and its samples, the same for the
/// profile fit and the pixel-direct one.
trait EdgeResiduals {
    fn len(&self) -> usize;
    /// Cost and normal equations at `p`, in one pass over the samples, with every sample's
    /// residual and Jacobian row (what a conclusion from it needs).
    fn evaluate(&self, p: &Params) -> Evaluation;
    /// Samples evaluated so far, over every pass.
    fn evaluated(&self) -> usize;
    /// Parameters the fit estimates.
    fn free(&self) -> usize;
    /// Whether the model has the background's step beyond the quiet zone.
    fn outer(&self) -> bool;
    /// [`correlation_inflation`] for the model's samples, from their `residuals`.
    fn inflation(&self, residuals: &[Residual]) -> f64;
    /// Moves a candidate back inside the model's domain; by default it has no bounds.
    fn bound(&self, _p: &mut Params) {}
    /// The sampling's sub-pixel phase ripple, for [`standing_error_px`].
    fn ripple(&self) -> Ripple;
    /// The noise's variance from the differences of neighbouring samples along the edge (grey
    /// levels²), which a profile the model misses leaves out ([`MISMATCH_GAIN`]); None where the
    /// samples have no such neighbours (the profile fit: its bilinear samples share pixels).
    fn noise_along(&self, _residuals: &[Residual], _along: &Vector2<f64>) -> Option<f64> {
        None
    }
}

/// One pass of a model over its samples at `p`: the sum of squared residuals, JᵀJ and Jᵀr (the
/// background's parameters pinned when there is no outer step), and every sample's residual and
/// Jacobian row: the residuals a converged step away follow from them to second order
/// ([`Evaluation::residuals_at`]), which saves a pass.
///
/// The samples' rows [J, r] are gathered and the sums taken at the end, a block of samples at
/// a time ([`lower_products`]): sample by sample a rank-one update of JᵀJ was the largest single
/// cost of a pass. The rows' buffers are reused
/// from pass to pass ([`SPARE_BUFFERS`]).
struct Evaluation {
    p: Params,
    cost: f64,
    h: SMatrix<f64, NP, NP>,
    grad: Params,
    /// Each sample's Jacobian row, residual, s and τ: `STRIDE` values a sample.
    rows: Vec<f64>,
}

/// The values of a sample in [`Evaluation::rows`] that the sums are taken over: its Jacobian
/// row, then its residual.
const ROW: usize = NP + 1;
/// All of a sample's values there: those, then its place (s across the detector's edge, τ along
/// it).
const STRIDE: usize = ROW + 2;
/// Spare row buffers a thread keeps: two evaluations are alive at once in a fit (the current one
/// and a trial), so a fit's passes allocate nothing once its first two have.
const SPARE_BUFFERS: usize = 2;

thread_local! {
    static SPARE_ROWS: std::cell::RefCell<Vec<Vec<f64>>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl Evaluation {
    fn new(p: &Params, samples: usize) -> Self {
        let mut rows = SPARE_ROWS.with_borrow_mut(|spare| spare.pop().unwrap_or_default());
        rows.clear();
        rows.reserve(samples * STRIDE);
        Evaluation {
            p: *p,
            cost: 0.0,
            h: SMatrix::zeros(),
            grad: Params::zeros(),
            rows,
        }
    }

    /// Adds the sample at (s, τ) whose residual is `r` and Jacobian row `j`.
    #[inline]
    fn add(&mut self, s: f64, tau: f64, r: f64, j: &Params) {
        self.rows.extend_from_slice(j.as_slice());
        self.rows.extend_from_slice(&[r, s, tau]);
    }

    /// The sums from the rows, and the background's parameters pinned without an `outer` step.
    fn finish(mut self, outer: bool) -> Self {
        let sums = lower_products(&self.rows);
        for (i, row) in sums.iter().enumerate().take(NP) {
            for (k, &v) in row.iter().enumerate().take(i + 1) {
                self.h[(i, k)] = v;
                self.h[(k, i)] = v;
            }
        }
        self.grad = Params::from_column_slice(&sums[NP][..NP]);
        self.cost = sums[NP][NP];
        pin_background(outer, &mut self.h, &mut self.grad);
        self
    }

    /// Every sample's [`Residual`] at `p`, in the samples' order, from this evaluation's rows
    /// (r + J·(p − here)): what the covariance's correlation and the misfit share. The error is
    /// second order in the step, under 1e-6 grey levels for the few 1e-4 px a converged fit or
    /// a polish leaves.
    fn residuals_at(&self, p: &Params) -> Vec<Residual> {
        let step = p - self.p;
        self.rows
            .chunks_exact(STRIDE)
            .map(|row| Residual {
                across: row[ROW] - (p[0] + p[1] * row[ROW + 1]),
                value: row[NP] + Params::from_column_slice(&row[..NP]).dot(&step),
            })
            .collect()
    }
}

/// Samples whose rows [`lower_products`] takes together: a block that stays in registers and L1.
const BLOCK: usize = 8;

/// The lower triangle of AᵀA, A the rows' first `ROW` values of every sample (`STRIDE` apart):
/// a block of samples at a time, transposed, so that each of the 55 sums takes the block's
/// products in one vectorisable run instead of one sample's rank-one update at a time.
fn lower_products(rows: &[f64]) -> [[f64; ROW]; ROW] {
    let mut sums = [[0.0; ROW]; ROW];
    let mut block = [[0.0; BLOCK]; ROW];
    for chunk in rows.chunks(STRIDE * BLOCK) {
        let filled = chunk.len() / STRIDE;
        for (i, sample) in chunk.chunks_exact(STRIDE).enumerate() {
            for (column, &value) in block.iter_mut().zip(&sample[..ROW]) {
                column[i] = value;
            }
        }
        for column in &mut block {
            column[filled..].fill(0.0);
        }
        for a in 0..ROW {
            for b in 0..=a {
                let (x, y) = (&block[a], &block[b]);
                let mut dot = 0.0;
                for k in 0..BLOCK {
                    dot += x[k] * y[k];
                }
                sums[a][b] += dot;
            }
        }
    }
    sums
}

impl Drop for Evaluation {
    fn drop(&mut self) {
        let rows = std::mem::take(&mut self.rows);
        SPARE_ROWS.with_borrow_mut(|spare| {
            if spare.len() < SPARE_BUFFERS {
                spare.push(rows);
            }
        });
    }
}

/// A sample's offset across the edge fitted at `p` (px, outwards) and its residual there
/// (model − image, grey levels).
#[derive(Debug, Clone, Copy)]
struct Residual {
    across: f64,
    value: f64,
}

/// A sharp edge's standing error from the sampling's sub-pixel phase, A·exp(−k σ²) with σ the
/// fitted blur: `amplitude_px` A and `decay_per_px2` k, measured per sampling.
#[derive(Debug, Clone, Copy)]
struct Ripple {
    amplitude_px: f64,
    decay_per_px2: f64,
}

/// The profile fit: bilinear samples along profiles normal to the edge.
struct ProfileFit<'a> {
    model: &'a EdgeModel<'a>,
    samples: &'a [Sample],
    evaluated: std::cell::Cell<usize>,
}

impl EdgeResiduals for ProfileFit<'_> {
    fn len(&self) -> usize {
        self.samples.len()
    }

    fn outer(&self) -> bool {
        self.model.outer
    }

    fn ripple(&self) -> Ripple {
        PROFILE_RIPPLE
    }

    fn evaluated(&self) -> usize {
        self.evaluated.get()
    }

    fn evaluate(&self, p: &Params) -> Evaluation {
        self.evaluated
            .set(self.evaluated.get() + self.samples.len());
        let inner = self.model.inner_fractions(p[6].exp());
        let mut e = Evaluation::new(p, self.samples.len());
        for smp in self.samples {
            let (v, j) = self.model.eval(p, smp, inner[smp.profile]);
            e.add(smp.s, smp.tau, v - smp.value, &j);
        }
        e.finish(self.model.outer)
    }

    fn free(&self) -> usize {
        self.model.free()
    }

    fn inflation(&self, residuals: &[Residual]) -> f64 {
        correlation_inflation(self.samples, residuals)
    }
}

/// Fits `model` from the initial guess `p` (Levenberg–Marquardt), checks the result and
/// estimates its covariance.
fn solve(
    model: &impl EdgeResiduals,
    p: Params,
    g: &EdgeGeometry,
    settings: &RefineSettings,
    frame: &EdgeFrame,
) -> Result<WindowFit, &'static str> {
    let (p, at) = minimise(model, p, settings)?;
    conclude(model, p, &at, g, settings, frame, Stage::Final)
}

/// The offset steps (px) below which the fit has converged.
const CONVERGED_PX: f64 = 1e-4;
/// Damping at or below which a step is taken as Gauss–Newton's.
const GAUSS_NEWTON_LAMBDA: f64 = 1e-3;

fn converged(step: &Params) -> bool {
    step[0].abs() < CONVERGED_PX && step[1].abs() < CONVERGED_PX
}

/// The Levenberg–Marquardt minimum of `model`'s cost from the initial guess `p`, and the last
/// evaluation: at the minimum, or one converged step before it. Why that step is taken without
/// evaluating where it lands: an undamped step this small moves the cost and JᵀJ only at second
/// order, and checking it was a whole pass over the samples, a sixth of a fit.
fn minimise(
    model: &impl EdgeResiduals,
    p: Params,
    settings: &RefineSettings,
) -> Result<(Params, Evaluation), &'static str> {
    // NaN levels (no samples on one side) fail this too.
    if (p[4] - p[2]).partial_cmp(&settings.min_contrast) != Some(std::cmp::Ordering::Greater) {
        return Err("no contrast across the edge");
    }
    let mut at = model.evaluate(&p);
    let mut lambda = GAUSS_NEWTON_LAMBDA;
    for _ in 0..MAX_ITERATIONS {
        loop {
            if lambda > 1e8 {
                return Ok((at.p, at));
            }
            let mut damped = at.h;
            for d in 0..NP {
                damped[(d, d)] += lambda * at.h[(d, d)].max(1e-12);
            }
            let Some(step) = damped.cholesky().map(|c| c.solve(&(-at.grad))) else {
                lambda *= 10.0;
                continue;
            };
            let mut candidate = at.p + step;
            model.bound(&mut candidate);
            if converged(&step) && lambda <= GAUSS_NEWTON_LAMBDA {
                return Ok((candidate, at));
            }
            let next = model.evaluate(&candidate);
            if next.cost < at.cost {
                at = next;
                lambda = (lambda * 0.3).max(1e-9);
                if converged(&step) {
                    return Ok((at.p, at));
                }
                break;
            }
            lambda *= 10.0;
        }
    }
    Ok((at.p, at))
}

/// What a fit is concluded for.
#[derive(Clone, Copy, PartialEq)]
enum Stage {
    /// A thinned share's fit, which only decides the background and whether the tag is built
    /// again: its covariance from the residuals' variance alone (no correlation inflation), no
    /// standing error (0), no misfit.
    Thinned,
    /// The edge's fit.
    Final,
}

/// Checks the fit `p` of `model` and estimates its covariance from the evaluation `at` (at `p`
/// or a converged step from it): JᵀJ there, which differs from p's at second order, and the
/// noise the residuals at `p` show; for a final fit also its standing error, from their
/// structure.
fn conclude(
    model: &impl EdgeResiduals,
    p: Params,
    at: &Evaluation,
    g: &EdgeGeometry,
    settings: &RefineSettings,
    frame: &EdgeFrame,
    stage: Stage,
) -> Result<WindowFit, &'static str> {
    let outer = model.outer();
    let sigma = p[6].exp();
    let contrast = p[4] - p[2];
    if !p.iter().all(|v| v.is_finite()) {
        return Err("the fit diverged");
    }
    if contrast < settings.min_contrast {
        return Err("no contrast across the edge");
    }
    if sigma > g.cell_across || sigma < 0.05 {
        return Err("the fitted blur does not fit the tag's size");
    }
    if p[0].abs() + 0.5 * p[1].abs() > settings.max_shift_px {
        return Err("the fitted edge moved too far from the detector's");
    }
    // Gauss–Newton covariance of the parameters, with the noise the residuals show.
    let n = model.len();
    // At `p` itself: the misfit is coherent structure in the residuals, which a step's worth of
    // parameters would add.
    let residuals = at.residuals_at(&p);
    let cost = sum_of_squares(&residuals);
    let noise = cost / (n as f64 - model.free() as f64);
    let inflation = match stage {
        Stage::Final => model.inflation(&residuals),
        Stage::Thinned => 1.0,
    };
    let cov = at.h.try_inverse().ok_or("the edge fit is degenerate")? * noise * inflation;
    let offset_covariance = cov.fixed_view::<2, 2>(0, 0).into_owned();
    let (misfit, standing_px) = if stage == Stage::Final {
        let misfit = coherent_misfit(&residuals, p[6].exp(), inflation);
        let mismatch = model
            .noise_along(&residuals, &frame.along)
            .map(|along| (noise - along).max(0.0).sqrt());
        let standing_px = standing_error_px(
            &misfit,
            mismatch,
            contrast,
            sigma,
            g.cell_across,
            model.ripple(),
        );
        (misfit, standing_px)
    } else {
        (
            Misfit {
                odd: 0.0,
                even: 0.0,
            },
            0.0,
        )
    };
    // Background minus white at the edge's ends (it is linear along the edge), against its
    // standard error and the fraction of the contrast that would not matter.
    let background_white = outer
        && [-0.5, 0.5].iter().all(|&tau| {
            let mut d = Params::zeros();
            d[4] = -1.0;
            d[5] = -tau;
            d[7] = 1.0;
            d[8] = tau;
            let step = (p[7] - p[4]) + (p[8] - p[5]) * tau;
            let sd = (d.transpose() * cov * d)[(0, 0)].max(0.0).sqrt();
            step.abs() <= (WHITE_BACKGROUND_FRACTION * contrast).max(3.0 * sd)
        });
    Ok(WindowFit {
        edge: FittedEdge {
            a: g.a,
            along: frame.along,
            normal: frame.normal,
            length: frame.length,
            offset: Vector2::new(p[0], p[1]),
            offset_covariance,
            standing_px,
        },
        fit: EdgeFit {
            sigma_px: sigma,
            contrast,
            residual_rms: (cost / n as f64).sqrt(),
            samples: n,
            background_step: outer.then_some(p[7] - p[4]),
            background_modelled: outer,
            cell_px: g.cell_across,
            misfit_shape: misfit.odd,
            misfit_asymmetric: misfit.even,
            standing_px,
            evaluations: model.evaluated(),
        },
        background_white,
        start: EdgeStart::new(g, frame, p, outer),
    })
}

/// Width (px) of the bins across the edge in which residuals are averaged along it.
const MISFIT_BIN_PX: f64 = 0.25;
/// How far either side of the fitted edge (in blur σ, plus a pixel) the misfit is measured:
/// where the edge's position is decided.
const MISFIT_REACH_SIGMA: f64 = 2.0;
/// The standing error's three parts, measured on the analytic renderer over Gaussian, disk and
/// box blur, sub-pixel phase, tag size and noise (`tests/standing_error.rs`): a sharp edge's
/// sub-pixel phase ripple ([`Ripple`]); for the profile fit, whose fitted σ includes the
/// bilinear reading's own blur (a perfectly sharp edge fits at σ ≈ 0.6 px), 0.029 px at σ 0.64
/// and 0.005 at σ 1.1 on the renders...
const PROFILE_RIPPLE: Ripple = Ripple {
    amplitude_px: 0.065,
    decay_per_px2: 1.9,
};
/// ...for the pixel model, which has the pixel's footprint in its model: 0.002–0.009 px at σ 0.4
/// when the blur is the Gaussian, disk or box it expects (the analytic renderer), but 0.02–0.03
/// px at a fitted σ of 0.45–0.7 and ≈ 0.01 at 1 when the image was filtered after it was sampled
/// — a discrete Gaussian kernel on the pixels, as the supersampling renderer and many other
/// tools blur (and as a camera's demosaicing and sharpening do): the blurred edge is then
/// piecewise linear between the pixels, no smooth profile fits it, and a fit locked to one
/// sub-pixel phase (a near-axis-aligned edge) lands off by an amount that changes with that
/// phase. The bound is the filtered case's: measured by `tests/gate.rs`'s clean frames (σ
/// 0.3–1.4, NEES/8 of the corners 0.5–1.3 with it, 1.4–5 without) and held by
/// `correct_tags_in_clean_frames_pass_the_gate_at_every_distance`. The fitted σ absorbs most of
/// the mismatch, but not all: what the residuals keep of it lowers the bound where the image
/// shows it is not needed ([`MISMATCH_GAIN`])...
const PIXEL_RIPPLE: Ripple = Ripple {
    amplitude_px: 0.036,
    decay_per_px2: 1.0,
};
/// ...a soft edge on small cells, where the inner ring's and the quiet zone's blurred steps reach
/// the edge and their tails are the wrong shape: K·σ·(σ / cell)². Measured on fits built on
/// their own corners (`RefineSettings::anchor_on_refined`; built on AprilTag's, the detector's
/// error came on top): 0.008–0.019 px at σ 2 on 10-px cells and 0.047–0.13 on 5-px cells
/// (Gaussian to box, analytic renders, `tests/standing_error.rs`), 0.037 px at σ 2 on 6.7-px
/// cells (outdoor renders at 15 m, `tests/corner_refinement.rs`)...
const SOFT_GAIN: f64 = 0.2;
/// ...and the asymmetric (even) misfit, as the edge move that would explain it: misfit over the
/// edge's steepest gradient. A blurred step less its mid-level is odd about the edge for any
/// symmetric PSF, so a blur of the wrong shape leaves an odd residual and no bias (the defocus
/// disk's is 0.03–0.13 px of "move" on the renders while its corners are unbiased); what is even
/// is what an asymmetric profile leaves — an undeclared gamma, light changing across the edge,
/// an unmodelled background — and on the renders it stays under 0.02 px.
const ASYMMETRIC_MISFIT_GAIN: f64 = 1.0;
/// The phase ripple as the image shows it. A profile the model misses by the same amount at the
/// same offset across the edge leaves residuals that neighbouring pixels along the edge share,
/// while the noise differs between them: the residuals' variance less half their neighbours'
/// squared differences ([`EdgeResiduals::noise_along`]) is the mismatch's, and that mismatch
/// over the edge's steepest gradient, times this gain, is how far it may have pulled the edge;
/// the sharp edge's standing error is the less of that and the [`Ripple`] bound. Measured on
/// clean frames (blur 0.6 px, noise 2) of a 0.46 m tag at 5–15 m, 6 phases × 16 draws: blurred
/// after sampling (the supersampling renderer) the mismatch is 1.7–3 grey levels and the
/// standing error 0.008–0.014 px, the move at gain 1 0.010–0.017 px; the phase a frame happens to
/// meet spreads more than that RMS, and the gate's clean frames need gain 3 to pass every correct
/// tag (at 2, one in 60 fails), which is the bound again there. On smooth optics (the analytic
/// renderer) the mismatch is near the noise, the standing error 0.000–0.003 px and the move at
/// gain 1 0.001–0.009 px: gain 3 takes the bound's 0.025 px down to 0.003–0.027. JPEG's
/// correlated noise reads as mismatch, so it errs towards the bound.
const MISMATCH_GAIN: f64 = 3.0;

/// The residuals' structure that is coherent along the edge, split into its odd and even parts
/// about the fitted edge, RMS in grey levels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Misfit {
    odd: f64,
    even: f64,
}

/// A profile the model has the wrong shape for leaves the same residual at the same offset
/// across the edge all along it; noise, and a phase ripple that changes along the edge, average
/// out of the edge's position and out of bins along it alike. Per bin of offset across the
/// fitted edge: the mean residual, paired with its mirror bin into odd and even parts, each
/// squared less its noise (the bins' own variances over their counts, times `inflation` for
/// residuals correlated over neighbouring pixels), weighted by the edge's gradient there.
///
/// Each part is a sum of squares less their expected noise, so noise alone leaves it scattered
/// about zero by its standard error, and the square root of its positive half would report
/// structure where there is none (0.2–0.5 grey levels at noise 8 on the outdoor renders, a
/// standing error of 0.02–0.03 px that repeated frames show is not there). A part counts only
/// when it exceeds [`MISFIT_SIGNIFICANCE`] standard errors, and then at its full estimate.
fn coherent_misfit(residuals: &[Residual], sigma: f64, inflation: f64) -> Misfit {
    let half_bins = ((MISFIT_REACH_SIGMA * sigma + 1.0) / MISFIT_BIN_PX).ceil() as usize;
    let reach = half_bins as f64 * MISFIT_BIN_PX;
    let bins = 2 * half_bins;
    let mut sum = vec![0.0; bins];
    let mut sum_sq = vec![0.0; bins];
    let mut count = vec![0usize; bins];
    for r in residuals.iter().filter(|r| r.across.abs() < reach) {
        let bin = (((r.across + reach) / MISFIT_BIN_PX) as usize).min(bins - 1);
        sum[bin] += r.value;
        sum_sq[bin] += r.value * r.value;
        count[bin] += 1;
    }
    // (mean, variance of the mean) of a bin.
    let stats = |b: usize| {
        let n = count[b] as f64;
        let mean = sum[b] / n;
        let variance = inflation * (sum_sq[b] / n - mean * mean).max(0.0) / (n - 1.0);
        (mean, variance)
    };
    let (mut odd, mut even, mut weight) = (Excess::default(), Excess::default(), 0.0);
    for b in half_bins..bins {
        let mirror = bins - 1 - b;
        if count[b] < 2 || count[mirror] < 2 {
            continue;
        }
        let ((m1, v1), (m2, v2)) = (stats(b), stats(mirror));
        let centre = (b as f64 + 0.5) * MISFIT_BIN_PX - reach;
        let w = (-0.5 * (centre / sigma).powi(2)).exp();
        let noise = (v1 + v2) / 4.0;
        odd.add(w, 0.5 * (m1 - m2), noise);
        even.add(w, 0.5 * (m1 + m2), noise);
        weight += w;
    }
    Misfit {
        odd: odd.rms(weight),
        even: even.rms(weight),
    }
}

/// Standard errors a misfit must exceed to count ([`coherent_misfit`]): noise alone passes on
/// about one edge in 700.
const MISFIT_SIGNIFICANCE: f64 = 3.0;

/// A weighted sum of squared means less their noise, with its variance: a mean m̂ of variance v
/// has E[m̂² − v] = m², Var[m̂²] = 2v² + 4m²v.
#[derive(Default)]
struct Excess {
    sum: f64,
    variance: f64,
}

impl Excess {
    fn add(&mut self, w: f64, mean: f64, noise: f64) {
        let excess = mean * mean - noise;
        self.sum += w * excess;
        self.variance += w * w * (2.0 * noise * noise + 4.0 * excess.max(0.0) * noise);
    }

    /// The RMS structure over the total weight, when it is significant.
    fn rms(&self, weight: f64) -> f64 {
        if weight <= 0.0 || self.sum <= MISFIT_SIGNIFICANCE * self.variance.sqrt() {
            return 0.0;
        }
        (self.sum / weight).sqrt()
    }
}

/// The standing error (σ, px) of an edge of blur `sigma` on cells `cell` px deep, whose profile
/// the model misses by `misfit` coherently and by `mismatch` (grey levels, where the samples
/// could tell it from the noise) in all: the parts of [`Ripple`] (lowered by
/// [`MISMATCH_GAIN`]), [`SOFT_GAIN`] and [`ASYMMETRIC_MISFIT_GAIN`] in quadrature.
fn standing_error_px(
    misfit: &Misfit,
    mismatch: Option<f64>,
    contrast: f64,
    sigma: f64,
    cell: f64,
    ripple: Ripple,
) -> f64 {
    let as_move = |grey: f64| grey * sigma * (2.0 * std::f64::consts::PI).sqrt() / contrast;
    let bound = ripple.amplitude_px * (-ripple.decay_per_px2 * sigma * sigma).exp();
    let sharp = match mismatch {
        Some(grey) => bound.min(MISMATCH_GAIN * as_move(grey)),
        None => bound,
    };
    let soft = SOFT_GAIN * sigma * (sigma / cell).powi(2);
    let asymmetric = ASYMMETRIC_MISFIT_GAIN * as_move(misfit.even);
    (sharp * sharp + soft * soft + asymmetric * asymmetric).sqrt()
}

/// The window of one edge fit in the edge's ideal coordinates: `t` pixels along it from `a`,
/// `s` across it, positive outwards.
struct Window {
    t_from: f64,
    t_to: f64,
    s_from: f64,
    s_to: f64,
}

impl Window {
    fn contains(&self, t: f64, s: f64) -> bool {
        t >= self.t_from && t <= self.t_to && s >= self.s_from && s <= self.s_to
    }
}

/// One recorded pixel of the pixel-direct fit: where it is in the image and, in ideal pixels,
/// along (t from the edge's start, τ = t/length − ½) and across (s, outwards) the edge; its
/// linear grey level; the black ring's depth and the quiet zone's width across the edge at its
/// t (perspective makes both change along the edge); and its footprint: the pixel's square, in
/// ideal pixels, projected onto the edge's normal (the sum of two boxes, widths `wa`, `wb`) and
/// its variance along the edge (px²).
#[derive(Debug, Clone)]
struct PixelSample {
    x: i32,
    y: i32,
    tau: f64,
    t: f64,
    s: f64,
    value: f64,
    depth: f64,
    quiet: f64,
    wa: f64,
    wb: f64,
    var_t: f64,
}

/// Runs of the pixel samples along image rows: (y, first sample, one past the last), each run's
/// samples at consecutive x, the runs sorted by y and then x (a row holds several when the
/// samples are thinned, `thin`).
type Rows = Vec<(i32, usize, usize)>;

/// The most pixels an edge's fit iterates on. A large tag's edge holds thousands (2 800 at 5 m
/// in the paper's camera), each evaluated on every pass of the fit; beyond this many the fit
/// first finds its minimum on a share of them (`thin`), then takes it to every pixel's in two
/// Gauss–Newton steps (`polish`): three passes over all of them instead of six or seven, and the
/// precision of all of them.
const MAX_EDGE_PIXELS: usize = 700;
/// Width (ideal pixels along the edge) of the bands across it that thinning keeps or drops.
const THINNING_BAND_PX: f64 = 2.0;

/// At most about [`MAX_EDGE_PIXELS`] of `samples`: every kth band across the edge,
/// [`THINNING_BAND_PX`] wide, the bands spread over the whole edge so that its turn is measured
/// on its full length. `None` when there are no more than that.
fn thin(samples: &[PixelSample], t_from: f64) -> Option<Vec<PixelSample>> {
    let k = samples.len().div_ceil(MAX_EDGE_PIXELS);
    let kept =
        |p: &&PixelSample| (((p.t - t_from) / THINNING_BAND_PX).floor() as usize).is_multiple_of(k);
    (k > 1).then(|| {
        // Counted first: collected from a filter the share would be grown by doubling.
        let mut share = Vec::with_capacity(samples.iter().filter(kept).count());
        share.extend(samples.iter().filter(kept).cloned());
        share
    })
}

/// The runs of `samples` (in row order, each row's in increasing x).
fn runs(samples: &[PixelSample]) -> Rows {
    let continues = |i: usize| {
        i > 0 && samples[i - 1].y == samples[i].y && samples[i - 1].x + 1 == samples[i].x
    };
    // Counted first, so the runs are not grown by doubling.
    let mut rows = Rows::with_capacity((0..samples.len()).filter(|&i| !continues(i)).count());
    for (i, p) in samples.iter().enumerate() {
        match rows.last_mut() {
            Some((_, _, end)) if continues(i) => *end = i + 1,
            _ => rows.push((p.y, i, i + 1)),
        }
    }
    rows
}

/// Two Gauss–Newton steps on every pixel from `p`, the minimum of the thinned edge's fit: that
/// is within its noise (a few hundredths of a pixel) of the whole edge's, the first step leaves
/// about the square of that and the second as little as the full fit's own stopping rule
/// (`tests/corner_refinement.rs`: corners within 3e-4 px of iterating on every pixel, their σ
/// within 0.3 %). Returns the parameters and the evaluation at the second step's start, on
/// whose JᵀJ the covariance rests (it changes with the parameters only at second order).
fn polish(model: &PixelModel, p: Params) -> Result<(Params, Evaluation), &'static str> {
    let gauss_newton = |at: &Evaluation| -> Result<Params, &'static str> {
        let step =
            at.h.cholesky()
                .ok_or("the edge fit is degenerate")?
                .solve(&(-at.grad));
        let mut next = at.p + step;
        model.bound(&mut next);
        Ok(next)
    };
    let second = model.evaluate(&gauss_newton(&model.evaluate(&p))?);
    Ok((gauss_newton(&second)?, second))
}

/// Boundary points per ideal pixel of the window's outline, when mapping it to recorded pixels:
/// distortion bends its sides by at most a few tenths of a pixel over a tag's edge, and the rows
/// are padded by a pixel besides.
const OUTLINE_STEP_PX: f64 = 2.0;

/// The recorded pixels whose centres, in ideal pixels, lie in `window`: row by row, between
/// where the window's outline (mapped to recorded pixels) crosses the row, each pixel mapped to
/// ideal pixels and kept if it is in the window and on the image. Also returns their runs and
/// how many pixel centres the window holds, on the image or not.
fn pixel_samples(
    sampler: &Sampler,
    g: &EdgeGeometry,
    frame: &EdgeFrame,
    window: &Window,
) -> Result<(Vec<PixelSample>, Rows, usize), &'static str> {
    let map = RecordedToIdeal::new(
        sampler.camera,
        g.a,
        (frame.along, frame.normal),
        frame.length,
        (window.s_from, window.s_to),
    )
    .ok_or("the camera model cannot map the edge")?;
    let at = |t: f64, s: f64| map.to_recorded(&(g.a + t * frame.along + s * frame.normal));
    let sides = [
        ((window.t_from, window.s_from), (window.t_to, window.s_from)),
        ((window.t_to, window.s_from), (window.t_to, window.s_to)),
        ((window.t_to, window.s_to), (window.t_from, window.s_to)),
        ((window.t_from, window.s_to), (window.t_from, window.s_from)),
    ];
    let points = |((t0, s0), (t1, s1)): ((f64, f64), (f64, f64))| {
        let span = f64::abs(t1 - t0).max(f64::abs(s1 - s0));
        (span / OUTLINE_STEP_PX).ceil().max(1.0) as usize
    };
    let mut outline = Vec::with_capacity(sides.iter().map(|&side| points(side)).sum());
    for side in sides {
        let ((t0, s0), (t1, s1)) = side;
        let n = points(side);
        for k in 0..n {
            let f = k as f64 / n as f64;
            outline.push(at(t0 + f * (t1 - t0), s0 + f * (s1 - s0)));
        }
    }
    if !outline.iter().all(|p| p.x.is_finite() && p.y.is_finite()) {
        return Err("the camera model cannot map the edge");
    }
    let (y_min, y_max) = outline
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
    // Ring depth and quiet-zone width change slowly along the edge (perspective): taken at
    // every pixel along it and interpolated, within 1e-5 px of the exact (their curvature over a
    // tag's edge is a few 1e-4 px per px²), for a fraction of the cost of the homographies.
    let n_t = ((window.t_to - window.t_from).ceil().max(1.0)) as usize;
    let step_t = (window.t_to - window.t_from) / n_t as f64;
    let across: Vec<(f64, f64)> = (0..=n_t)
        .map(|i| {
            let base = g.a + (window.t_from + step_t * i as f64) * frame.along;
            (
                g.ring_depth(&base, &frame.normal),
                g.quiet_zone_width(&base, &frame.normal),
            )
        })
        .collect();
    let across_at = |t: f64| {
        let u = ((t - window.t_from) / step_t).clamp(0.0, n_t as f64);
        let i = (u.floor() as usize).min(n_t.saturating_sub(1));
        let f = u - i as f64;
        let (a, b) = (across[i], across[(i + 1).min(n_t)]);
        (a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1))
    };
    let (w, h) = sampler.image.dimensions();
    // About one pixel per ideal pixel of the window: reserved once, not grown by doubling.
    let area = (window.t_to - window.t_from) * (window.s_to - window.s_from);
    let mut samples = Vec::with_capacity((1.1 * area.max(0.0)) as usize + 64);
    let mut expected = 0usize;
    // Each row's x range from the outline's segments within a pixel of it (their ends bound
    // where the outline crosses the row, with some to spare): every segment put into the few
    // rows it reaches, not every row scanning every segment.
    let first_row = (y_min - 1.0).floor() as i32;
    let last_row = (y_max + 1.0).ceil() as i32;
    let mut spans = vec![(f64::INFINITY, f64::NEG_INFINITY); (last_row - first_row + 1) as usize];
    for (k, p) in outline.iter().enumerate() {
        let q = &outline[(k + 1) % outline.len()];
        let (from, to) = (
            (p.y.min(q.y) - 1.0).ceil() as i32,
            (p.y.max(q.y) + 1.0).floor() as i32,
        );
        for y in from.max(first_row)..=to.min(last_row) {
            let span = &mut spans[(y - first_row) as usize];
            span.0 = span.0.min(p.x.min(q.x));
            span.1 = span.1.max(p.x.max(q.x));
        }
    }
    for (y, &(x_min, x_max)) in (first_row..).zip(&spans) {
        let yf = y as f64;
        if x_min > x_max {
            continue;
        }
        for x in (x_min - 1.0).floor() as i32..=(x_max + 1.0).ceil() as i32 {
            let recorded = Point2::new(x as f64, yf);
            let Some((ideal, to_ideal)) = map.to_ideal(&recorded) else {
                continue;
            };
            let d = ideal - g.a;
            let (t, s) = (d.dot(&frame.along), d.dot(&frame.normal));
            if !window.contains(t, s) {
                continue;
            }
            expected += 1;
            if x < 0 || y < 0 || x as u32 >= w || y as u32 >= h {
                continue;
            }
            let (depth, quiet) = across_at(t);
            let (wa, wb) = footprint_widths(&to_ideal, &frame.normal);
            let (ta, tb) = footprint_widths(&to_ideal, &frame.along);
            samples.push(PixelSample {
                x,
                y,
                tau: t / frame.length - 0.5,
                t,
                s,
                value: sampler.linear(sampler.image.get_pixel(x as u32, y as u32).0[0]),
                depth,
                quiet,
                wa,
                wb,
                var_t: (ta * ta + tb * tb) / 12.0,
            });
        }
    }
    let rows = runs(&samples);
    Ok((samples, rows, expected))
}

/// The edge model of [`EdgeModel`] as the recorded pixels see it, fitted to the pixels
/// themselves: each of its three steps (the black edge, the inner ring, the quiet zone's outer
/// boundary) averaged over the pixel's footprint across the edge, exactly ([`StepKernel`]); the
/// inner ring's pattern along the edge blurred by σ and, to second order, by the footprint along
/// the edge (its variance added to σ², the error of which is a fraction of a percent of the inner
/// step, a cell away from the edge). Ring depth, quiet-zone width and inner fraction are the
/// pixel's own, not a profile's.
struct PixelModel {
    samples: Vec<PixelSample>,
    /// Where along the edge (pixels from its start) the inner ring turns white (+1) or black
    /// (−1): D(t) is the sum of their blurred steps. Boundaries between cells of one colour are
    /// left out, since their steps cancel.
    transitions: Vec<(f64, f64)>,
    outer: bool,
    rows: Rows,
    /// All samples share one footprint, so each pass's steps are tabulated ([`StepTable`]).
    one_footprint: bool,
    evaluated: AtomicUsize,
}

/// The inner ring's colour changes along the edge, (boundary, +1 to white or −1 to black), from
/// the cells' colours and their `boundaries` (one more than cells).
fn transitions(white: &[bool], boundaries: &[f64]) -> Vec<(f64, f64)> {
    let sign = |w: bool| if w { 1.0 } else { -1.0 };
    let mut out = Vec::with_capacity(white.len() + 1);
    let mut previous = false;
    for (j, &w) in white.iter().chain(std::iter::once(&false)).enumerate() {
        if w != previous {
            out.push((boundaries[j], sign(w)));
        }
        previous = w;
    }
    out
}

/// What the pixel model takes once per σ and pixel footprint rather than at every pixel: the
/// steps' kernel across the edge and the inner ring's blur along it, 1/σ_t and σ²/σ_t² with
/// σ_t² = σ² + the footprint's variance along the edge.
struct PixelKernel {
    step: StepKernel,
    /// The step tabulated, when the pass's pixels share its footprint.
    table: Option<StepTable>,
    var_t: f64,
    inv_sigma_t: f64,
    ratio_t: f64,
}

impl PixelKernel {
    /// The kernel of `smp`'s footprint; with `tabulate`, read from a [`StepTable`] (worth its
    /// few hundred evaluations only when many pixels share the footprint).
    fn new(sigma: f64, smp: &PixelSample, tabulate: bool) -> Self {
        let sigma_t2 = sigma * sigma + smp.var_t;
        let step = StepKernel::new(sigma, smp.wa, smp.wb);
        PixelKernel {
            table: tabulate.then(|| StepTable::new(&step)).flatten(),
            step,
            var_t: smp.var_t,
            inv_sigma_t: 1.0 / sigma_t2.sqrt(),
            ratio_t: sigma * sigma / sigma_t2,
        }
    }

    /// Whether `smp` has this kernel's footprint: all of a window's pixels without distortion.
    fn fits(&self, smp: &PixelSample) -> bool {
        self.step.widths == (smp.wa, smp.wb) && self.var_t == smp.var_t
    }

    /// (F, dF/dx, dF/d ln σ) of the step at x.
    #[inline]
    fn step_at(&self, x: f64) -> (f64, f64, f64) {
        match &self.table {
            Some(table) => table.eval(x),
            None => self.step.eval(x),
        }
    }
}

/// Whether all of `samples` share one footprint (an undistorted camera's window).
fn one_footprint(samples: &[PixelSample]) -> bool {
    samples.first().is_some_and(|f| {
        samples
            .iter()
            .all(|s| (s.wa, s.wb, s.var_t) == (f.wa, f.wb, f.var_t))
    })
}

impl PixelModel {
    /// The same edge on [`thin`]'s share of its pixels, if it has more than
    /// [`MAX_EDGE_PIXELS`]; only iterated on.
    fn thinned(&self, t_from: f64) -> Option<PixelModel> {
        let samples = thin(&self.samples, t_from)?;
        Some(PixelModel {
            rows: runs(&samples),
            one_footprint: one_footprint(&samples),
            samples,
            transitions: self.transitions.clone(),
            outer: self.outer,
            evaluated: AtomicUsize::new(0),
        })
    }

    /// `f(i, j)` for every pair of samples whose pixels lie `(dx, dy)` apart, dx in `dxs` (sample
    /// j's at sample i's x + dx, y + dy). Row `dy` = 0 pairs a run only with itself (dx > 0:
    /// the runs of a row are apart by more than a pixel). Runs hold consecutive x and are
    /// sorted by (y, first x), so the pairs of two runs at one offset are one contiguous
    /// stretch of each, and the runs `dy` rows on are found by one cursor over all of them.
    fn for_each_pair(
        &self,
        dy: i32,
        dxs: std::ops::RangeInclusive<i32>,
        mut f: impl FnMut(usize, usize),
    ) {
        let mut cursor = 0;
        for (r, &(y, start, end)) in self.rows.iter().enumerate() {
            let others = if dy == 0 {
                &self.rows[r..=r]
            } else {
                while self.rows.get(cursor).is_some_and(|o| o.0 < y + dy) {
                    cursor += 1;
                }
                let n = self.rows[cursor..]
                    .iter()
                    .take_while(|o| o.0 == y + dy)
                    .count();
                &self.rows[cursor..cursor + n]
            };
            let (xa, len_a) = (self.samples[start].x, (end - start) as i32);
            for &(_, s, e) in others {
                let (xb, len_b) = (self.samples[s].x, (e - s) as i32);
                for dx in dxs.clone() {
                    let from = xa.max(xb - dx);
                    let to = (xa + len_a).min(xb + len_b - dx);
                    for x in from..to {
                        f(start + (x - xa) as usize, s + (x + dx - xb) as usize);
                    }
                }
            }
        }
    }

    /// D(t) and dD/d(ln σ) at t along the edge, blurred along it by σ_t (`kernel`):
    /// Σ ±Φ((t − bₖ)/σ_t) over the inner ring's colour changes (`transitions`).
    fn inner_fraction(&self, t: f64, kernel: &PixelKernel) -> (f64, f64) {
        let (mut d, mut dd) = (0.0, 0.0);
        for &(boundary, sign) in &self.transitions {
            let z = (t - boundary) * kernel.inv_sigma_t;
            let (c, f) = normal_cdf_pdf(z);
            d += sign * c;
            dd -= sign * f * z;
        }
        // d ln σ_t / d ln σ = σ²/σ_t².
        (d, dd * kernel.ratio_t)
    }

    /// The model and its Jacobian at every pixel, in order, at σ = `exp(p[6])`.
    fn for_each(&self, p: &Params, mut f: impl FnMut(&PixelSample, f64, Params)) {
        let Some(first) = self.samples.first() else {
            return;
        };
        let sigma = p[6].exp();
        let mut kernel = PixelKernel::new(sigma, first, self.one_footprint);
        for smp in &self.samples {
            if !kernel.fits(smp) {
                kernel = PixelKernel::new(sigma, smp, false);
            }
            let (v, j) = self.eval(p, &kernel, smp);
            f(smp, v, j);
        }
    }

    /// The model and its Jacobian at one pixel, with `kernel` for its footprint at σ = `exp(p[6])`.
    fn eval(&self, p: &Params, kernel: &PixelKernel, smp: &PixelSample) -> (f64, Params) {
        let tau = smp.tau;
        let e = p[0] + p[1] * tau;
        let black = p[2] + p[3] * tau;
        let white = p[4] + p[5] * tau;
        let step = white - black;
        let step_at = |x: f64| kernel.step_at(x);
        let (c1, d1, s1) = step_at(smp.s - e);
        let (c2, d2, s2) = step_at(smp.s - e + smp.depth);
        // The inner ring matters only where its step has not settled to white.
        let (d, dd) = if c2 < 1.0 {
            self.inner_fraction(smp.t, kernel)
        } else {
            (0.0, 0.0)
        };
        let shape = c1 + d * (1.0 - c2);
        let mut d_e = step * (-d1 + d * d2);
        let mut d_sigma = step * (s1 - d * s2 + dd * (1.0 - c2));
        let mut value = black + step * shape;
        let mut outer = 0.0;
        if self.outer {
            let (c3, d3, s3) = step_at(smp.s - e - smp.quiet);
            let rise = p[7] + p[8] * tau - white;
            outer = c3;
            value += rise * c3;
            d_e -= rise * d3;
            d_sigma += rise * s3;
        }
        let jac = Params::from([
            d_e,
            d_e * tau,
            1.0 - shape,
            (1.0 - shape) * tau,
            shape - outer,
            (shape - outer) * tau,
            d_sigma,
            outer,
            outer * tau,
        ]);
        (value, jac)
    }
}

impl EdgeResiduals for PixelModel {
    fn len(&self) -> usize {
        self.samples.len()
    }

    fn outer(&self) -> bool {
        self.outer
    }

    /// Pixels side by side along the edge's nearer image axis (in a row for an edge nearer
    /// horizontal, in a column otherwise): on a near-axis-aligned edge they sit at the same
    /// offset across it, where the ripple is the same.
    fn noise_along(&self, residuals: &[Residual], along: &Vector2<f64>) -> Option<f64> {
        let (dy, dx) = if along.x.abs() >= along.y.abs() {
            (0, 1)
        } else {
            (1, 0)
        };
        let (mut sum, mut pairs) = (0.0, 0usize);
        self.for_each_pair(dy, dx..=dx, |i, j| {
            sum += (residuals[i].value - residuals[j].value).powi(2);
            pairs += 1;
        });
        (pairs >= MIN_NOISE_PAIRS).then(|| sum / (2.0 * pairs as f64))
    }

    fn ripple(&self) -> Ripple {
        PIXEL_RIPPLE
    }

    fn evaluated(&self) -> usize {
        self.evaluated.load(Ordering::Relaxed)
    }

    fn evaluate(&self, p: &Params) -> Evaluation {
        self.evaluated
            .fetch_add(self.samples.len(), Ordering::Relaxed);
        let mut e = Evaluation::new(p, self.samples.len());
        self.for_each(p, |smp, v, j| e.add(smp.s, smp.tau, v - smp.value, &j));
        e.finish(self.outer)
    }

    /// σ no smaller than `PIXEL_MIN_SIGMA_PX`. Why: the pixels' own footprint is in the model,
    /// so an image with no blur at all (a render without defocus) fits σ → 0, where the model
    /// stops depending on σ and ln σ would wander off; at the bound the model is within a
    /// fraction of a percent of the unblurred one.
    fn bound(&self, p: &mut Params) {
        p[6] = p[6].max(PIXEL_MIN_SIGMA_PX.ln());
    }

    fn free(&self) -> usize {
        if self.outer {
            NP
        } else {
            NP - BACKGROUND.len()
        }
    }

    /// As [`correlation_inflation`], over the pixel grid: the variance factor of a mean over a
    /// field whose correlation reaches `INFLATION_LAGS` pixels, 1 + Σ ρ(dx, dy) over the offsets
    /// of the (2L + 1)² neighbourhood, from the residuals. Without interpolation neighbouring
    /// samples share no pixel, so this is what the image's own correlations (JPEG, demosaicing,
    /// sharpening) and the model's leftovers leave. Why not the profile fit's separable
    /// (1 + 2ρ_x)(1 + 2ρ_y): JPEG's correlations are not separable (the diagonal neighbours
    /// correlate less than ρ_x·ρ_y) and turn negative at lag 2, and the product over-predicted
    /// the corners' spread (`tests/corner_covariance.rs`, see `pixel_model`).
    fn inflation(&self, residuals: &[Residual]) -> f64 {
        if self.rows.is_empty() {
            return 1.0;
        }
        let total = sum_of_squares(residuals);
        // Half of the neighbourhood: the other half is the same pairs the other way.
        const L: i32 = INFLATION_LAGS;
        let mut sum = 0.0;
        let mut add = |i: usize, j: usize| sum += residuals[i].value * residuals[j].value;
        self.for_each_pair(0, 1..=L, &mut add);
        for dy in 1..=L {
            self.for_each_pair(dy, -L..=L, &mut add);
        }
        (1.0 + 2.0 * sum / total).clamp(1.0, MAX_INFLATION)
    }
}

/// Fewest neighbouring pairs from which [`EdgeResiduals::noise_along`] takes the noise.
const MIN_NOISE_PAIRS: usize = 50;

/// The pixel model's smallest blur, ideal pixels: above the 0.05 px below which `solve` takes a
/// fit for something other than an edge (for the profile fit, whose bilinear reads add their own
/// blur of about 0.3 px, a sharper edge cannot be), so that a sharp image's edges pass.
const PIXEL_MIN_SIGMA_PX: f64 = 0.06;

/// How far (pixels) the pixel model's [`EdgeResiduals::inflation`] takes the residuals'
/// correlation to reach.
const INFLATION_LAGS: i32 = 1;
/// The profile fit's largest factor, (1 + 2·0.95)².
const MAX_INFLATION: f64 = 8.41;

/// How much more the fit's parameters vary than independent samples would let them: neighbouring
/// samples share pixels (bilinear reads one pixel apart), and blur-free sensor noise that passed
/// through JPEG is correlated over a few pixels. From the residuals' lag-one correlations across
/// the edge (within a profile) and along it (between neighbouring profiles), as
/// (1 + 2ρ_across)(1 + 2ρ_along), the variance factor of a mean of an AR(1)-like sequence.
fn correlation_inflation(samples: &[Sample], residuals: &[Residual]) -> f64 {
    let residual = |i: usize| residuals[i].value;
    let total = sum_of_squares(residuals);
    let (mut across, mut along) = (0.0, 0.0);
    for i in 1..samples.len() {
        if samples[i].profile == samples[i - 1].profile {
            across += residual(i) * residual(i - 1);
        }
    }
    // Samples of neighbouring profiles at the same offset across the edge.
    let per_profile = samples
        .iter()
        .filter(|s| s.profile == samples[0].profile)
        .count();
    for i in per_profile..samples.len() {
        let j = i - per_profile;
        if samples[i].profile == samples[j].profile + 1
            && (samples[i].s - samples[j].s).abs() < 1e-9
        {
            along += residual(i) * residual(j);
        }
    }
    let rho = |c: f64| (c / total).clamp(0.0, 0.95);
    (1.0 + 2.0 * rho(across)) * (1.0 + 2.0 * rho(along))
}

/// Σ value² of the residuals: the lag-zero term the correlations are measured against.
fn sum_of_squares(residuals: &[Residual]) -> f64 {
    residuals.iter().map(|r| r.value * r.value).sum()
}

/// Levels from the black ring's middle, the quiet zone's outer part (out to `white_out`) and the
/// background (from `background_from`, if the window sees it), a one-pixel blur, the edge where
/// the detector put it.
fn initial_guess<S>(
    samples: &[S],
    level: impl Fn(&S) -> (f64, f64),
    cell: f64,
    reach_in: f64,
    white_out: f64,
    background_from: Option<f64>,
) -> Params {
    let mean = |keep: &dyn Fn(f64) -> bool| {
        let (sum, n) = samples
            .iter()
            .map(&level)
            .filter(|&(s, _)| keep(s))
            .fold((0.0, 0.0), |(sum, n), (_, value)| (sum + value, n + 1.0));
        if n > 0.0 { sum / n } else { f64::NAN }
    };
    let (near, far) = ((0.3 * cell).min(0.5 * reach_in), (0.7 * cell).min(reach_in));
    let black = mean(&|s| s <= -near && s >= -far);
    let white = mean(&|s| s >= 0.6 * white_out && s <= white_out);
    let background = background_from
        .map(|from| mean(&|s| s >= from))
        .filter(|b| b.is_finite())
        .unwrap_or(white);
    Params::from([0.0, 0.0, black, 0.0, white, 0.0, 0.0, background, 0.0])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A slightly perspective tag of 8-px cells, for the Jacobian checks of both models.
    const JACOBIAN_TAG: [Point2<f64>; 4] = [
        Point2::new(0.0, 0.0),
        Point2::new(64.0, 0.0),
        Point2::new(62.0, -60.0),
        Point2::new(1.0, -63.0),
    ];

    /// Its bottom edge, with an inner ring of both colours.
    fn jacobian_geometry(to_image: &TagHomography) -> EdgeGeometry<'_> {
        EdgeGeometry {
            a: JACOBIAN_TAG[0],
            b: JACOBIAN_TAG[1],
            centre: Vector2::new(32.0, -32.0),
            cell_along: 8.0,
            cell_across: 7.5,
            inner_white: vec![false, true, true, false, true, false, true, false],
            to_image,
            edge: 0,
            cells: 8,
            quiet_zone_cells: 1.0,
        }
    }

    #[test]
    fn model_jacobian_matches_finite_differences() {
        let to_image = TagHomography::from_corners(&JACOBIAN_TAG).unwrap();
        let geometry = jacobian_geometry(&to_image);
        let model = EdgeModel {
            geometry: &geometry,
            profile_t: vec![7.0, 15.5, 30.0, 40.2],
            profile_depth: vec![7.4, 7.5, 7.6, 7.7],
            boundaries: geometry.inner_boundaries(&Vector2::new(1.0, 0.0)),
            quiet_width: vec![7.6, 7.5, 7.4, 7.3],
            outer: true,
        };
        let p = Params::from([0.3, -0.2, 40.0, 3.0, 180.0, -5.0, 1.7f64.ln(), 30.0, 4.0]);
        for (profile, tau, s) in [
            (0, -0.4, -1.0),
            (1, 0.1, -7.2),
            (2, 0.45, 2.5),
            (3, 0.0, -8.1),
            (0, -0.2, 6.9),
            (2, 0.3, 9.5),
        ] {
            let sample = Sample {
                profile,
                tau,
                s,
                value: 0.0,
            };
            let value = |p: &Params| {
                let inner = model.inner_fractions(p[6].exp());
                model.eval(p, &sample, inner[profile]).0
            };
            let inner = model.inner_fractions(p[6].exp());
            let (_, j) = model.eval(&p, &sample, inner[profile]);
            for k in 0..NP {
                let h = 1e-6;
                let (mut a, mut b) = (p, p);
                a[k] += h;
                b[k] -= h;
                let num = (value(&a) - value(&b)) / (2.0 * h);
                assert!(
                    (num - j[k]).abs() < 1e-5 * (1.0 + num.abs()),
                    "param {k}: {num} vs {}",
                    j[k]
                );
            }
        }
    }

    #[test]
    fn pixel_model_jacobian_matches_finite_differences() {
        let to_image = TagHomography::from_corners(&JACOBIAN_TAG).unwrap();
        let geometry = jacobian_geometry(&to_image);
        // Footprints along a pixel row (b = 0), nearly so (the narrow box's expansion), and
        // turned (the exact two-box form); samples on all three steps and at cell boundaries.
        let samples: Vec<PixelSample> = [
            (7.0, -1.0, 1.0, 0.0),
            (15.5, -7.2, 0.99, 0.05),
            (24.1, 0.3, 0.8, 0.6),
            (30.0, 2.5, 0.72, 0.69),
            (40.2, -8.1, 0.95, 0.31),
            (8.3, 6.9, 0.8, 0.6),
            (31.9, 9.5, 1.0, 0.0),
            (47.8, -7.6, 0.6, 0.8),
        ]
        .iter()
        .map(|&(t, s, wa, wb)| PixelSample {
            x: 0,
            y: 0,
            tau: t / 64.0 - 0.5,
            t,
            s,
            value: 0.0,
            depth: 7.5 + 0.01 * t,
            quiet: 7.6 - 0.01 * t,
            wa,
            wb,
            var_t: (wb * wb + wa * wa) / 12.0,
        })
        .collect();
        let model = PixelModel {
            samples,
            transitions: transitions(
                &geometry.inner_white,
                &geometry.inner_boundaries(&Vector2::new(1.0, 0.0)),
            ),
            outer: true,
            rows: Rows::new(),
            one_footprint: false,
            evaluated: AtomicUsize::new(0),
        };
        // The kernel evaluated directly and read from its table (`StepTable`).
        for (sigma, tabulate) in [(0.4f64, false), (1.7, false), (0.4, true), (1.7, true)] {
            let p = Params::from([0.3, -0.2, 40.0, 3.0, 180.0, -5.0, sigma.ln(), 30.0, 4.0]);
            for sample in &model.samples {
                let kernel = |q: &Params| PixelKernel::new(q[6].exp(), sample, tabulate);
                let (_, j) = model.eval(&p, &kernel(&p), sample);
                for k in 0..NP {
                    let h = 1e-6;
                    let (mut a, mut b) = (p, p);
                    a[k] += h;
                    b[k] -= h;
                    let value = |q: &Params| model.eval(q, &kernel(q), sample).0;
                    let num = (value(&a) - value(&b)) / (2.0 * h);
                    // As in `pixel_footprint`'s test: the approximate Φ's slope differs from φ
                    // by ~1e-5 of the step, here ~150 grey levels.
                    assert!(
                        (num - j[k]).abs() < 5e-3 + 1e-5 * num.abs(),
                        "σ {sigma} t {} s {} param {k}: {num} vs {}",
                        sample.t,
                        sample.s,
                        j[k]
                    );
                }
            }
        }
    }

    /// The blocked sums against a sample-by-sample rank-one update, for counts that fill no
    /// block, some blocks and some and a part.
    #[test]
    fn normal_equations_in_blocks_are_the_rank_one_sums() {
        for n in [0usize, 3, 8, 13, 40] {
            let rows: Vec<f64> = (0..n * STRIDE)
                .map(|i| ((i * 7919) % 1013) as f64 / 101.3 - 5.0)
                .collect();
            let blocked = lower_products(&rows);
            let mut direct = SMatrix::<f64, ROW, ROW>::zeros();
            for sample in rows.chunks_exact(STRIDE) {
                let v = SVector::<f64, ROW>::from_column_slice(&sample[..ROW]);
                direct += v * v.transpose();
            }
            for a in 0..ROW {
                for b in 0..=a {
                    let (x, y) = (blocked[a][b], direct[(a, b)]);
                    assert!(
                        (x - y).abs() <= 1e-12 * y.abs().max(1.0),
                        "n {n} ({a}, {b}): {x} vs {y}"
                    );
                }
            }
        }
    }

    #[test]
    fn lines_intersect_where_they_cross() {
        let a = Line {
            point: Point2::new(0.0, 1.0),
            direction: Vector2::new(1.0, 0.0),
        };
        let b = Line {
            point: Point2::new(3.0, -2.0),
            direction: Vector2::new(0.0, 1.0),
        };
        assert_eq!(a.intersect(&b), Some(Point2::new(3.0, 1.0)));
        assert_eq!(a.intersect(&a), None);
    }
}
