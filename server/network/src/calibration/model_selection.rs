//! Which distortion terms the data call for, and whether the residuals say the model is wrong.
//!
//! A lens is fitted with each of the nested Brown–Conrady models the camera supports —
//! `k1,k2` ⊂ `k1,k2,k3`, `k1,k2,p1,p2` ⊂ `k1,k2,p1,p2,k3` — on the same views (the richest model
//! that converges decides which views are used; a simpler one that loses more views to the RMS
//! limit is rejected by that alone). Then:
//!
//! - **Nested tests.** A richer model B with q more terms than a model A it contains lowers the
//!   sum of squared residuals from `S_A` to `S_B`. Under A (the extra terms zero) and Gaussian
//!   corner noise, `χ² = (S_A − S_B) / σ̂_B²` with `σ̂_B² = S_B / (m − n_B)` follows χ²(q) (the
//!   F-test's `q·F`; with thousands of residuals the two are the same). A is rejected when the
//!   p-value is below the significance ([`SIGNIFICANCE`], 10⁻³). Selection is forward: start at
//!   `k1,k2`; of the models that contain the current one and reject it, take the one with the
//!   lowest BIC (`m ln(S/m) + n ln m`); repeat until none rejects it.
//! - **Residual structure.** The residuals `predicted − detected` are binned by where they were
//!   detected on a grid of [`CELL_PX`] cells. With no model error each cell's mean residual has
//!   covariance `σ̂²/n_c I`, so `Σ_c n_c ‖mean_c‖² / σ̂²` follows χ²(2·cells) (a little less: the
//!   fit itself absorbs some). A p-value below the significance says the chosen model leaves a
//!   pattern across the image that none of the candidates removed.
//! - **Materiality.** For every model the data reject, how far apart it and the model that
//!   rejected it put the same ray ([`max_field_difference`]), against the field error the
//!   rejected model's own covariance states: a 2.7 px difference stated as 0.1 px is an
//!   instrument claiming 27× the accuracy it has.
//!
//! A model forced by the caller is the result, but when the data reject it the selection
//! carries a [`ModelWarning`] naming the evidence.

use digsight_vision::CameraError;
use nalgebra::Point2;

use super::field_error::{FieldErrorReport, field_error, max_field_difference};
use super::intrinsics::{Calibration, CalibrationSettings, calibrate, view_residuals};
use super::{CalibrationError, CalibrationView};
use crate::chi_square::chi_square_sf;

/// Significance of the nested-model test and of the residual-structure test.
pub const SIGNIFICANCE: f64 = 1e-3;

/// Edge (px) of the image cells the residual-structure test bins the residuals into.
pub const CELL_PX: f64 = 160.0;

/// Fewest corners a cell needs to enter the residual-structure test.
pub const MIN_CELL_CORNERS: usize = 8;

/// The nested distortion models of [`digsight_vision::Distortion`] a calibration can fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DistortionModel {
    /// Radial k1, k2 (the default of most calibrations).
    K1K2,
    /// Radial k1, k2, k3.
    K1K2K3,
    /// Radial k1, k2 and tangential p1, p2.
    K1K2P1P2,
    /// All five of OpenCV's terms.
    All5,
}

impl DistortionModel {
    /// Simplest first.
    pub const ALL: [DistortionModel; 4] = [
        DistortionModel::K1K2,
        DistortionModel::K1K2K3,
        DistortionModel::K1K2P1P2,
        DistortionModel::All5,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DistortionModel::K1K2 => "k1,k2",
            DistortionModel::K1K2K3 => "k1,k2,k3",
            DistortionModel::K1K2P1P2 => "k1,k2,p1,p2",
            DistortionModel::All5 => "k1,k2,p1,p2,k3",
        }
    }

    /// [`CalibrationSettings::free_distortion`]: which of `[k1, k2, p1, p2, k3]` are free.
    pub fn free(self) -> [bool; 5] {
        match self {
            DistortionModel::K1K2 => [true, true, false, false, false],
            DistortionModel::K1K2K3 => [true, true, false, false, true],
            DistortionModel::K1K2P1P2 => [true, true, true, true, false],
            DistortionModel::All5 => [true; 5],
        }
    }

    /// Number of free distortion terms.
    pub fn terms(self) -> usize {
        self.free().iter().filter(|f| **f).count()
    }

    /// Whether `self` is `other` with some terms held at zero (and is not `other`).
    pub fn is_nested_in(self, other: DistortionModel) -> bool {
        let (a, b) = (self.free(), other.free());
        self != other && a.iter().zip(&b).all(|(x, y)| !x || *y)
    }
}

