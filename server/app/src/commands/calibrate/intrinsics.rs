//! `digsight calibrate intrinsics`: one camera's intrinsics from images of a tag board.
//!
//! Two passes (as `server/network/tests/intrinsic_calibration.rs` proves on rendered views):
//! the first calibrates from AprilTag's own corners; the second re-fits every tag's corners with
//! `refine_corners` through the first pass's camera (straight edges need a camera model) and
//! calibrates again. The second pass is the result.
//!
//! Each pass fits every distortion model and chooses from the data (`--distortion auto`, the
//! default) or keeps the one named, warning when the data reject it
//! (`digsight_network::calibration::model_selection`). The report gives every candidate's fit,
//! the tests between them, and the field error the result's covariance implies over the image;
//! warnings go to standard error and into the file's `model_check`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use digsight_network::calibration::model_selection::SIGNIFICANCE;
use digsight_network::calibration::{
    Calibration, CalibrationError, CalibrationSettings, CalibrationView, DistortionModel,
    ModelSelection, RejectedView, ViewRejection, select_distortion_model,
};
use digsight_vision::image_io::load_gray;
use digsight_vision::{
    CameraModel, Detection, Detector, DetectorSettings, MarkerBoard, RefineSettings, TagFamily,
    refine_corners,
};
use image::GrayImage;
use indicatif::ProgressBar;
use rayon::prelude::*;

use super::{find_images, list_paths, progress_bar};
use crate::board_layout::BoardLayout;
use crate::calibration_files::intrinsics::check_camera_name;
use crate::calibration_files::{
    BoardRecord, CandidateRecord, FieldPointRecord, IntrinsicsFile, IntrinsicsSource,
    ModelCheckRecord, NestedTestRecord, ViewRecord, digsight_version, now_rfc3339,
};
use crate::cli::CalibrateIntrinsicsArgs;

/// Fewest images the board must be seen in: as many as a calibration needs views.
const MIN_IMAGES: usize = digsight_network::calibration::intrinsics::MIN_VIEWS;

/// One image and the board tags detected in it.
pub struct Captured {
    pub image: GrayImage,
    pub detections: Vec<Detection>,
}

/// Both passes' results.
pub struct TwoPass {
    pub first: ModelSelection,
    pub second: ModelSelection,
    /// The second pass's views (refined corners).
    pub views: Vec<CalibrationView>,
    /// Tags whose corners could not be refined and were left out of the second pass.
    pub refused: usize,
}

impl TwoPass {
    /// The result: the second pass's calibration with the chosen (or forced) model.
    pub fn calibration(&self) -> &Calibration {
        &self.second.result().calibration
    }
}

