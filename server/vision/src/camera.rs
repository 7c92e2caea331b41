//! Pinhole camera with Brown–Conrady (OpenCV) distortion.
//!
//! Pixel convention (DESIGN.md): (0, 0) is the *centre* of the top-left pixel, so cx = 639.5 is the
//! middle of a 1280-px row. Camera frame: x right, y down, z forward (OpenCV/AprilTag).
//!
//! Parameter vector order, used by every Jacobian with respect to the intrinsics:
//! `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`.

use nalgebra::{Matrix2, Matrix2x3, Point2, Point3, SMatrix, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Number of intrinsic parameters in [`CameraModel::params`].
pub const N_INTRINSICS: usize = 9;

/// 2×9 Jacobian of a pixel with respect to the intrinsic parameter vector.
pub type IntrinsicsJacobian = SMatrix<f64, 2, N_INTRINSICS>;

/// Points closer to the image plane than this (in metres of depth) are not projected: a point at
/// or behind the camera centre has no image.
pub const MIN_DEPTH: f64 = 1e-6;

/// Undistortion stops when the distorted estimate is this close (normalised image units, about
/// 2e-9 px at f = 1731 px) to the target.
pub const UNDISTORT_TOLERANCE: f64 = 1e-12;
/// Newton steps allowed before undistortion is declared not to converge.
pub const UNDISTORT_MAX_ITERATIONS: usize = 30;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Brown–Conrady coefficients as OpenCV orders them.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub p1: f64,
    #[serde(default)]
    pub p2: f64,
    #[serde(default)]
    pub k3: f64,
}

impl Distortion {
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0 && self.k3 == 0.0
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    #[serde(default)]
    pub distortion: Distortion,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("point at depth {depth} m is not in front of the camera")]
    BehindCamera { depth: f64 },
    #[error("undistortion of normalised point ({x}, {y}) did not converge (residual {residual:e})")]
    UndistortDiverged { x: f64, y: f64, residual: f64 },
    #[error("invalid camera model: {0}")]
    Invalid(String),
}

/// A projection with its derivatives.
#[derive(Debug, Clone, Copy)]
pub struct Projection {
    pub pixel: Point2<f64>,
    /// d pixel / d point (camera frame), 2×3.
    pub d_point: Matrix2x3<f64>,
    /// d pixel / d [fx, fy, cx, cy, k1, k2, p1, p2, k3], 2×9.
    pub d_intrinsics: IntrinsicsJacobian,
}