impl std::fmt::Display for DistortionModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How the calibration's residuals are spread over the image.
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualStructure {
    /// `Σ_c n_c ‖mean_c‖² / σ̂²` over the cells with at least [`MIN_CELL_CORNERS`] corners.
    pub chi2: f64,
    /// 2 × the cells tested.
    pub dof: usize,
    /// P(χ²(dof) ≥ chi2).
    pub p_value: f64,
    /// The largest cell mean residual, px, and its cell's centre.
    pub worst_cell_mean_px: f64,
    pub worst_cell: Point2<f64>,
    /// Corners in that cell.
    pub worst_cell_corners: usize,
}

impl ResidualStructure {
    /// Whether the pattern is beyond what noise gives at [`SIGNIFICANCE`].
    pub fn is_structured(&self) -> bool {
        self.p_value < SIGNIFICANCE
    }
}

/// One candidate model's fit.
#[derive(Debug, Clone)]
pub struct CandidateFit {
    pub model: DistortionModel,
    pub calibration: Calibration,
    /// Σ‖r‖² over the used corners, px².
    pub sum_squares: f64,
    /// m: residuals (2 per corner).
    pub residuals: usize,
    /// n: free intrinsics + 6 per used view.
    pub parameters: usize,
    /// σ̂ = √(S / (m − n)), px: the noise this fit implies, whatever σ the covariance uses.
    pub sigma_hat_px: f64,
    /// `m ln(S/m) + n ln m`.
    pub bic: f64,
    pub structure: ResidualStructure,
    /// The 1σ field error its covariance states.
    pub field: FieldErrorReport,
    /// Views the richest model used that this one rejected (for RMS); non-empty disqualifies it.
    pub lost_views: Vec<usize>,
}

/// A nested-model test: does `richer` fit significantly better than `simpler`?
#[derive(Debug, Clone, PartialEq)]
pub struct NestedTest {
    pub simpler: DistortionModel,
    pub richer: DistortionModel,
    /// `(S_simpler − S_richer) / σ̂_richer²`.
    pub chi2: f64,
    /// q: the extra terms.
    pub dof: usize,
    /// P(χ²(q) ≥ chi2).
    pub p_value: f64,
    /// How far apart the two fits put the same ray, at most over the image (px), and where.
    pub max_difference_px: f64,
    pub max_difference_at: Point2<f64>,
    /// The simpler fit's own 1σ field error at that place, px.
    pub simpler_sigma_there_px: f64,
}

impl std::fmt::Display for NestedTest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} → {}: χ² {:.1} on {} more terms (p {:.1e}); the fits put the same ray up to {:.3} \
             px apart (at pixel ({:.0}, {:.0})), where {} states a 1σ field error of {:.3} px \
             ({:.1}σ)",
            self.simpler,
            self.richer,
            self.chi2,
            self.dof,
            self.p_value,
            self.max_difference_px,
            self.max_difference_at.x,
            self.max_difference_at.y,
            self.simpler,
            self.simpler_sigma_there_px,
            self.max_difference_px / self.simpler_sigma_there_px.max(f64::MIN_POSITIVE),
        )
    }
}

impl NestedTest {
    /// Whether the data reject `simpler` in favour of `richer` at [`SIGNIFICANCE`].
    pub fn rejects_simpler(&self) -> bool {
        self.p_value < SIGNIFICANCE
    }
}

/// What the selection found wrong with the result.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelWarning {
    /// The caller forced `forced`; the data reject it in favour of `by`.
    ForcedModelRejected {
        forced: DistortionModel,
        selected: DistortionModel,
        test: NestedTest,
    },
    /// The caller forced `forced`, which loses views the richest model keeps.
    ForcedModelLosesViews {
        forced: DistortionModel,
        views: Vec<usize>,
    },
    /// The result's residuals are structured across the image; `remedy` is a candidate whose
    /// residuals are not (None: no candidate describes this lens).
    StructuredResiduals {
        model: DistortionModel,
        structure: ResidualStructure,
        remedy: Option<DistortionModel>,
    },
}

