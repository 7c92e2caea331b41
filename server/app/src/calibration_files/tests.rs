//! Round trips of the three JSON formats, the YAML imports as the tools write them, and every
//! error path with its message checked for the file and the field.

use std::path::{Path, PathBuf};

use digsight_vision::{CameraModel, Distortion, TagFamily};
use nalgebra::{Isometry3, Matrix6, Point3, SMatrix, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use super::common::{check_rfc3339_utc, rfc3339_from_unix};
use super::*;

fn camera() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0123456789, 1729.5, 641.3, 478.8).with_distortion(
        Distortion {
            k1: -0.2012345678901234,
            k2: 0.05,
            p1: 1.5e-4,
            p2: -2.5e-4,
            k3: 0.0,
        },
    )
}

/// A valid N×N covariance with off-diagonal terms: A·Aᵀ of a fixed, irregular A.
fn covariance<const N: usize>(scale: f64) -> SMatrix<f64, N, N> {
    let a = SMatrix::<f64, N, N>::from_fn(|r, c| {
        ((r * 7 + c * 3) % 5) as f64 * 0.1 + if r == c { 1.0 } else { 0.0 }
    });
    a * a.transpose() * scale
}

fn intrinsics_file() -> IntrinsicsFile {
    let mut cov = covariance::<9>(0.01);
    // k3 fixed: zero row and column.
    for k in 0..9 {
        cov[(8, k)] = 0.0;
        cov[(k, 8)] = 0.0;
    }
    IntrinsicsFile {
        camera: "left".into(),
        model: camera(),
        covariance: Some(cov),
        sigma_px: Some(0.21),
        rms_px: Some(0.1987654321),
        views: vec![
            ViewRecord {
                image: "views/000.png".into(),
                used: true,
                rms_px: Some(0.18),
                rejected: None,
            },
            ViewRecord {
                image: "views/001.png".into(),
                used: false,
                rms_px: None,
                rejected: Some("board not found".into()),
            },
        ],
        board: Some(BoardRecord {
            family: TagFamily::Tag36h11,
            rows: 6,
            cols: 8,
            tag_size: 0.04,
            gap: 0.01,
            first_id: 0,
        }),
        model_check: Some(model_check()),
        created: "2026-12-13T14:25:00Z".into(),
        digsight_version: digsight_version(),
        source: IntrinsicsSource::Digsight,
        path: None,
    }
}

fn model_check() -> ModelCheckRecord {
    ModelCheckRecord {
        distortion_model: "k1,k2,p1,p2".into(),
        chosen_by: "data".into(),
        selected: "k1,k2,p1,p2".into(),
        significance: 1e-3,
        candidates: vec![CandidateRecord {
            model: "k1,k2".into(),
            rms_px: 0.072,
            sigma_hat_px: 0.0513,
            bic: -39545.9,
            cells_chi2: 118.0,
            cells_dof: 58,
            cells_p_value: 5.5e-6,
            worst_cell_mean_px: 0.06,
            lost_views: vec![],
        }],
        tests: vec![NestedTestRecord {
            simpler: "k1,k2".into(),
            richer: "k1,k2,p1,p2".into(),
            chi2: 297.1,
            dof: 2,
            p_value: 3.1e-65,
            max_difference_px: 4.13,
            simpler_sigma_px: 0.263,
        }],
        field_error: vec![FieldPointRecord {
            place: "centre".into(),
            u: 639.5,
            v: 479.5,
            sigma_major_px: 0.2,
            sigma_minor_px: 0.1,
        }],
        warnings: vec!["a warning".into()],
    }
}

fn pose(axis: Vector3<f64>, angle: f64, t: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_scaled_axis(axis.normalize() * angle),
    )
}

fn cluster_file() -> ClusterFile {
    ClusterFile {
        reference: "left".into(),
        cameras: vec![
            ClusterCamera {
                name: "left".into(),
                pose_in_reference: Isometry3::identity(),
                covariance: Matrix6::zeros(),
            },
            ClusterCamera {
                name: "right".into(),
                pose_in_reference: pose(Vector3::new(0.1, 1.0, -0.2), 0.3, [0.41, -0.02, 0.013]),
                covariance: covariance::<6>(1e-6),
            },
        ],
        intrinsics: vec![CameraIntrinsics {
            camera: "right".into(),
            model: camera(),
            covariance: covariance::<9>(0.02),
        }],
        rms_px: 0.23,
        observations: 1234,
        markers: vec!["stick".into(), "cab".into()],
        created: "2026-12-13T14:25:00.125Z".into(),
        digsight_version: digsight_version(),
    }
}

