//! The field error of a calibration: how far from the truth, in pixels, a ray through each part
//! of the image may be, as the intrinsics' covariance states it — and how far apart two cameras
//! put the same ray.
//!
//! A pixel `u` is a ray `x = unproject(u)` of the calibrated camera. With the intrinsics θ wrong
//! by δθ ~ N(0, P_θ), the camera images that ray at `u + J δθ`, `J = ∂project(x; θ)/∂θ` at fixed
//! `x` (the 2×9 intrinsics Jacobian), so the ray's pixel covariance is `J P_θ Jᵀ`. Its semi-axes
//! (the square roots of its eigenvalues) are the 1σ field error at `u`. First order, like every
//! covariance here; the intrinsics' covariance is already marginalised over the view poses.
//!
//! The ray is in the camera frame: a uniform part of the error (the principal point's share)
//! looks like a small rotation of the camera, which an extrinsic calibration done through the
//! same intrinsics absorbs. The report does not remove it; it is what the intrinsics alone state.

use digsight_vision::camera::N_INTRINSICS;
use digsight_vision::{CameraError, CameraModel};
use nalgebra::{Matrix2, Point2, Point3, SMatrix, Vector2};

/// Spacing (px) of the grid over which the worst field error and the largest difference of two
/// cameras are searched; the image's last row and column are always included.
pub const FIELD_GRID_STEP_PX: u32 = 40;

/// The 1σ field error at one place of the image.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldPoint {
    /// "centre", "top edge", "top-left corner", …, or "worst" (the grid's largest).
    pub label: &'static str,
    pub pixel: Point2<f64>,
    /// Semi-major axis of the ray's 1σ pixel ellipse, px.
    pub sigma_major_px: f64,
    /// Semi-minor axis, px.
    pub sigma_minor_px: f64,
}

/// The field error at the image's centre, edge midpoints and corners, and the largest over the
/// image.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldErrorReport {
    /// Centre, the four edge midpoints (top, right, bottom, left), the four corners (top-left,
    /// top-right, bottom-right, bottom-left).
    pub points: Vec<FieldPoint>,
    /// The largest semi-major axis on a [`FIELD_GRID_STEP_PX`] grid over the whole image.
    pub worst: FieldPoint,
}

impl FieldErrorReport {
    /// The largest 1σ semi-major axis among the points labelled `… corner`, px.
    pub fn corner_sigma_px(&self) -> f64 {
        self.max_where(|l| l.ends_with("corner"))
    }

    /// The largest 1σ semi-major axis among the edge midpoints, px.
    pub fn edge_sigma_px(&self) -> f64 {
        self.max_where(|l| l.ends_with("edge"))
    }

    fn max_where(&self, keep: impl Fn(&str) -> bool) -> f64 {
        self.points
            .iter()
            .filter(|p| keep(p.label))
            .map(|p| p.sigma_major_px)
            .fold(0.0, f64::max)
    }
}