impl std::fmt::Display for ModelWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ModelWarning::ForcedModelRejected {
                forced,
                selected,
                test,
            } => write!(
                f,
                "the data reject the forced distortion model {forced} (p < {SIGNIFICANCE}): \
                 {test}; the data choose {selected}"
            ),
            ModelWarning::ForcedModelLosesViews { forced, views } => write!(
                f,
                "the forced distortion model {forced} leaves {} view(s) above the RMS limit \
                 that a richer model fits (views {views:?})",
                views.len()
            ),
            ModelWarning::StructuredResiduals {
                model,
                structure: s,
                remedy,
            } => write!(
                f,
                "the residuals of {model} are structured across the image: cell means give χ² \
                 {:.1} on {} dof (p {:.1e} < {SIGNIFICANCE}); the worst cell, around pixel \
                 ({:.0}, {:.0}), is off by {:.3} px on average over {} corners; {}",
                s.chi2,
                s.dof,
                s.p_value,
                s.worst_cell.x,
                s.worst_cell.y,
                s.worst_cell_mean_px,
                s.worst_cell_corners,
                match remedy {
                    Some(m) => format!("{m} leaves no such pattern"),
                    None => "no candidate distortion model describes this lens".into(),
                }
            ),
        }
    }
}

/// Every candidate's fit, the tests between them, the choice and its warnings.
#[derive(Debug, Clone)]
pub struct ModelSelection {
    /// The candidates that converged, simplest first.
    pub candidates: Vec<CandidateFit>,
    /// The candidates that did not, and why.
    pub failed: Vec<(DistortionModel, CalibrationError)>,
    /// Every nested pair among the candidates.
    pub tests: Vec<NestedTest>,
    /// What the data choose.
    pub selected: DistortionModel,
    /// What the caller forced, if anything.
    pub forced: Option<DistortionModel>,
    pub warnings: Vec<ModelWarning>,
}

impl ModelSelection {
    /// The model of the result: the forced one, else the selected one.
    pub fn model(&self) -> DistortionModel {
        self.forced.unwrap_or(self.selected)
    }

    /// The result's fit.
    pub fn result(&self) -> &CandidateFit {
        self.candidate(self.model())
            .expect("the result is among the candidates")
    }

    pub fn candidate(&self, model: DistortionModel) -> Option<&CandidateFit> {
        self.candidates.iter().find(|c| c.model == model)
    }

    pub fn test(&self, simpler: DistortionModel, richer: DistortionModel) -> Option<&NestedTest> {
        self.tests
            .iter()
            .find(|t| t.simpler == simpler && t.richer == richer)
    }
}