fn tooth(x: f64) -> Tooth {
    Tooth {
        position: Point3::new(x, 1.234567890123, -0.3),
        covariance: covariance::<3>(1e-6),
    }
}

fn stick_file() -> StickFile {
    StickFile {
        marker: "stick".into(),
        marker_in_pin: pose(Vector3::new(1.0, 0.2, 0.3), 2.9, [0.1, 0.2, -0.7]),
        covariance: covariance::<6>(2e-6),
        teeth: Teeth {
            left: tooth(-0.4),
            centre: tooth(0.0),
            right: tooth(0.4),
        },
        potentiometer: Some(Potentiometer {
            coefficients: vec![-1.2, 0.0031, -1.0e-7],
            reading_range: [120.0, 3900.0],
            residual_rms_rad: 0.002,
        }),
        rms_mm: 1.7,
        positions: 12,
        rejected_shots: vec!["shot 4: marker not seen".into()],
        created: "2026-12-13T14:25:00Z".into(),
        digsight_version: digsight_version(),
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn err_text<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

fn assert_mentions(message: &str, parts: &[&str]) {
    for p in parts {
        assert!(message.contains(p), "{message:?} does not mention {p:?}");
    }
}

fn assert_pose_eq(a: &Isometry3<f64>, b: &Isometry3<f64>) {
    assert!((a.translation.vector - b.translation.vector).amax() <= 1e-15);
    assert!((a.rotation.coords - b.rotation.coords).amax() <= 1e-15);
}

#[test]
fn calibration_intrinsics_file_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("left.json");
    let file = intrinsics_file();
    file.save(&path).unwrap();
    let back = IntrinsicsFile::load(&path).unwrap();
    assert_eq!(back.model, file.model);
    assert_eq!(back.covariance, file.covariance);
    assert_eq!(back.views, file.views);
    assert_eq!(back.board, file.board);
    assert_eq!(back.model_check, file.model_check);
    assert_eq!(back.views_used(), 1);
    assert_eq!(back.path.as_deref(), Some(path.as_path()));
    assert!(back.covariance_warning().is_none());
    let through_detection = load_intrinsics(&path, Some("left")).unwrap();
    assert_eq!(through_detection.model, file.model);
    // No temporary file is left beside it.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec!["left.json"]);
}

#[test]
fn calibration_cluster_file_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cluster.json");
    let file = cluster_file();
    file.save(&path).unwrap();
    let back = ClusterFile::load(&path).unwrap();
    for (a, b) in back.cameras.iter().zip(&file.cameras) {
        assert_eq!(a.name, b.name);
        assert_pose_eq(&a.pose_in_reference, &b.pose_in_reference);
        assert_eq!(a.covariance, b.covariance);
    }
    assert_eq!(back.intrinsics, file.intrinsics);
    assert_eq!(back.markers, file.markers);
    assert_eq!((back.rms_px, back.observations), (0.23, 1234));

    // Without refined intrinsics the field is left out and reads back empty.
    let bare = ClusterFile {
        intrinsics: Vec::new(),
        ..cluster_file()
    };
    bare.save(&path).unwrap();
    assert!(
        !std::fs::read_to_string(&path)
            .unwrap()
            .contains("\"intrinsics\"")
    );
    assert!(ClusterFile::load(&path).unwrap().intrinsics.is_empty());
}

#[test]
fn calibration_stick_file_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stick.json");
    let file = stick_file();
    file.save(&path).unwrap();
    let back = StickFile::load(&path).unwrap();
    assert_pose_eq(&back.marker_in_pin, &file.marker_in_pin);
    assert_eq!(back.covariance, file.covariance);
    assert_eq!(back.teeth, file.teeth);
    assert_eq!(back.potentiometer, file.potentiometer);
    assert_eq!(back.rejected_shots, file.rejected_shots);

    let without = StickFile {
        potentiometer: None,
        ..stick_file()
    };
    without.save(&path).unwrap();
    assert_eq!(StickFile::load(&path).unwrap().potentiometer, None);
}

