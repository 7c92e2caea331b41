//! Synthetic views shared by the unit tests: the paper's camera, marker poses, projected and
//! noisy corners, and a seeded Gaussian.

use digsight_vision::{CameraModel, Detection, MarkerBoard};
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Standard normal samples by Box–Muller from a seeded generator (rand_distr is not a dependency
/// of this crate, and this is all we need of it).
pub struct Gaussian {
    rng: StdRng,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Gaussian {
            rng: StdRng::seed_from_u64(seed),
        }
    }

    pub fn sample(&mut self) -> f64 {
        // 1 − U is in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.rng.random::<f64>();
        let u2 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    pub fn vector2(&mut self) -> Vector2<f64> {
        Vector2::new(self.sample(), self.sample())
    }
}

/// The paper's 1280×960 camera, f = 1731 px.
pub fn camera() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5)
}

/// `T_camera_marker` for a marker whose origin is at `position` in the camera frame, turned by
/// `tilt_x` then `tilt_y` (radians) away from facing the camera squarely. Facing squarely means
/// marker axes = camera axes: x right, y down, z away from the camera into the board.
pub fn marker_pose(tilt_x: f64, tilt_y: f64, roll: f64, position: Vector3<f64>) -> Isometry3<f64> {
    let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt_y)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt_x);
    Isometry3::from_parts(Translation3::from(position), r)
}

/// Detections of every tag of a board, with Gaussian pixel noise of `sigma` px on each corner.
pub fn detect(
    camera: &CameraModel,
    board: &MarkerBoard,
    t_camera_marker: &Isometry3<f64>,
    sigma: f64,
    noise: &mut Gaussian,
) -> Vec<Detection> {
    board
        .tags()
        .map(|tag| {
            let corners = board.tag_corners(&tag).map(|c| {
                camera.project(&(t_camera_marker * c)).expect("in front") + noise.vector2() * sigma
            });
            let center = camera
                .project(&(t_camera_marker * tag.centre))
                .expect("in front");
            Detection {
                family: board.family,
                id: tag.id,
                hamming: 0,
                decision_margin: 100.0,
                center,
                corners,
                corner_covariance: None,
                corner_standing_covariance: None,
            }
        })
        .collect()
}

/// Noise-free normalised image points of plane points.
pub fn normalised_view(
    t_camera_marker: &Isometry3<f64>,
    plane: &[Point2<f64>],
) -> Vec<Point2<f64>> {
    plane
        .iter()
        .map(|p| {
            let x = t_camera_marker * nalgebra::Point3::new(p.x, p.y, 0.0);
            Point2::new(x.x / x.z, x.y / x.z)
        })
        .collect()
}

/// Chi-square quantile by the Wilson–Hilferty cube-root approximation (relative error ~1e-4 for
/// hundreds of degrees of freedom, ample for a test band).
pub fn chi_square_quantile(dof: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * dof);
    dof * (1.0 - a + z * a.sqrt()).powi(3)
}