/// Fits every [`DistortionModel`], chooses one from the data (or keeps `forced`) and says what
/// is wrong with the result. `settings.free_distortion` is ignored. Fails when the forced model
/// (or, with none forced, every model) fails.
pub fn select_distortion_model(
    width: u32,
    height: u32,
    views: &[CalibrationView],
    settings: &CalibrationSettings,
    forced: Option<DistortionModel>,
) -> Result<ModelSelection, CalibrationError> {
    let mut fits: Vec<(DistortionModel, Calibration)> = Vec::new();
    let mut failed = Vec::new();
    for model in DistortionModel::ALL.into_iter().rev() {
        let s = CalibrationSettings {
            free_distortion: model.free(),
            ..settings.clone()
        };
        match calibrate(width, height, views, &s) {
            Ok(c) => fits.push((model, c)),
            Err(e) => failed.push((model, e)),
        }
    }
    fits.reverse();
    failed.reverse();
    if let Some(f) = forced
        && let Some((_, e)) = failed.iter().find(|(m, _)| *m == f)
    {
        return Err(e.clone());
    }
    // The richest converged model decides the views.
    let Some((_, richest)) = fits.last() else {
        return Err(failed.swap_remove(0).1);
    };
    let used_by = |c: &Calibration| -> Vec<usize> {
        (0..c.poses.len())
            .filter(|&i| c.poses[i].is_some())
            .collect()
    };
    let reference = used_by(richest);
    let candidates = fits
        .into_iter()
        .map(|(model, cal)| candidate(model, cal, views, &reference, width, height))
        .collect::<Result<Vec<_>, _>>()?;
    let mut tests = Vec::new();
    for a in &candidates {
        for b in &candidates {
            if a.model.is_nested_in(b.model) && a.lost_views.is_empty() && b.lost_views.is_empty() {
                tests.push(nested_test(a, b)?);
            }
        }
    }
    let selected = forward_select(&candidates, &tests);
    let mut warnings = Vec::new();
    if let Some(f) = forced
        && f != selected
    {
        let lost = &candidates
            .iter()
            .find(|c| c.model == f)
            .expect("a forced model that converged is a candidate")
            .lost_views;
        if !lost.is_empty() {
            warnings.push(ModelWarning::ForcedModelLosesViews {
                forced: f,
                views: lost.clone(),
            });
        } else if let Some(t) = tests
            .iter()
            .filter(|t| t.simpler == f && t.rejects_simpler())
            .min_by(|x, y| x.p_value.total_cmp(&y.p_value))
        {
            warnings.push(ModelWarning::ForcedModelRejected {
                forced: f,
                selected,
                test: t.clone(),
            });
        }
    }
    let model = forced.unwrap_or(selected);
    let result = candidates
        .iter()
        .find(|c| c.model == model)
        .expect("the result is a candidate");
    if result.structure.is_structured() {
        let remedy = candidates
            .iter()
            .find(|c| c.model == selected && !c.structure.is_structured())
            .map(|c| c.model);
        warnings.push(ModelWarning::StructuredResiduals {
            model,
            structure: result.structure.clone(),
            remedy,
        });
    }
    Ok(ModelSelection {
        candidates,
        failed,
        tests,
        selected,
        forced,
        warnings,
    })
}

/// Forward selection from the simplest usable candidate: move to the lowest-BIC model among
/// those containing the current one that reject it, until none does.
fn forward_select(candidates: &[CandidateFit], tests: &[NestedTest]) -> DistortionModel {
    let usable: Vec<&CandidateFit> = candidates
        .iter()
        .filter(|c| c.lost_views.is_empty())
        .collect();
    let bic = |m: DistortionModel| {
        usable
            .iter()
            .find(|c| c.model == m)
            .map_or(f64::INFINITY, |c| c.bic)
    };
    let mut current = usable.first().map_or(DistortionModel::All5, |c| c.model);
    loop {
        let next = tests
            .iter()
            .filter(|t| t.simpler == current && t.rejects_simpler())
            .map(|t| t.richer)
            .min_by(|a, b| bic(*a).total_cmp(&bic(*b)));
        match next {
            Some(m) => current = m,
            None => return current,
        }
    }
}

fn candidate(
    model: DistortionModel,
    calibration: Calibration,
    views: &[CalibrationView],
    reference: &[usize],
    width: u32,
    height: u32,
) -> Result<CandidateFit, CalibrationError> {
    let lost_views: Vec<usize> = reference
        .iter()
        .copied()
        .filter(|&i| calibration.poses[i].is_none())
        .collect();
    let sum_squares = calibration.rms_px.powi(2) * calibration.corners as f64;
    let residuals = 2 * calibration.corners;
    let used = calibration.poses.iter().flatten().count();
    let parameters = calibration.free.iter().filter(|f| **f).count() + 6 * used;
    let m = residuals as f64;
    let sigma_hat_px = (sum_squares / (residuals - parameters) as f64).sqrt();
    let bic = m * (sum_squares / m).max(f64::MIN_POSITIVE).ln() + parameters as f64 * m.ln();
    let structure = residual_structure(&calibration, views, sigma_hat_px, width, height)?;
    let field = field_error(&calibration.camera, &calibration.covariance).map_err(degenerate)?;
    Ok(CandidateFit {
        model,
        calibration,
        sum_squares,
        residuals,
        parameters,
        sigma_hat_px,
        bic,
        structure,
        field,
        lost_views,
    })
}

fn degenerate(e: CameraError) -> CalibrationError {
    CalibrationError::Degenerate(e.to_string())
}