/// Saves `file`'s JSON, lets `edit` spoil it, and returns the loader's error.
fn spoiled_intrinsics(edit: impl FnOnce(&mut Value)) -> (String, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench.json");
    intrinsics_file().save(&path).unwrap();
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    (
        err_text(IntrinsicsFile::load(&path)),
        path.display().to_string(),
    )
}

#[test]
fn calibration_intrinsics_errors_name_the_file_and_the_field() {
    let (e, file) = spoiled_intrinsics(|v| {
        v["covariance"][2].as_array_mut().unwrap().pop();
    });
    assert_mentions(&e, &[&file, "covariance: row 3 has 8 entries, expected 9"]);

    let (e, file) = spoiled_intrinsics(|v| {
        v["covariance"].as_array_mut().unwrap().pop();
    });
    assert_mentions(&e, &[&file, "covariance: has 8 rows, expected 9"]);

    let (e, file) = spoiled_intrinsics(|v| v["covariance"][0][3] = json!(0.5));
    assert_mentions(&e, &[&file, "covariance: not symmetric: entry (1, 4)"]);

    let (e, file) = spoiled_intrinsics(|v| {
        // Symmetric but indefinite: a huge correlation between fx and fy.
        v["covariance"][0][1] = json!(10.0);
        v["covariance"][1][0] = json!(10.0);
    });
    assert_mentions(&e, &[&file, "covariance: not positive semi-definite"]);

    let (e, file) = spoiled_intrinsics(|v| {
        v.as_object_mut().unwrap().remove("width");
    });
    assert_mentions(&e, &[&file, "missing field `width`"]);

    let (e, file) = spoiled_intrinsics(|v| v["focal"] = json!(1));
    assert_mentions(&e, &[&file, "unknown field `focal`"]);

    let (e, file) = spoiled_intrinsics(|v| v["kind"] = json!("stick"));
    assert_mentions(
        &e,
        &[
            &file,
            "kind: the file is a \"stick\" file, expected \"intrinsics\"",
        ],
    );

    let (e, file) = spoiled_intrinsics(|v| v["format_version"] = json!(2));
    assert_mentions(&e, &[&file, "format_version: 2"]);

    let (e, file) = spoiled_intrinsics(|v| v["intrinsics"]["fx"] = json!(-5.0));
    assert_mentions(
        &e,
        &[&file, "intrinsics:", "focal lengths must be positive"],
    );

    let (e, file) = spoiled_intrinsics(|v| v["views_used"] = json!(2));
    assert_mentions(&e, &[&file, "views_used: is 2 but 1 of the `views`"]);

    let (e, file) = spoiled_intrinsics(|v| v["views"][1]["rejected"] = Value::Null);
    assert_mentions(
        &e,
        &[
            &file,
            "views[1]: is marked not used but gives no `rejected` reason",
        ],
    );

    let (e, file) = spoiled_intrinsics(|v| v["created"] = json!("13/12/2026"));
    assert_mentions(
        &e,
        &[&file, "created: \"13/12/2026\" is not an RFC 3339 UTC time"],
    );

    let (e, file) = spoiled_intrinsics(|v| v["board"]["family"] = json!("tag99h9"));
    assert_mentions(&e, &[&file, "unknown variant `tag99h9`"]);
}

#[test]
fn calibration_load_intrinsics_checks_the_camera_of_a_json_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("left.json");
    intrinsics_file().save(&path).unwrap();
    let e = err_text(load_intrinsics(&path, Some("right")));
    assert_mentions(
        &e,
        &[
            &path.display().to_string(),
            "camera",
            "\"left\"",
            "\"right\"",
        ],
    );
}