impl CameraModel {
    /// An undistorted pinhole camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        CameraModel {
            width,
            height,
            intrinsics: Intrinsics { fx, fy, cx, cy },
            distortion: Distortion::default(),
        }
    }

    pub fn with_distortion(mut self, distortion: Distortion) -> Self {
        self.distortion = distortion;
        self
    }

    /// Checks what a configuration file could get wrong: sizes, finiteness, positive focal lengths.
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::Invalid(format!(
                "resolution {}x{} must be positive",
                self.width, self.height
            )));
        }
        let p = self.params();
        if let Some(i) = p.iter().position(|v| !v.is_finite()) {
            return Err(CameraError::Invalid(format!(
                "parameter {} is not finite",
                PARAM_NAMES[i]
            )));
        }
        if self.intrinsics.fx <= 0.0 || self.intrinsics.fy <= 0.0 {
            return Err(CameraError::Invalid(
                "focal lengths must be positive".into(),
            ));
        }
        Ok(())
    }

    /// `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`.
    pub fn params(&self) -> [f64; N_INTRINSICS] {
        let i = &self.intrinsics;
        let d = &self.distortion;
        [i.fx, i.fy, i.cx, i.cy, d.k1, d.k2, d.p1, d.p2, d.k3]
    }

    /// Inverse of [`CameraModel::params`].
    pub fn with_params(&self, p: &[f64; N_INTRINSICS]) -> Self {
        CameraModel {
            width: self.width,
            height: self.height,
            intrinsics: Intrinsics {
                fx: p[0],
                fy: p[1],
                cx: p[2],
                cy: p[3],
            },
            distortion: Distortion {
                k1: p[4],
                k2: p[5],
                p1: p[6],
                p2: p[7],
                k3: p[8],
            },
        }
    }

    /// Whether a pixel lies on the sensor (pixel centres run from 0 to width − 1).
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x <= self.width as f64 - 0.5
            && pixel.y <= self.height as f64 - 0.5
    }

    /// Applies the distortion to an ideal normalised point.
    pub fn distort(&self, xn: &Vector2<f64>) -> Vector2<f64> {
        distort_with_jacobians(&self.distortion, xn).0
    }

    /// Normalised (distorted) image coordinates to pixels.
    pub fn normalized_to_pixel(&self, xd: &Vector2<f64>) -> Point2<f64> {
        let i = &self.intrinsics;
        Point2::new(i.fx * xd.x + i.cx, i.fy * xd.y + i.cy)
    }

    /// Pixels to normalised (still distorted) image coordinates.
    pub fn pixel_to_normalized(&self, pixel: &Point2<f64>) -> Vector2<f64> {
        let i = &self.intrinsics;
        Vector2::new((pixel.x - i.cx) / i.fx, (pixel.y - i.cy) / i.fy)
    }

    /// Projects a point in the camera frame to a pixel.
    pub fn project(&self, p: &Point3<f64>) -> Result<Point2<f64>, CameraError> {
        if p.z < MIN_DEPTH {
            return Err(CameraError::BehindCamera { depth: p.z });
        }
        let xn = Vector2::new(p.x / p.z, p.y / p.z);
        Ok(self.normalized_to_pixel(&self.distort(&xn)))
    }

    /// Projects a point and returns the analytic Jacobians with respect to the point and to the
    /// intrinsic parameters.
    pub fn project_with_jacobians(&self, p: &Point3<f64>) -> Result<Projection, CameraError> {
        if p.z < MIN_DEPTH {
            return Err(CameraError::BehindCamera { depth: p.z });
        }
        let iz = 1.0 / p.z;
        let xn = Vector2::new(p.x * iz, p.y * iz);
        let (xd, d_xn, d_dist) = distort_with_jacobians(&self.distortion, &xn);
        let i = &self.intrinsics;
        let f = Matrix2::new(i.fx, 0.0, 0.0, i.fy);
        let d_norm_d_point = Matrix2x3::new(iz, 0.0, -xn.x * iz, 0.0, iz, -xn.y * iz);
        let d_point = f * d_xn * d_norm_d_point;
        let mut d_intrinsics = IntrinsicsJacobian::zeros();
        d_intrinsics[(0, 0)] = xd.x;
        d_intrinsics[(1, 1)] = xd.y;
        d_intrinsics[(0, 2)] = 1.0;
        d_intrinsics[(1, 3)] = 1.0;
        d_intrinsics
            .fixed_view_mut::<2, 5>(0, 4)
            .copy_from(&(f * d_dist));
        Ok(Projection {
            pixel: self.normalized_to_pixel(&xd),
            d_point,
            d_intrinsics,
        })
    }

    /// Removes the distortion from a normalised point by Newton's method.
    pub fn undistort_normalized(&self, xd: &Vector2<f64>) -> Result<Vector2<f64>, CameraError> {
        if self.distortion.is_zero() {
            return Ok(*xd);
        }
        let mut x = *xd;
        let mut residual = f64::INFINITY;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let (fx, jac, _) = distort_with_jacobians(&self.distortion, &x);
            let r = fx - xd;
            residual = r.norm();
            if residual < UNDISTORT_TOLERANCE {
                return Ok(x);
            }
            let step = jac.try_inverse().map(|inv| inv * r);
            match step {
                Some(s) if s.iter().all(|v| v.is_finite()) => x -= s,
                _ => break,
            }
        }
        Err(CameraError::UndistortDiverged {
            x: xd.x,
            y: xd.y,
            residual,
        })
    }

    /// The ray through a pixel, as the undistorted normalised point (x, y, 1).
    pub fn unproject(&self, pixel: &Point2<f64>) -> Result<Vector3<f64>, CameraError> {
        let xn = self.undistort_normalized(&self.pixel_to_normalized(pixel))?;
        Ok(Vector3::new(xn.x, xn.y, 1.0))
    }

    /// Removes the distortion from a pixel: the pixel an ideal pinhole camera with the same
    /// intrinsics would have seen.
    pub fn undistort_pixel(&self, pixel: &Point2<f64>) -> Result<Point2<f64>, CameraError> {
        let xn = self.undistort_normalized(&self.pixel_to_normalized(pixel))?;
        Ok(self.normalized_to_pixel(&xn))
    }
}

/// Parameter names in the order of [`CameraModel::params`], for messages.
pub const PARAM_NAMES: [&str; N_INTRINSICS] =
    ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