fn nested_test(a: &CandidateFit, b: &CandidateFit) -> Result<NestedTest, CalibrationError> {
    let dof = b.model.terms() - a.model.terms();
    let chi2 = ((a.sum_squares - b.sum_squares) / b.sigma_hat_px.powi(2)).max(0.0);
    let p_value = chi_square_sf(dof as f64, chi2);
    let (ca, cb) = (&a.calibration.camera, &b.calibration.camera);
    let (max_difference_px, max_difference_at) =
        max_field_difference(ca, cb).map_err(degenerate)?;
    let sigma =
        super::field_error::ray_covariance(ca, &a.calibration.covariance, &max_difference_at)
            .map_err(degenerate)?
            .symmetric_eigenvalues()
            .max()
            .max(0.0)
            .sqrt();
    Ok(NestedTest {
        simpler: a.model,
        richer: b.model,
        chi2,
        dof,
        p_value,
        max_difference_px,
        max_difference_at,
        simpler_sigma_there_px: sigma,
    })
}

/// Bins the used views' residuals by detected pixel into [`CELL_PX`] cells and tests their means
/// against noise of σ̂ per coordinate.
pub fn residual_structure(
    calibration: &Calibration,
    views: &[CalibrationView],
    sigma_px: f64,
    width: u32,
    height: u32,
) -> Result<ResidualStructure, CalibrationError> {
    let cols = (width as f64 / CELL_PX).ceil().max(1.0) as usize;
    let rows = (height as f64 / CELL_PX).ceil().max(1.0) as usize;
    let mut sum = vec![(0.0f64, 0.0f64, 0usize); cols * rows];
    for (view, pose) in views.iter().zip(&calibration.poses) {
        let Some(pose) = pose else { continue };
        let r = view_residuals(&calibration.camera, pose, view)?.residuals;
        for (k, px) in view.pixels.iter().enumerate() {
            let c = ((px.x + 0.5) / CELL_PX)
                .floor()
                .clamp(0.0, (cols - 1) as f64) as usize;
            let w = ((px.y + 0.5) / CELL_PX)
                .floor()
                .clamp(0.0, (rows - 1) as f64) as usize;
            let cell = &mut sum[w * cols + c];
            cell.0 += r[2 * k];
            cell.1 += r[2 * k + 1];
            cell.2 += 1;
        }
    }
    let mut chi2 = 0.0;
    let mut dof = 0;
    let mut worst = (0.0, Point2::new(0.0, 0.0), 0);
    for (i, &(su, sv, n)) in sum.iter().enumerate() {
        if n < MIN_CELL_CORNERS {
            continue;
        }
        let (mu, mv) = (su / n as f64, sv / n as f64);
        chi2 += n as f64 * (mu * mu + mv * mv) / (sigma_px * sigma_px);
        dof += 2;
        let mean = (mu * mu + mv * mv).sqrt();
        if mean > worst.0 {
            let (c, w) = (i % cols, i / cols);
            let centre = Point2::new(
                ((c as f64 + 0.5) * CELL_PX - 0.5).min(width as f64 - 1.0),
                ((w as f64 + 0.5) * CELL_PX - 0.5).min(height as f64 - 1.0),
            );
            worst = (mean, centre, n);
        }
    }
    let p_value = if dof == 0 {
        1.0
    } else {
        chi_square_sf(dof as f64, chi2)
    };
    Ok(ResidualStructure {
        chi2,
        dof,
        p_value,
        worst_cell_mean_px: worst.0,
        worst_cell: worst.1,
        worst_cell_corners: worst.2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_models_nest_as_documented() {
        use DistortionModel::*;
        assert!(K1K2.is_nested_in(K1K2P1P2));
        assert!(K1K2.is_nested_in(K1K2K3));
        assert!(K1K2.is_nested_in(All5));
        assert!(K1K2K3.is_nested_in(All5));
        assert!(K1K2P1P2.is_nested_in(All5));
        assert!(!K1K2K3.is_nested_in(K1K2P1P2));
        assert!(!K1K2P1P2.is_nested_in(K1K2K3));
        assert!(!All5.is_nested_in(All5));
        assert_eq!(All5.terms() - K1K2.terms(), 3);
    }
}