#[test]
fn calibration_cluster_and_stick_errors_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.json");
    let spoil = |save: &dyn Fn(&Path), edit: &dyn Fn(&mut Value)| {
        save(&path);
        let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        edit(&mut v);
        std::fs::write(&path, v.to_string()).unwrap();
    };
    let save_cluster = |p: &Path| cluster_file().save(p).unwrap();
    let save_stick = |p: &Path| stick_file().save(p).unwrap();
    let file = path.display().to_string();

    spoil(&save_cluster, &|v| {
        v["cameras"][1]["pose_in_reference"]["quaternion"][0] = json!(0.5)
    });
    let e = err_text(ClusterFile::load(&path));
    assert_mentions(
        &e,
        &[
            &file,
            "cameras[1].pose_in_reference.quaternion: has norm",
            "unit quaternion",
        ],
    );

    spoil(&save_cluster, &|v| {
        v["cameras"][1]["pose_in_reference"]["translation"] = json!([1, 2])
    });
    let e = err_text(ClusterFile::load(&path));
    assert_mentions(
        &e,
        &[
            &file,
            "cameras[1].pose_in_reference.translation: has 2 numbers, expected 3",
        ],
    );

    spoil(&save_cluster, &|v| {
        v["cameras"][1]["covariance"][5][0] = json!(1.0)
    });
    let e = err_text(ClusterFile::load(&path));
    assert_mentions(
        &e,
        &[&file, "cameras[1].covariance: not symmetric: entry (1, 6)"],
    );

    spoil(&save_cluster, &|v| v["reference"] = json!("cab"));
    let e = err_text(ClusterFile::load(&path));
    assert_mentions(
        &e,
        &[
            &file,
            "reference: \"cab\" is not one of the cameras (left, right)",
        ],
    );

    spoil(&save_cluster, &|v| v["cameras"][1]["name"] = json!("left"));
    let e = err_text(ClusterFile::load(&path));
    assert_mentions(&e, &[&file, "cameras: camera \"left\" appears twice"]);

    spoil(&save_cluster, &|v| {
        v["intrinsics"][0]["covariance"][4] = json!([0, 0, 0])
    });
    let e = err_text(ClusterFile::load(&path));
    assert_mentions(
        &e,
        &[
            &file,
            "intrinsics[0].covariance: row 5 has 3 entries, expected 9",
        ],
    );

    spoil(&save_stick, &|v| {
        v["teeth"]["centre"]["covariance"][1][1] = json!(-1.0)
    });
    let e = err_text(StickFile::load(&path));
    assert_mentions(
        &e,
        &[
            &file,
            "teeth.centre.covariance: row 2: the variance -1 is negative",
        ],
    );

    spoil(&save_stick, &|v| {
        v["potentiometer"]["reading_range"] = json!([5, 1])
    });
    let e = err_text(StickFile::load(&path));
    assert_mentions(
        &e,
        &[
            &file,
            "potentiometer.reading_range: [5, 1]: expected lo < hi",
        ],
    );

    spoil(&save_stick, &|v| {
        v["teeth"].as_object_mut().unwrap().remove("right");
    });
    let e = err_text(StickFile::load(&path));
    assert_mentions(&e, &[&file, "missing field `right`"]);

    // A file of one kind given as another.
    spoil(&save_stick, &|_| {});
    let e = err_text(ClusterFile::load(&path));
    assert_mentions(
        &e,
        &[
            &file,
            "kind: the file is a \"stick\" file, expected \"cluster\"",
        ],
    );
}

#[test]
fn calibration_intrinsics_model_check_is_optional_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("left.json");
    let mut file = intrinsics_file();
    file.model_check = None;
    file.save(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(!text.contains("model_check"), "{text}");
    assert_eq!(IntrinsicsFile::load(&path).unwrap().model_check, None);

    let mut file = intrinsics_file();
    if let Some(c) = file.model_check.as_mut() {
        c.field_error[0].sigma_major_px = -1.0;
    }
    let e = err_text(file.save(&path));
    assert_mentions(&e, &["model_check.field_error[0].sigma_major_px"]);
}

#[test]
fn calibration_save_leaves_nothing_when_it_cannot_write() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("missing-folder").join("left.json");
    let e = err_text(intrinsics_file().save(&path));
    assert_mentions(&e, &["missing-folder"]);
    assert!(!path.exists());
}

// ---- YAML ---------------------------------------------------------------------------------

