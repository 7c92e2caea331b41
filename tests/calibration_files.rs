//! The calibration file API as its readers will use it: one model written and imported through
//! every format digsight reads, told apart by content alone, giving the same camera.

#[allow(dead_code)]
#[path = "../server/app/src/frames.rs"]
mod frames;

// Has its own `allow(dead_code)`; its unit tests come along and run here too.
#[path = "../server/app/src/calibration_files.rs"]
mod calibration_files;

use std::path::Path;

use calibration_files::{
    IntrinsicsFile, IntrinsicsSource, digsight_version, load_intrinsics, now_rfc3339,
};
use digsight_vision::{CameraModel, Distortion};
use nalgebra::SMatrix;

fn camera() -> CameraModel {
    CameraModel::pinhole(1920, 1080, 1402.25, 1401.5, 959.5, 539.5).with_distortion(Distortion {
        k1: -0.125,
        k2: 0.0625,
        p1: 0.0005,
        p2: -0.00025,
        k3: 0.0,
    })
}

fn kalibr(m: &CameraModel) -> String {
    let (i, d) = (&m.intrinsics, &m.distortion);
    format!(
        "cam0:\n  cam_overlaps: []\n  camera_model: pinhole\n  distortion_coeffs: [{}, {}, {}, {}]\n  \
         distortion_model: radtan\n  intrinsics: [{}, {}, {}, {}]\n  resolution: [{}, {}]\n  \
         rostopic: /cab/image_raw\n",
        d.k1, d.k2, d.p1, d.p2, i.fx, i.fy, i.cx, i.cy, m.width, m.height
    )
}

fn opencv(m: &CameraModel) -> String {
    let (i, d) = (&m.intrinsics, &m.distortion);
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   \
         cols: 3\n   dt: d\n   data: [ {:e}, 0., {:e}, 0., {:e}, {:e}, 0., 0., 1. ]\n\
         distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   \
         data: [ {:e}, {:e}, {:e}, {:e}, 0. ]\n",
        m.width, m.height, i.fx, i.cx, i.fy, i.cy, d.k1, d.k2, d.p1, d.p2
    )
}

fn ros(m: &CameraModel) -> String {
    let (i, d) = (&m.intrinsics, &m.distortion);
    format!(
        "image_width: {}\nimage_height: {}\ncamera_name: cab\ncamera_matrix:\n  rows: 3\n  cols: 3\n  \
         data: [{}, 0, {}, 0, {}, {}, 0, 0, 1]\ndistortion_model: plumb_bob\n\
         distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{}, {}, {}, {}, 0]\n",
        m.width, m.height, i.fx, i.cx, i.fy, i.cy, d.k1, d.k2, d.p1, d.p2
    )
}

fn digsight_json(path: &Path, m: &CameraModel) {
    IntrinsicsFile {
        camera: "cab".into(),
        model: *m,
        covariance: Some(SMatrix::<f64, 9, 9>::from_diagonal_element(1e-4)),
        sigma_px: Some(0.2),
        rms_px: Some(0.19),
        views: Vec::new(),
        board: None,
        model_check: None,
        created: now_rfc3339(),
        digsight_version: digsight_version(),
        source: IntrinsicsSource::Digsight,
        path: None,
    }
    .save(path)
    .unwrap();
}

#[test]
fn every_format_gives_the_same_camera() {
    let dir = tempfile::tempdir().unwrap();
    let m = camera();
    // Names that do not give the format away: detection is by content.
    let files = [
        ("a.calib", kalibr(&m)),
        ("b.calib", opencv(&m)),
        ("c.calib", ros(&m)),
    ];
    for (name, text) in &files {
        std::fs::write(dir.path().join(name), text).unwrap();
    }
    let json = dir.path().join("d.calib");
    digsight_json(&json, &m);

    let expected = [
        (
            IntrinsicsSource::Kalibr {
                entry: "cam0".into(),
            },
            "cab",
        ),
        (IntrinsicsSource::OpenCv, "b"),
        (IntrinsicsSource::RosCameraInfo, "cab"),
        (IntrinsicsSource::Digsight, "cab"),
    ];
    for (name, (source, camera)) in ["a.calib", "b.calib", "c.calib", "d.calib"]
        .iter()
        .zip(expected)
    {
        let file = load_intrinsics(&dir.path().join(name), None).unwrap();
        assert_eq!(file.source, source, "{name}");
        assert_eq!(file.camera, camera, "{name}");
        assert_eq!(file.model, m, "{name}");
        // Only digsight's own file knows how well it knows the camera.
        assert_eq!(
            file.covariance.is_some(),
            source == IntrinsicsSource::Digsight,
            "{name}"
        );
        assert_eq!(
            file.covariance_warning().is_none(),
            source == IntrinsicsSource::Digsight,
            "{name}"
        );
        println!(
            "{name}: {} -> {:?}",
            source_name(&file),
            file.covariance_warning()
        );
    }
}

fn source_name(f: &IntrinsicsFile) -> String {
    f.source.describe()
}

#[test]
fn an_import_saved_as_json_reads_back_without_covariance() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("camchain.yaml");
    std::fs::write(&yaml, kalibr(&camera())).unwrap();
    let imported = load_intrinsics(&yaml, Some("cab")).unwrap();
    let json = dir.path().join("cab.json");
    imported.save(&json).unwrap();
    let back = load_intrinsics(&json, Some("cab")).unwrap();
    assert_eq!(back.model, camera());
    assert_eq!(back.covariance, None);
    assert_eq!(back.source, IntrinsicsSource::Digsight);
    assert!(back.covariance_warning().unwrap().contains("cab.json"));
}

#[test]
fn a_save_that_would_not_load_is_refused_and_keeps_the_previous_file() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("cab.json");
    digsight_json(&json, &camera());
    let before = std::fs::read(&json).unwrap();
    let mut bad = load_intrinsics(&json, None).unwrap();
    bad.model.intrinsics.fx = f64::NAN;
    let e = format!("{:#}", bad.save(&json).unwrap_err());
    assert!(
        e.contains("refusing to write") && e.contains("cab.json") && e.contains("fx"),
        "{e}"
    );
    let mut bad = load_intrinsics(&json, None).unwrap();
    if let Some(c) = bad.covariance.as_mut() {
        c[(0, 1)] = 1.0;
    }
    let e = format!("{:#}", bad.save(&json).unwrap_err());
    assert!(e.contains("covariance: not symmetric"), "{e}");
    assert_eq!(std::fs::read(&json).unwrap(), before);
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec!["cab.json"]);
}
