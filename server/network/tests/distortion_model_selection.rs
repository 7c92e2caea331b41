//! The distortion model chosen from the data (issue 15, item 6): rendered, really detected views
//! of the calibration board through a lens with tangential distortion (p1 4e-4, p2 −3e-4) and
//! through the same lens without it. Two passes, as `digsight calibrate intrinsics` does: the
//! model is selected on AprilTag's corners, the corners are refined through that camera, and the
//! model is selected again on the refined corners.

#[path = "common/board_views.rs"]
mod board_views;

use board_views::{
    capture_with, clean_analytic, clean_supersampled, detected_views, radial_lens, refined_views,
    tangential_lens,
};
use digsight_network::calibration::field_error::field_grid;
use digsight_network::calibration::{
    CalibrationSettings, CalibrationView, CandidateFit, DistortionModel, ModelSelection,
    ModelWarning, field_difference, max_field_difference, ray_covariance, select_distortion_model,
};
use digsight_vision::CameraModel;
use digsight_vision::render::{Rendered, Scene};

/// Both passes; the second pass's selection and the views it was made on.
fn two_pass(
    truth: &CameraModel,
    render: RenderFn,
    forced: Option<DistortionModel>,
) -> (ModelSelection, Vec<CalibrationView>) {
    let captured = capture_with(|scene, seed| render(truth, scene, seed));
    let settings = CalibrationSettings::default();
    let first = select_distortion_model(1280, 960, &detected_views(&captured), &settings, forced)
        .expect("pass 1 calibrates");
    report("pass 1 (AprilTag corners)", &first, truth);
    let (views, refused) = refined_views(&first.result().calibration.camera, &captured);
    println!("{refused} tags could not be refined");
    let second =
        select_distortion_model(1280, 960, &views, &settings, forced).expect("pass 2 calibrates");
    report("pass 2 (refined corners)", &second, truth);
    (second, views)
}

fn report(title: &str, s: &ModelSelection, truth: &CameraModel) {
    println!(
        "--- {title}: selected {}, forced {:?}",
        s.selected, s.forced
    );
    println!(
        "| model | RMS px | σ̂ px | BIC | structure χ²/dof (p) | worst cell px | field 1σ edge/corner px | vs truth max px |"
    );
    for c in &s.candidates {
        let (d, at) = max_field_difference(&c.calibration.camera, truth).unwrap();
        println!(
            "| {} | {:.4} | {:.4} | {:.1} | {:.1}/{} ({:.1e}) | {:.4} | {:.3}/{:.3} | {:.3} at ({:.0}, {:.0}) |",
            c.model,
            c.calibration.rms_px,
            c.sigma_hat_px,
            c.bic,
            c.structure.chi2,
            c.structure.dof,
            c.structure.p_value,
            c.structure.worst_cell_mean_px,
            c.field.edge_sigma_px(),
            c.field.corner_sigma_px(),
            d,
            at.x,
            at.y
        );
    }
    for t in &s.tests {
        println!("  {t}");
    }
    for c in &s.candidates {
        let (e, t, sd) = (
            c.calibration.camera.params(),
            truth.params(),
            c.calibration.std_dev(),
        );
        let mut line = format!("  {}:", c.model);
        for (k, name) in ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]
            .iter()
            .enumerate()
        {
            if sd[k] > 0.0 {
                line += &format!(" {name} {:.6} ({:+.2}σ)", e[k], (e[k] - t[k]) / sd[k]);
            }
        }
        println!(
            "{line}; worst field error vs truth {:.1}σ",
            worst_sigmas(c, truth)
        );
    }
    for w in &s.warnings {
        println!("  WARNING: {w}");
    }
}

/// The largest Mahalanobis length `√(dᵀ Σ⁻¹ d)` over the image of the fit's field difference
/// from the truth, against the ray covariance the fit states there.
fn worst_sigmas(c: &CandidateFit, truth: &CameraModel) -> f64 {
    let cam = &c.calibration.camera;
    field_grid(1280, 960)
        .iter()
        .map(|p| {
            let d = field_difference(cam, truth, p).unwrap();
            let cov = ray_covariance(cam, &c.calibration.covariance, p).unwrap();
            (d.transpose() * cov.try_inverse().unwrap() * d)[0].sqrt()
        })
        .fold(0.0, f64::max)
}

/// A renderer of a scene through a camera, with a seed.
type RenderFn = fn(&CameraModel, &Scene, u64) -> Rendered;