/// Laid out as Kalibr's `kalibr_calibrate_cameras` writes camchain.yaml.
const KALIBR_CAMCHAIN: &str = "\
cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.2012345678901234, 0.05, 0.00015, -0.00025]
  distortion_model: radtan
  intrinsics: [1731.0123456789, 1729.5, 641.3, 478.8]
  resolution: [1280, 960]
  rostopic: /left/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999762739006253, -0.00045766477862209454, 0.006872125588446474, -0.4102340815946046]
  - [0.00043941283680131866, 0.9999962022286452, 0.0026567964698734133, 0.0017826981613573818]
  - [-0.006873317105734853, -0.002653712853484009, 0.9999728565436087, 0.0011627066738738508]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [-0.19, 0.04, 0.0, 0.0]
  distortion_model: radtan
  intrinsics: [1725.0, 1724.0, 639.0, 481.5]
  resolution: [1280, 960]
  rostopic: /right/image_raw
";

#[test]
fn calibration_kalibr_camchain_imports_either_camera() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "camchain-rig.yaml", KALIBR_CAMCHAIN);
    let left = load_intrinsics(&path, Some("cam0")).unwrap();
    assert_eq!(left.model, camera());
    assert_eq!(left.camera, "cam0");
    assert_eq!(
        left.source,
        IntrinsicsSource::Kalibr {
            entry: "cam0".into()
        }
    );
    assert_eq!(left.covariance, None);
    let warning = left.covariance_warning().unwrap();
    assert_mentions(&warning, &["camchain-rig.yaml", "Kalibr", "no covariance"]);

    for wanted in ["right", "/right/image_raw", "cam1"] {
        let right = load_intrinsics(&path, Some(wanted)).unwrap();
        assert_eq!(right.camera, wanted);
        assert_eq!(right.model.intrinsics.fx, 1725.0);
        assert_eq!(right.model.distortion.k1, -0.19);
        assert_eq!(
            right.source,
            IntrinsicsSource::Kalibr {
                entry: "cam1".into()
            }
        );
    }

    let e = err_text(load_intrinsics(&path, None));
    assert_mentions(
        &e,
        &[
            "camchain-rig.yaml",
            "camera: several cameras",
            "cam0 (left), cam1 (right)",
        ],
    );
    let e = err_text(load_intrinsics(&path, Some("cam7")));
    assert_mentions(&e, &["camchain-rig.yaml", "camera: no camera \"cam7\""]);
}

#[test]
fn calibration_kalibr_single_camera_takes_the_rostopic_name() {
    let dir = tempfile::tempdir().unwrap();
    let one = KALIBR_CAMCHAIN.split("cam1:").next().unwrap();
    let path = write(dir.path(), "camchain.yaml", one);
    let file = load_intrinsics(&path, None).unwrap();
    assert_eq!(file.camera, "left");
    assert_eq!(file.model, camera());
}

#[test]
fn calibration_kalibr_unsupported_models_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let equidistant = KALIBR_CAMCHAIN.replacen(
        "distortion_model: radtan",
        "distortion_model: equidistant",
        1,
    );
    let path = write(dir.path(), "fisheye.yaml", &equidistant);
    let e = err_text(load_intrinsics(&path, Some("cam0")));
    assert_mentions(
        &e,
        &[
            "fisheye.yaml",
            "cam0.distortion_model",
            "\"equidistant\"",
            "not supported",
        ],
    );

    let omni = KALIBR_CAMCHAIN.replacen("camera_model: pinhole", "camera_model: omni", 1);
    let path = write(dir.path(), "omni.yaml", &omni);
    let e = err_text(load_intrinsics(&path, Some("left")));
    assert_mentions(
        &e,
        &[
            "omni.yaml",
            "cam0.camera_model",
            "\"omni\"",
            "not supported",
        ],
    );

    let short = KALIBR_CAMCHAIN.replacen(
        "[1731.0123456789, 1729.5, 641.3, 478.8]",
        "[1731.0, 1729.5, 641.3]",
        1,
    );
    let path = write(dir.path(), "short.yaml", &short);
    let e = err_text(load_intrinsics(&path, Some("cam0")));
    assert_mentions(
        &e,
        &[
            "short.yaml",
            "cam0.intrinsics: has 3 numbers, expected 4 (fu, fv, pu, pv)",
        ],
    );

    let no_resolution = KALIBR_CAMCHAIN.replacen("  resolution: [1280, 960]\n", "", 1);
    let path = write(dir.path(), "nores.yaml", &no_resolution);
    let e = err_text(load_intrinsics(&path, Some("cam0")));
    assert_mentions(&e, &["nores.yaml", "cam0.resolution: missing"]);
}