pub fn run(args: &CalibrateIntrinsicsArgs) -> anyhow::Result<()> {
    check_camera_name("--camera", &args.camera).map_err(|e| anyhow::anyhow!("{e}"))?;
    let settings = calibration_settings(args)?;
    let forced = args.distortion.forced();
    check_out_path(&args.out)?;
    let layout = BoardLayout::load(&args.board)?;
    let board = board_with_family(&layout, args.family)?;
    let images = find_images(&args.images)?;
    let captured = detect_all(&images, &board)?;
    let (width, height) = common_size(&images, &captured)?;
    check_board_seen(&images, &captured, &board)?;
    let refine_bar = progress_bar(images.len(), "refining");
    let result = calibrate_two_pass(
        width,
        height,
        &board,
        &captured,
        &settings,
        forced,
        &refine_bar,
    );
    refine_bar.finish_and_clear();
    let result = result.map_err(|e| explain_failure(e, &images))?;
    let file = intrinsics_file(args, &layout, &board, &images, &result);
    print_summary(&file, &result, &captured, &board);
    for w in &result.second.warnings {
        eprintln!("WARNING: {w}");
    }
    file.save(&args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

fn calibration_settings(args: &CalibrateIntrinsicsArgs) -> anyhow::Result<CalibrationSettings> {
    if let Some(s) = args.sigma_u
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--sigma-u {s}: expected a positive number of pixels");
    }
    Ok(CalibrationSettings {
        sigma_px: args.sigma_u,
        ..CalibrationSettings::default()
    })
}

/// Fails before the long work if the result could not be written anyway.
fn check_out_path(out: &Path) -> anyhow::Result<()> {
    if out.is_dir() {
        bail!("--out {}: is a folder, expected a file name", out.display());
    }
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !parent.is_dir() {
        bail!(
            "--out {}: the folder {} does not exist",
            out.display(),
            parent.display()
        );
    }
    Ok(())
}

/// The layout's board, or the same geometry with another family's codes.
fn board_with_family(
    layout: &BoardLayout,
    family: Option<TagFamily>,
) -> anyhow::Result<MarkerBoard> {
    let b = &layout.board;
    let Some(family) = family.filter(|f| *f != b.family) else {
        return Ok(b.clone());
    };
    if layout.last_id() >= family.code_count() {
        bail!(
            "--family {family}: the board {} uses ids {}..={}, beyond {family}'s {} codes",
            layout.path.display(),
            layout.first_id,
            layout.last_id(),
            family.code_count()
        );
    }
    let board = MarkerBoard::grid(family, b.rows, b.cols, b.tag_size, b.gap, layout.first_id);
    board
        .validate()
        .with_context(|| format!("--family {family} with {}", layout.path.display()))?;
    Ok(board)
}

/// Loads and detects every image, several at once (one detector per thread, as the C detector
/// is not shareable). The images are kept for the refinement pass.
fn detect_all(images: &[PathBuf], board: &MarkerBoard) -> anyhow::Result<Vec<Captured>> {
    let settings = DetectorSettings {
        families: vec![board.family],
        ..DetectorSettings::default()
    };
    // Checked once here so that the per-thread detectors below cannot fail on settings.
    Detector::new(settings.clone()).context("detector settings")?;
    let bar = progress_bar(images.len(), "detecting");
    let captured = images
        .par_iter()
        .map_init(
            || Detector::new(settings.clone()),
            |detector, path| {
                let detector = detector.as_mut().map_err(|e| anyhow::anyhow!("{e}"))?;
                let image = load_gray(path)?;
                let detections = detector
                    .detect(&image)
                    .with_context(|| format!("detecting tags in {}", path.display()))?;
                bar.inc(1);
                Ok(Captured { image, detections })
            },
        )
        .collect::<anyhow::Result<Vec<_>>>();
    bar.finish_and_clear();
    captured
}

/// All images must come from one camera mode: the calibration is of one image size.
fn common_size(images: &[PathBuf], captured: &[Captured]) -> anyhow::Result<(u32, u32)> {
    let Some(size) = captured.first().map(|c| c.image.dimensions()) else {
        bail!("no images to calibrate from");
    };
    for (path, c) in images.iter().zip(captured) {
        let other = c.image.dimensions();
        if other != size {
            bail!(
                "images of different sizes: {} is {}x{} but {} is {}x{}; calibrate one camera \
                 (and one resolution) at a time",
                images[0].display(),
                size.0,
                size.1,
                path.display(),
                other.0,
                other.1
            );
        }
    }
    Ok(size)
}

fn board_tags(board: &MarkerBoard, detections: &[Detection]) -> usize {
    CalibrationView::from_detections(board, detections).len() / 4
}

fn check_board_seen(
    images: &[PathBuf],
    captured: &[Captured],
    board: &MarkerBoard,
) -> anyhow::Result<()> {
    let unseen: Vec<PathBuf> = images
        .iter()
        .zip(captured)
        .filter(|(_, c)| board_tags(board, &c.detections) == 0)
        .map(|(p, _)| p.clone())
        .collect();
    let seen = images.len() - unseen.len();
    if seen < MIN_IMAGES {
        bail!(
            "the board ({}, {}x{} tags, ids {}..={}) was found in {seen} of {} images, at least \
             {MIN_IMAGES} are needed; none of its tags in: {}",
            board.family,
            board.rows,
            board.cols,
            board.ids.iter().min().copied().unwrap_or(0),
            board.ids.iter().max().copied().unwrap_or(0),
            images.len(),
            list_paths(&unseen)
        );
    }
    Ok(())
}

/// Re-fits the corners of every board tag in every image through `camera` (one step of the
/// progress bar per image); tags that cannot be refined are left out and counted.
pub fn refine_views(
    board: &MarkerBoard,
    camera: &CameraModel,
    captured: &[Captured],
    bar: &ProgressBar,
) -> (Vec<CalibrationView>, usize) {
    let settings = RefineSettings::default();
    let per_image: Vec<(CalibrationView, usize)> = captured
        .par_iter()
        .map(|c| {
            let mut refused = 0;
            let refined: Vec<Detection> = c
                .detections
                .iter()
                .filter(|d| d.family == board.family && board.corners_of(d.id).is_some())
                .filter_map(|d| match refine_corners(&c.image, camera, d, &settings) {
                    Ok(r) => Some(Detection {
                        corners: r.corners,
                        ..d.clone()
                    }),
                    Err(_) => {
                        refused += 1;
                        None
                    }
                })
                .collect();
            bar.inc(1);
            (CalibrationView::from_detections(board, &refined), refused)
        })
        .collect();
    let refused = per_image.iter().map(|(_, r)| r).sum();
    (per_image.into_iter().map(|(v, _)| v).collect(), refused)
}

/// Calibrates from AprilTag's corners, refines the corners through that camera, and calibrates
/// again from the refined ones; each pass chooses the distortion model (or keeps `forced`).
pub fn calibrate_two_pass(
    width: u32,
    height: u32,
    board: &MarkerBoard,
    captured: &[Captured],
    settings: &CalibrationSettings,
    forced: Option<DistortionModel>,
    bar: &ProgressBar,
) -> Result<TwoPass, CalibrationError> {
    let views: Vec<CalibrationView> = captured
        .iter()
        .map(|c| CalibrationView::from_detections(board, &c.detections))
        .collect();
    let first = select_distortion_model(width, height, &views, settings, forced)?;
    let (views, refused) = refine_views(board, &first.result().calibration.camera, captured, bar);
    let second = select_distortion_model(width, height, &views, settings, forced)?;
    Ok(TwoPass {
        first,
        second,
        views,
        refused,
    })
}

/// Why a view was left out, in words.
pub fn describe_rejection(reason: &ViewRejection) -> String {
    match reason {
        ViewRejection::TooFewCorners { got: 0, .. } => "board not found".into(),
        ViewRejection::TooFewCorners { got, needed } => {
            format!("{got} corners, at least {needed} needed")
        }
        ViewRejection::LengthMismatch { points, pixels } => {
            format!("{points} board points but {pixels} pixels")
        }
        ViewRejection::NotPlanar { z } => format!("a board point is off the plane (z = {z} m)"),
        ViewRejection::Collinear { ratio } => {
            format!("the tags seen lie nearly on a line (thickness ratio {ratio:.3})")
        }
        ViewRejection::Homography(e) => format!("no homography: {e}"),
        ViewRejection::Pose(e) => format!("no initial pose: {e}"),
        ViewRejection::HighRms { rms_px, limit_px } => {
            format!("RMS {rms_px:.2} px above the {limit_px} px limit")
        }
    }
}

fn rejection_of(rejected: &[RejectedView], view: usize) -> Option<String> {
    rejected
        .iter()
        .find(|r| r.view == view)
        .map(|r| describe_rejection(&r.reason))
}

fn explain_failure(e: CalibrationError, images: &[PathBuf]) -> anyhow::Error {
    match &e {
        CalibrationError::TooFewViews { rejected, .. } => {
            let reasons: Vec<String> = rejected
                .iter()
                .map(|r| {
                    format!(
                        "{}: {}",
                        images[r.view].display(),
                        describe_rejection(&r.reason)
                    )
                })
                .collect();
            anyhow::anyhow!("calibration failed: {e}; left out: {}", reasons.join("; "))
        }
        _ => anyhow::anyhow!("calibration failed: {e}"),
    }
}

fn intrinsics_file(
    args: &CalibrateIntrinsicsArgs,
    layout: &BoardLayout,
    board: &MarkerBoard,
    images: &[PathBuf],
    result: &TwoPass,
) -> IntrinsicsFile {
    let cal = result.calibration();
    let views = images
        .iter()
        .enumerate()
        .map(|(i, path)| {
            let rejected = rejection_of(&cal.rejected, i);
            ViewRecord {
                image: path.display().to_string(),
                used: rejected.is_none(),
                rms_px: cal.view_rms_px[i],
                rejected,
            }
        })
        .collect();
    // The solver's inverse is symmetric only to round-off; the file promises symmetry.
    let covariance = (cal.covariance + cal.covariance.transpose()) * 0.5;
    IntrinsicsFile {
        camera: args.camera.clone(),
        model: cal.camera,
        covariance: Some(covariance),
        sigma_px: Some(cal.sigma_px),
        rms_px: Some(cal.rms_px),
        views,
        board: Some(BoardRecord::from_board(board, layout.first_id)),
        model_check: Some(model_check(&result.second)),
        created: now_rfc3339(),
        digsight_version: digsight_version(),
        source: IntrinsicsSource::Digsight,
        path: None,
    }
}

/// The file's record of the model choice, the candidates, the tests and the field error.
fn model_check(s: &ModelSelection) -> ModelCheckRecord {
    let result = s.result();
    let field = &result.field;
    ModelCheckRecord {
        distortion_model: s.model().name().into(),
        chosen_by: if s.forced.is_some() { "forced" } else { "data" }.into(),
        selected: s.selected.name().into(),
        significance: SIGNIFICANCE,
        candidates: s
            .candidates
            .iter()
            .map(|c| CandidateRecord {
                model: c.model.name().into(),
                rms_px: c.calibration.rms_px,
                sigma_hat_px: c.sigma_hat_px,
                bic: c.bic,
                cells_chi2: c.structure.chi2,
                cells_dof: c.structure.dof,
                cells_p_value: c.structure.p_value,
                worst_cell_mean_px: c.structure.worst_cell_mean_px,
                lost_views: c.lost_views.clone(),
            })
            .collect(),
        tests: s
            .tests
            .iter()
            .map(|t| NestedTestRecord {
                simpler: t.simpler.name().into(),
                richer: t.richer.name().into(),
                chi2: t.chi2,
                dof: t.dof,
                p_value: t.p_value,
                max_difference_px: t.max_difference_px,
                simpler_sigma_px: t.simpler_sigma_there_px,
            })
            .collect(),
        field_error: field
            .points
            .iter()
            .chain(std::iter::once(&field.worst))
            .map(|p| FieldPointRecord {
                place: p.label.into(),
                u: p.pixel.x,
                v: p.pixel.y,
                sigma_major_px: p.sigma_major_px,
                sigma_minor_px: p.sigma_minor_px,
            })
            .collect(),
        warnings: s.warnings.iter().map(|w| w.to_string()).collect(),
    }
}

fn print_summary(
    file: &IntrinsicsFile,
    result: &TwoPass,
    captured: &[Captured],
    board: &MarkerBoard,
) {
    let (first, cal) = (&result.first.result().calibration, result.calibration());
    println!(
        "pass 1 (AprilTag corners): RMS {:.3} px over {} corners",
        first.rms_px, first.corners
    );
    println!(
        "pass 2 (refined corners; {} could not be refined): RMS {:.3} px over {} corners",
        plural(result.refused, "tag"),
        cal.rms_px,
        cal.corners
    );
    println!();
    let width = file
        .views
        .iter()
        .map(|v| v.image.len())
        .max()
        .unwrap_or(5)
        .max(5);
    println!(
        "{:<width$}  {:>4}  {:>7}  {:>4}  {:>6}  note",
        "image", "tags", "refined", "used", "RMS px"
    );
    for (i, v) in file.views.iter().enumerate() {
        let tags = board_tags(board, &captured[i].detections);
        let refined = result.views[i].len() / 4;
        let rms = v
            .rms_px
            .map(|r| format!("{r:.3}"))
            .unwrap_or_else(|| "-".into());
        println!(
            "{:<width$}  {tags:>4}  {refined:>7}  {:>4}  {rms:>6}  {}",
            v.image,
            if v.used { "yes" } else { "no" },
            v.rejected.as_deref().unwrap_or("")
        );
    }
    println!();
    print_parameters(file, cal);
    println!();
    print_model_selection(&result.second);
    println!();
    print_field_error(&result.second);
}

fn print_model_selection(s: &ModelSelection) {
    match s.forced {
        None => println!(
            "distortion model {}: chosen from the data (nested χ² tests at p < {SIGNIFICANCE}, \
             then BIC)",
            s.selected
        ),
        Some(f) => println!(
            "distortion model {f}: forced by --distortion (the data choose {})",
            s.selected
        ),
    }
    println!(
        "  {:<15} {:>8} {:>8} {:>11} {:>14} {:>9} {:>10}",
        "model", "RMS px", "σ̂ px", "BIC", "cells χ²/dof", "p", "worst px"
    );
    for c in &s.candidates {
        let st = &c.structure;
        let lost = if c.lost_views.is_empty() {
            String::new()
        } else {
            format!("  loses views {:?}", c.lost_views)
        };
        println!(
            "  {:<15} {:>8.4} {:>8.4} {:>11.1} {:>14} {:>9.1e} {:>10.4}{lost}",
            c.model.name(),
            c.calibration.rms_px,
            c.sigma_hat_px,
            c.bic,
            format!("{:.1}/{}", st.chi2, st.dof),
            st.p_value,
            st.worst_cell_mean_px
        );
    }
    for (m, e) in &s.failed {
        println!("  {:<15} failed: {e}", m.name());
    }
    for t in &s.tests {
        let verdict = if t.rejects_simpler() {
            format!("rejects {}", t.simpler)
        } else {
            "not significant".into()
        };
        println!("  {verdict}: {t}");
    }
    for w in &s.warnings {
        println!("WARNING: {w}");
    }
}

fn print_field_error(s: &ModelSelection) {
    let field = &s.result().field;
    println!(
        "field error (1σ of a ray, from the intrinsics' covariance; semi-axes of its pixel \
         ellipse):"
    );
    for p in field.points.iter().chain(std::iter::once(&field.worst)) {
        println!(
            "  {:<20} ({:>6.1}, {:>5.1})  {:.3} × {:.3} px",
            p.label, p.pixel.x, p.pixel.y, p.sigma_major_px, p.sigma_minor_px
        );
    }
}

fn plural(n: usize, what: &str) -> String {
    if n == 1 {
        format!("1 {what}")
    } else {
        format!("{n} {what}s")
    }
}

fn print_parameters(file: &IntrinsicsFile, cal: &Calibration) {
    println!(
        "camera {}: {}x{}",
        file.camera, file.model.width, file.model.height
    );
    let sd = cal.std_dev();
    for (k, (name, value)) in Calibration::param_names()
        .iter()
        .zip(cal.camera.params())
        .enumerate()
    {
        let unit = if k < 4 { " px" } else { "" };
        if cal.free[k] {
            println!("  {name:<3} {value:>14.6} ± {:.6}{unit} (1σ)", sd[k]);
        } else {
            println!("  {name:<3} {value:>14.6} (fixed)");
        }
    }
    println!(
        "RMS {:.3} px over {} corners in {} of {} images; σ {:.3} px ({})",
        cal.rms_px,
        cal.corners,
        file.views_used(),
        file.views.len(),
        cal.sigma_px,
        if cal.sigma_estimated {
            "estimated from the residuals"
        } else {
            "given by --sigma-u"
        }
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_rejections_read_as_words() {
        let r = ViewRejection::TooFewCorners { got: 0, needed: 16 };
        assert_eq!(describe_rejection(&r), "board not found");
        let r = ViewRejection::HighRms {
            rms_px: 1.234,
            limit_px: 1.0,
        };
        assert_eq!(describe_rejection(&r), "RMS 1.23 px above the 1 px limit");
    }
}