/// Distorted normalised point, its 2×2 Jacobian with respect to the ideal point, and its 2×5
/// Jacobian with respect to `[k1, k2, p1, p2, k3]`.
fn distort_with_jacobians(
    d: &Distortion,
    xn: &Vector2<f64>,
) -> (Vector2<f64>, Matrix2<f64>, SMatrix<f64, 2, 5>) {
    let (x, y) = (xn.x, xn.y);
    let r2 = x * x + y * y;
    let r4 = r2 * r2;
    let r6 = r4 * r2;
    let radial = 1.0 + d.k1 * r2 + d.k2 * r4 + d.k3 * r6;
    // d radial / d r2
    let dr = d.k1 + 2.0 * d.k2 * r2 + 3.0 * d.k3 * r4;
    let xd = x * radial + 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
    let cross = 2.0 * dr * x * y + 2.0 * d.p1 * x + 2.0 * d.p2 * y;
    let d_xn = Matrix2::new(
        radial + 2.0 * dr * x * x + 2.0 * d.p1 * y + 6.0 * d.p2 * x,
        cross,
        cross,
        radial + 2.0 * dr * y * y + 6.0 * d.p1 * y + 2.0 * d.p2 * x,
    );
    #[rustfmt::skip]
    let d_dist = SMatrix::<f64, 2, 5>::new(
        x * r2, x * r4, 2.0 * x * y,       r2 + 2.0 * x * x, x * r6,
        y * r2, y * r4, r2 + 2.0 * y * y,  2.0 * x * y,      y * r6,
    );
    (Vector2::new(xd, yd), d_xn, d_dist)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distorted_camera() -> CameraModel {
        CameraModel::pinhole(1280, 960, 1731.0, 1725.0, 639.5, 479.5).with_distortion(Distortion {
            k1: -0.20,
            k2: 0.05,
            p1: 0.001,
            p2: -0.0015,
            k3: 0.01,
        })
    }

    fn test_points() -> Vec<Point3<f64>> {
        vec![
            Point3::new(0.0, 0.0, 5.0),
            Point3::new(0.7, -0.4, 3.0),
            Point3::new(-1.9, 1.3, 4.5),
            Point3::new(2.5, 1.8, 6.0),
        ]
    }

    /// Central differences of a pixel-valued function of a parameter vector.
    fn numeric_jacobian<const N: usize>(
        f: impl Fn(&[f64; N]) -> Point2<f64>,
        x: [f64; N],
        h: f64,
    ) -> SMatrix<f64, 2, N> {
        let mut j = SMatrix::<f64, 2, N>::zeros();
        for k in 0..N {
            let (mut a, mut b) = (x, x);
            a[k] += h;
            b[k] -= h;
            let d = (f(&a) - f(&b)) / (2.0 * h);
            j[(0, k)] = d.x;
            j[(1, k)] = d.y;
        }
        j
    }

    #[test]
    fn point_jacobian_matches_finite_differences() {
        let cam = distorted_camera();
        for p in test_points() {
            let analytic = cam.project_with_jacobians(&p).unwrap().d_point;
            let numeric = numeric_jacobian(
                |v: &[f64; 3]| cam.project(&Point3::new(v[0], v[1], v[2])).unwrap(),
                [p.x, p.y, p.z],
                1e-6,
            );
            let err = (analytic - numeric).abs().max();
            assert!(
                err < 1e-4 * analytic.abs().max(),
                "{p}: {err}\n{analytic}\n{numeric}"
            );
        }
    }

    #[test]
    fn intrinsics_jacobian_matches_finite_differences() {
        let cam = distorted_camera();
        for p in test_points() {
            let analytic = cam.project_with_jacobians(&p).unwrap().d_intrinsics;
            let numeric = numeric_jacobian(
                |v: &[f64; N_INTRINSICS]| cam.with_params(v).project(&p).unwrap(),
                cam.params(),
                1e-7,
            );
            for (k, name) in PARAM_NAMES.iter().enumerate() {
                let scale = analytic.column(k).abs().max().max(1.0);
                let err = (analytic.column(k) - numeric.column(k)).abs().max();
                assert!(err < 1e-5 * scale, "{p} {name}: {err}");
            }
        }
    }

    #[test]
    fn undistort_inverts_distort_across_the_image() {
        let cam = distorted_camera();
        let mut worst: f64 = 0.0;
        for v in (0..cam.height).step_by(40) {
            for u in (0..cam.width).step_by(40) {
                let pixel = Point2::new(u as f64, v as f64);
                let ray = cam.unproject(&pixel).unwrap();
                let back = cam.project(&Point3::from(ray * 7.0)).unwrap();
                worst = worst.max((back - pixel).norm());
            }
        }
        assert!(worst < 1e-8, "round trip error {worst} px");
    }

    #[test]
    fn principal_point_is_a_pixel_centre_convention() {
        let cam = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
        let p = cam.project(&Point3::new(0.0, 0.0, 3.0)).unwrap();
        assert_eq!(p, Point2::new(639.5, 479.5));
        assert!(cam.contains(&Point2::new(-0.5, -0.5)));
        assert!(!cam.contains(&Point2::new(1279.6, 10.0)));
    }

    #[test]
    fn points_behind_the_camera_are_refused() {
        let cam = distorted_camera();
        assert!(matches!(
            cam.project(&Point3::new(0.0, 0.0, -1.0)),
            Err(CameraError::BehindCamera { .. })
        ));
    }

    #[test]
    fn invalid_models_name_the_parameter() {
        let mut cam = distorted_camera();
        cam.distortion.k2 = f64::NAN;
        let msg = cam.validate().unwrap_err().to_string();
        assert!(msg.contains("k2"), "{msg}");
    }
}