/// As OpenCV's `calibration.cpp` sample writes it (cv::FileStorage, `%YAML:1.0`).
const OPENCV_CALIBRATION: &str = "%YAML:1.0
---
calibration_time: \"Sun Dec 13 14:25:00 2026\"
nr_of_frames: 18
image_width: 1280
image_height: 960
board_width: 8
board_height: 6
square_size: 4.0000000000000001e-02
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1.7310123456789000e+03, 0., 6.4130000000000001e+02, 0.,
       1.7295000000000000e+03, 4.7880000000000001e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.0123456789012340e-01, 5.0000000000000003e-02,
       1.4999999999999999e-04, -2.5000000000000000e-04, 0. ]
avg_reprojection_error: 2.1234567890000000e-01
";

#[test]
fn calibration_opencv_yaml_imports() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "calibration.yml", OPENCV_CALIBRATION);
    let file = load_intrinsics(&path, Some("left")).unwrap();
    assert_eq!(file.source, IntrinsicsSource::OpenCv);
    assert_eq!(file.camera, "left");
    let (got, want) = (file.model.params(), camera().params());
    for k in 0..9 {
        assert!(
            (got[k] - want[k]).abs() <= 1e-12 * want[k].abs().max(1.0),
            "{k}: {} vs {}",
            got[k],
            want[k]
        );
    }
    assert_eq!(file.rms_px, Some(0.2123456789));
    assert!(file.covariance_warning().unwrap().contains("OpenCV"));
    // Named after the file when no camera is asked for.
    assert_eq!(load_intrinsics(&path, None).unwrap().camera, "calibration");
    check_rfc3339_utc("created", &file.created).unwrap();
}

#[test]
fn calibration_opencv_distortion_counts() {
    let dir = tempfile::tempdir().unwrap();
    let with = |n: usize, data: &str| {
        let text = OPENCV_CALIBRATION.replacen(
            "   rows: 5\n   cols: 1\n   dt: d\n   data: [ -2.0123456789012340e-01, 5.0000000000000003e-02,\n       1.4999999999999999e-04, -2.5000000000000000e-04, 0. ]",
            &format!("   rows: 1\n   cols: {n}\n   dt: d\n   data: [ {data} ]"),
            1,
        );
        assert_ne!(text, OPENCV_CALIBRATION);
        let path = write(dir.path(), &format!("d{n}.yml"), &text);
        load_intrinsics(&path, None)
    };
    let four = with(4, "-0.2, 0.05, 0.001, 0.002").unwrap();
    assert_eq!(
        four.model.distortion,
        Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.001,
            p2: 0.002,
            k3: 0.0
        }
    );
    let eight = with(8, "-0.2, 0.05, 0., 0., 0.01, 0., 0., 0.").unwrap();
    assert_eq!(eight.model.distortion.k3, 0.01);
    let e = err_text(with(8, "-0.2, 0.05, 0., 0., 0.01, 0.3, 0., 0.02"));
    assert_mentions(
        &e,
        &[
            "d8.yml",
            "distortion_coefficients: k4, k6 non-zero",
            "rational",
        ],
    );
    let e = err_text(with(
        14,
        "0., 0., 0., 0., 0., 0., 0., 0., 0., 0.1, 0., 0., 0., 0.001",
    ));
    assert_mentions(&e, &["d14.yml", "s2, τy non-zero"]);
    let e = err_text(with(3, "-0.2, 0.05, 0."));
    assert_mentions(
        &e,
        &[
            "d3.yml",
            "distortion_coefficients: has 3 coefficients, expected 4 or 5",
        ],
    );
}

#[test]
fn calibration_opencv_yaml_errors_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &str, &str); 5] = [
        (
            "   rows: 3\n   cols: 3",
            "   rows: 2\n   cols: 3",
            "rows.yml",
            "camera_matrix.data: has 9 numbers, expected rows × cols = 6",
        ),
        (
            "image_width: 1280\n",
            "",
            "width.yml",
            "image_width: missing",
        ),
        (
            "0., 6.4130000000000001e+02",
            "3., 6.4130000000000001e+02",
            "skew.yml",
            "camera_matrix.data: skew 3",
        ),
        (
            "0., 0., 1. ]",
            "0., 0., 2. ]",
            "last.yml",
            "camera_matrix.data: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1]",
        ),
        (
            "   dt: d\n   data: [ 1.7",
            "   dt: u\n   data: [ 1.7",
            "dt.yml",
            "camera_matrix.dt: \"u\"",
        ),
    ];
    for (from, to, name, message) in cases {
        let text = OPENCV_CALIBRATION.replacen(from, to, 1);
        assert_ne!(text, OPENCV_CALIBRATION, "{name}");
        let path = write(dir.path(), name, &text);
        let e = err_text(load_intrinsics(&path, None));
        assert_mentions(&e, &[name, message]);
    }
}