/// The centre, edge midpoints and corners of a `width`×`height` image (pixel centres, DESIGN.md
/// convention), labelled.
pub fn landmarks(width: u32, height: u32) -> [(&'static str, Point2<f64>); 9] {
    let (r, b) = (width as f64 - 1.0, height as f64 - 1.0);
    let (cu, cv) = (r / 2.0, b / 2.0);
    [
        ("centre", Point2::new(cu, cv)),
        ("top edge", Point2::new(cu, 0.0)),
        ("right edge", Point2::new(r, cv)),
        ("bottom edge", Point2::new(cu, b)),
        ("left edge", Point2::new(0.0, cv)),
        ("top-left corner", Point2::new(0.0, 0.0)),
        ("top-right corner", Point2::new(r, 0.0)),
        ("bottom-right corner", Point2::new(r, b)),
        ("bottom-left corner", Point2::new(0.0, b)),
    ]
}

/// Pixels of a [`FIELD_GRID_STEP_PX`] grid over the image, borders included.
pub fn field_grid(width: u32, height: u32) -> Vec<Point2<f64>> {
    let axis = |n: u32| {
        let mut v: Vec<f64> = (0..n)
            .step_by(FIELD_GRID_STEP_PX as usize)
            .map(f64::from)
            .collect();
        if v.last() != Some(&(n as f64 - 1.0)) {
            v.push(n as f64 - 1.0);
        }
        v
    };
    let (us, vs) = (axis(width), axis(height));
    vs.iter()
        .flat_map(|&v| us.iter().map(move |&u| Point2::new(u, v)))
        .collect()
}

/// 2×2 pixel covariance of the ray `camera` sees at `pixel`, from the covariance of its
/// intrinsics `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`.
pub fn ray_covariance(
    camera: &CameraModel,
    covariance: &SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
    pixel: &Point2<f64>,
) -> Result<Matrix2<f64>, CameraError> {
    let ray = camera.unproject(pixel)?;
    let j = camera
        .project_with_jacobians(&Point3::from(ray))?
        .d_intrinsics;
    Ok(j * covariance * j.transpose())
}

fn field_point(
    camera: &CameraModel,
    covariance: &SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
    label: &'static str,
    pixel: Point2<f64>,
) -> Result<FieldPoint, CameraError> {
    let c = ray_covariance(camera, covariance, &pixel)?;
    let c = (c + c.transpose()) * 0.5;
    let e = c.symmetric_eigenvalues();
    Ok(FieldPoint {
        label,
        pixel,
        sigma_major_px: e.max().max(0.0).sqrt(),
        sigma_minor_px: e.min().max(0.0).sqrt(),
    })
}

/// The 1σ field error of `camera` with intrinsics covariance `covariance` at the landmarks and
/// the worst over the image.
pub fn field_error(
    camera: &CameraModel,
    covariance: &SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
) -> Result<FieldErrorReport, CameraError> {
    let points = landmarks(camera.width, camera.height)
        .into_iter()
        .map(|(label, p)| field_point(camera, covariance, label, p))
        .collect::<Result<Vec<_>, _>>()?;
    let mut worst = field_point(camera, covariance, "worst", Point2::new(0.0, 0.0))?;
    for p in field_grid(camera.width, camera.height) {
        let f = field_point(camera, covariance, "worst", p)?;
        if f.sigma_major_px > worst.sigma_major_px {
            worst = f;
        }
    }
    Ok(FieldErrorReport { points, worst })
}

/// Where camera `b` images the ray camera `a` sees at `pixel`, minus `pixel`: how far apart the
/// two models put the same ray, px.
pub fn field_difference(
    a: &CameraModel,
    b: &CameraModel,
    pixel: &Point2<f64>,
) -> Result<Vector2<f64>, CameraError> {
    let ray = a.unproject(pixel)?;
    Ok(b.project(&Point3::from(ray))? - pixel)
}

/// The largest [`field_difference`] over the image (on the [`field_grid`]): its length (px) and
/// where.
pub fn max_field_difference(
    a: &CameraModel,
    b: &CameraModel,
) -> Result<(f64, Point2<f64>), CameraError> {
    let mut worst = (0.0, Point2::new(0.0, 0.0));
    for p in field_grid(a.width, a.height) {
        let d = field_difference(a, b, &p)?.norm();
        if d > worst.0 {
            worst = (d, p);
        }
    }
    Ok(worst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use digsight_vision::Distortion;

    fn camera() -> CameraModel {
        CameraModel::pinhole(1280, 960, 1731.0, 1729.0, 641.3, 478.8).with_distortion(Distortion {
            k1: -0.2,
            k2: 0.05,
            ..Distortion::default()
        })
    }

    #[test]
    fn a_principal_point_variance_is_a_uniform_field_error() {
        let mut cov = SMatrix::<f64, N_INTRINSICS, N_INTRINSICS>::zeros();
        cov[(2, 2)] = 0.25; // σ_cx 0.5 px
        cov[(3, 3)] = 0.09; // σ_cy 0.3 px
        let report = field_error(&camera(), &cov).unwrap();
        for p in &report.points {
            assert!((p.sigma_major_px - 0.5).abs() < 1e-9, "{p:?}");
            assert!((p.sigma_minor_px - 0.3).abs() < 1e-9, "{p:?}");
        }
    }

    #[test]
    fn a_focal_length_variance_grows_towards_the_edges() {
        let mut cov = SMatrix::<f64, N_INTRINSICS, N_INTRINSICS>::zeros();
        cov[(0, 0)] = 1.0; // σ_fx 1 px
        let cam = camera();
        let report = field_error(&cam, &cov).unwrap();
        assert!(report.points[0].sigma_major_px < 0.01);
        // At the right edge the ray's normalised x is (1279 − 641.3)/fx, distorted: σ = |x_d|.
        let right = &report.points[2];
        let xd = (right.pixel.x - 641.3) / 1731.0;
        assert!((right.sigma_major_px - xd).abs() < 1e-3, "{right:?}");
        assert!(report.worst.sigma_major_px >= report.edge_sigma_px());
        assert!(report.corner_sigma_px() >= right.sigma_major_px * 0.99);
    }

    #[test]
    fn two_cameras_differ_by_their_principal_points_offset() {
        let a = camera();
        let mut b = a;
        b.intrinsics.cx += 2.0;
        let d = field_difference(&a, &b, &Point2::new(100.0, 200.0)).unwrap();
        assert!((d - Vector2::new(2.0, 0.0)).norm() < 1e-9, "{d}");
        let (m, _) = max_field_difference(&a, &b).unwrap();
        assert!((m - 2.0).abs() < 1e-6, "{m}");
        assert!(max_field_difference(&a, &a).unwrap().0 < 1e-6);
    }

    #[test]
    fn the_grid_covers_the_borders() {
        let g = field_grid(100, 50);
        assert!(g.contains(&Point2::new(99.0, 49.0)));
        assert!(g.contains(&Point2::new(0.0, 0.0)));
        assert_eq!(g.len(), 4 * 3);
    }
}