const RENDERERS: [(&str, RenderFn); 2] = [
    ("supersampling renderer", clean_supersampled),
    ("analytic renderer", clean_analytic),
];

/// What every accepted result must show against the true lens: rays within `max_px` of the
/// truth over the whole image, inside 3σ of the stated field error, and the principal point
/// within 3σ.
fn assert_close_to_truth(c: &CandidateFit, truth: &CameraModel, max_px: f64) {
    let (d, at) = max_field_difference(&c.calibration.camera, truth).unwrap();
    assert!(d < max_px, "{}: {d:.3} px from the truth at {at}", c.model);
    let worst = worst_sigmas(c, truth);
    assert!(worst < 3.0, "{}: {worst:.2}σ from the truth", c.model);
    let (e, t, sd) = (
        c.calibration.camera.params(),
        truth.params(),
        c.calibration.std_dev(),
    );
    for (k, name) in [(2, "cx"), (3, "cy")] {
        let z = (e[k] - t[k]) / sd[k];
        assert!(z.abs() < 3.0, "{}: {name} {z:+.2}σ", c.model);
    }
}

#[test]
fn a_tangential_lens_gets_the_tangential_terms_and_a_forced_k1_k2_is_warned_of() {
    use DistortionModel::*;
    let truth = tangential_lens();
    for (name, render) in RENDERERS {
        println!("===== {name}");
        let (s, views) = two_pass(&truth, render, None);
        assert_eq!(s.selected, K1K2P1P2, "{name}");
        assert!(s.warnings.is_empty(), "{name}: {:?}", s.warnings);
        assert_close_to_truth(s.result(), &truth, 0.3);
        // k1,k2 alone fits almost as well by RMS yet is pixels wrong at the edges.
        let k1k2 = s.candidate(K1K2).unwrap();
        let (d, _) = max_field_difference(&k1k2.calibration.camera, &truth).unwrap();
        assert!(d > 2.0, "{name}: k1,k2 only {d:.2} px from the truth");
        let t = s.test(K1K2, K1K2P1P2).unwrap();
        assert!(t.p_value < 1e-20, "{name}: {t:?}");
        assert!(
            t.max_difference_px > 10.0 * t.simpler_sigma_there_px,
            "{t:?}"
        );
        assert!(
            k1k2.structure.is_structured(),
            "{name}: {:?}",
            k1k2.structure
        );

        // Forced to k1,k2, the result is k1,k2, with the evidence against it.
        let forced = select_distortion_model(
            1280,
            960,
            &views,
            &CalibrationSettings::default(),
            Some(K1K2),
        )
        .unwrap();
        assert_eq!(forced.model(), K1K2);
        assert_eq!(forced.selected, K1K2P1P2);
        let messages: Vec<String> = forced.warnings.iter().map(|w| w.to_string()).collect();
        println!("forced k1,k2: {messages:#?}");
        assert!(
            matches!(
                &forced.warnings[0],
                ModelWarning::ForcedModelRejected {
                    forced: K1K2,
                    selected: K1K2P1P2,
                    ..
                }
            ),
            "{messages:?}"
        );
        assert!(messages[0].contains("reject the forced distortion model k1,k2"));
        assert!(
            forced.warnings.iter().any(|w| matches!(
                w,
                ModelWarning::StructuredResiduals {
                    model: K1K2,
                    remedy: Some(K1K2P1P2),
                    ..
                }
            )),
            "{messages:?}"
        );
    }
}

#[test]
fn a_radial_lens_keeps_k1_k2_and_a_forced_richer_model_is_not_warned_of() {
    use DistortionModel::*;
    let truth = radial_lens();
    for (name, render) in RENDERERS {
        println!("===== {name}");
        let (s, views) = two_pass(&truth, render, None);
        assert_eq!(s.selected, K1K2, "{name}");
        assert!(s.warnings.is_empty(), "{name}: {:?}", s.warnings);
        assert!(!s.result().structure.is_structured());
        assert!(
            s.tests.iter().all(|t| !t.rejects_simpler()),
            "{:?}",
            s.tests
        );
        assert_close_to_truth(s.result(), &truth, 0.3);
        let forced = select_distortion_model(
            1280,
            960,
            &views,
            &CalibrationSettings::default(),
            Some(All5),
        )
        .unwrap();
        assert_eq!(forced.model(), All5);
        assert!(forced.warnings.is_empty(), "{:?}", forced.warnings);
    }
}