/// As ROS's camera_calibration / camera_info_manager writes `ost.yaml`.
const ROS_CAMERA_INFO: &str = "\
image_width: 1280
image_height: 960
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [1731.0123456789, 0, 641.3, 0, 1729.5, 478.8, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.2012345678901234, 0.05, 0.00015, -0.00025, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [1700.0, 0, 640.0, 0, 0, 1700.0, 480.0, 0, 0, 0, 1, 0]
";

#[test]
fn calibration_ros_camera_info_imports() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "ost.yaml", ROS_CAMERA_INFO);
    let file = load_intrinsics(&path, None).unwrap();
    assert_eq!(file.source, IntrinsicsSource::RosCameraInfo);
    assert_eq!(file.camera, "narrow_stereo/left");
    assert_eq!(file.model, camera());
    assert_eq!(file.covariance, None);
    assert!(
        file.covariance_warning()
            .unwrap()
            .contains("ROS camera_info")
    );

    let fisheye = ROS_CAMERA_INFO.replace("plumb_bob", "equidistant");
    let path = write(dir.path(), "fisheye.yaml", &fisheye);
    let e = err_text(load_intrinsics(&path, None));
    assert_mentions(
        &e,
        &[
            "fisheye.yaml",
            "distortion_model: \"equidistant\" is not supported",
        ],
    );
}

#[test]
fn calibration_unknown_yaml_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "site.yaml", "name: quarry\ncameras: 2\n");
    let e = err_text(load_intrinsics(&path, None));
    assert_mentions(
        &e,
        &[
            "site.yaml",
            "not a camera calibration digsight reads",
            "Kalibr",
            "OpenCV",
        ],
    );
    let path = write(dir.path(), "broken.yaml", "cam0: [1, 2\n");
    let e = err_text(load_intrinsics(&path, None));
    assert_mentions(&e, &["broken.yaml", "not valid YAML", "line"]);
    let e = err_text(load_intrinsics(&dir.path().join("absent.yaml"), None));
    assert_mentions(&e, &["absent.yaml", "cannot read"]);
}

#[test]
fn calibration_deeply_nested_or_aliased_yaml_is_refused_clearly() {
    // Found by fuzzing: 12,000 nested sequences overflowed the stack in yaml-rust2's loader
    // (a 2 MiB thread's: the test threads'), aborting the process.
    let path = Path::new("calib/deep.yaml");
    let deep = format!("{}x\n", "- ".repeat(12_000));
    let e = err_text(parse_intrinsics(path, &deep, None));
    assert_mentions(
        &e,
        &[
            "deep.yaml",
            "not valid YAML",
            "nested deeper than 64 levels",
        ],
    );
    let aliased = "a: &a [1, 2]\nb: [*a, *a]\n";
    let e = err_text(parse_intrinsics(path, aliased, None));
    assert_mentions(&e, &["deep.yaml", "line 2", "alias"]);
}

#[test]
fn calibration_timestamps_are_rfc3339_utc() {
    assert_eq!(rfc3339_from_unix(0), "1970-01-01T00:00:00Z");
    assert_eq!(rfc3339_from_unix(1_765_636_200), "2025-12-13T14:30:00Z");
    assert_eq!(
        rfc3339_from_unix(951_782_400 + 86_399),
        "2000-02-29T23:59:59Z"
    );
    check_rfc3339_utc("created", &now_rfc3339()).unwrap();
    for bad in [
        "2026-12-13T14:25:00",
        "2026-13-13T14:25:00Z",
        "2026-12-13 14:25:00Z",
        "2026-12-13T14:25:00.Z",
    ] {
        assert!(check_rfc3339_utc("created", bad).is_err(), "{bad}");
    }
}
