//! OpenCV FileStorage YAML (`%YAML:1.0`, `camera_matrix: !!opencv-matrix`) and ROS
//! `camera_info` YAML (`camera_matrix: {rows, cols, data}`, `distortion_model: plumb_bob`).

use digsight_vision::{CameraModel, Distortion};
use yaml_rust2::Yaml;

use super::common::{FieldError, FieldResult};
use super::intrinsics::IntrinsicsSource;
use super::yaml::{Imported, checked, exactly, get, number, numbers, required, show, size, text};

/// Names of OpenCV's distortion coefficients past k3, in its order (rational, thin prism, tilt).
const EXTRA_COEFFICIENTS: [&str; 9] = ["k4", "k5", "k6", "s1", "s2", "s3", "s4", "τx", "τy"];

/// A matrix as OpenCV (`!!opencv-matrix {rows, cols, dt, data}`) or ROS (`{rows, cols, data}`)
/// writes it, as its row-major entries.
fn matrix(root: &Yaml, key: &str, expected: &str) -> FieldResult<(usize, usize, Vec<f64>)> {
    let m = required(root, key, key, expected)?;
    if !matches!(m, Yaml::Hash(_)) {
        return Err(FieldError::new(
            key,
            format!("{}: expected a matrix {{rows, cols, data}}", show(m)),
        ));
    }
    let dim = |name: &str| -> FieldResult<usize> {
        let f = format!("{key}.{name}");
        let y = required(m, &f, name, "a whole number")?;
        size(&f, y).map(|v| v as usize)
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    if let Some(dt) = get(m, "dt") {
        let dt = text(&format!("{key}.dt"), dt)?;
        if dt != "d" && dt != "f" {
            return Err(FieldError::new(
                format!("{key}.dt"),
                format!("{dt:?}: expected d or f (floating-point)"),
            ));
        }
    }
    let data_field = format!("{key}.data");
    let data = numbers(
        &data_field,
        required(m, &data_field, "data", "a list of numbers")?,
        "numbers",
    )?;
    if data.len() != rows * cols {
        return Err(FieldError::new(
            data_field,
            format!(
                "has {} numbers, expected rows × cols = {}",
                data.len(),
                rows * cols
            ),
        ));
    }
    Ok((rows, cols, data))
}

pub(super) fn opencv_or_ros(root: &Yaml, opencv: bool) -> FieldResult<Imported> {
    let (rows, cols, k) = matrix(root, "camera_matrix", "the 3×3 camera matrix")?;
    if (rows, cols) != (3, 3) {
        return Err(FieldError::new(
            "camera_matrix",
            format!("is {rows}×{cols}, expected 3×3"),
        ));
    }
    let [fx, skew, cx, zero_a, fy, cy, zero_b, zero_c, one] =
        exactly::<9>("camera_matrix.data", k, "3×3")?;
    if zero_a != 0.0 || zero_b != 0.0 || zero_c != 0.0 || one != 1.0 {
        return Err(FieldError::new(
            "camera_matrix.data",
            "expected [fx, 0, cx, 0, fy, cy, 0, 0, 1]",
        ));
    }
    // Calibrators fix the skew at zero; a real one would mean another camera model.
    if skew.abs() > 1e-9 * fx.abs() {
        return Err(FieldError::new(
            "camera_matrix.data",
            format!("skew {skew} is not supported: digsight's camera has none"),
        ));
    }
    if let Some(model) = get(root, "distortion_model") {
        let model = text("distortion_model", model)?;
        if model != "plumb_bob" && model != "rational_polynomial" {
            return Err(FieldError::new(
                "distortion_model",
                format!("{model:?} is not supported: expected plumb_bob (k1, k2, p1, p2, k3)"),
            ));
        }
    }
    let (_, _, d) = matrix(
        root,
        "distortion_coefficients",
        "the distortion coefficients",
    )?;
    let distortion = opencv_distortion(&d)?;
    let width = size(
        "image_width",
        required(
            root,
            "image_width",
            "image_width",
            "the image width in pixels",
        )?,
    )?;
    let height = size(
        "image_height",
        required(
            root,
            "image_height",
            "image_height",
            "the image height in pixels",
        )?,
    )?;
    let model = checked(
        CameraModel::pinhole(width, height, fx, fy, cx, cy).with_distortion(distortion),
        "camera_matrix",
    )?;
    let rms_px = get(root, "avg_reprojection_error")
        .map(|e| number("avg_reprojection_error", e))
        .transpose()?;
    let name = get(root, "camera_name")
        .and_then(Yaml::as_str)
        .map(str::to_owned);
    Ok(Imported {
        name,
        model,
        rms_px,
        source: if opencv {
            IntrinsicsSource::OpenCv
        } else {
            IntrinsicsSource::RosCameraInfo
        },
    })
}

/// OpenCV's `k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]`: the first five are digsight's;
/// the others are accepted only when zero.
fn opencv_distortion(d: &[f64]) -> FieldResult<Distortion> {
    const FIELD: &str = "distortion_coefficients";
    if ![4, 5, 8, 12, 14].contains(&d.len()) {
        return Err(FieldError::new(
            FIELD,
            format!(
                "has {} coefficients, expected 4 or 5 (k1, k2, p1, p2[, k3]), or OpenCV's 8, 12 \
                 or 14 with the extra ones zero",
                d.len()
            ),
        ));
    }
    let extra: Vec<&str> = d
        .iter()
        .skip(5)
        .zip(EXTRA_COEFFICIENTS)
        .filter(|(v, _)| **v != 0.0)
        .map(|(_, name)| name)
        .collect();
    if !extra.is_empty() {
        return Err(FieldError::new(
            FIELD,
            format!(
                "{} non-zero: OpenCV's rational, thin-prism and tilt terms are not supported \
                 (digsight's distortion is k1, k2, p1, p2, k3); recalibrate without \
                 CALIB_RATIONAL_MODEL / CALIB_THIN_PRISM_MODEL / CALIB_TILTED_MODEL",
                extra.join(", ")
            ),
        ));
    }
    Ok(Distortion {
        k1: d[0],
        k2: d[1],
        p1: d[2],
        p2: d[3],
        k3: d.get(4).copied().unwrap_or(0.0),
    })
}
