//! Per-frame observations: camera c saw tag `id` of marker m at four corner pixels.
//!
//! Pixels are in the crate's convention ((0, 0) the centre of the top-left pixel), corners in
//! [`MarkerBoard::tag_corners`]'s order (AprilTag's). A [`Frame`] collects the observations of
//! all cameras at one instant; it is built from each camera's detections, matching every
//! detection to the one marker carrying its (family, id) and setting aside (and reporting) tags
//! the network does not know.
//!
//! The observation model (paper eq. 1, `Z = F(X; Y, C)`): corner k of the tag projects to
//! `π_c(T_world_c⁻¹ · T_world_m · p_k)`, p_k the corner in the marker frame (Y), π_c the
//! camera's calibrated projection (C); the residual is that minus the detected pixel, whitened
//! by σ_u in the estimator.

use digsight_vision::camera::IntrinsicsJacobian;
use digsight_vision::{CameraError, CameraModel, Detection, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Matrix2x6, Point2, Point3, SMatrix, Vector2};

use crate::graph::{Network, NetworkError, NodeId, NodeKind};
use crate::se3::point_jacobian_wrt_pose;

/// One tag seen by one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct TagObservation {
    pub camera: NodeId,
    pub marker: NodeId,
    pub tag_id: u32,
    /// Detected corners, px, in [`MarkerBoard::tag_corners`] order.
    pub corners: [Point2<f64>; 4],
    /// Their covariance, px², ordered (u₀, v₀, u₁, v₁, …), when the detector measured it (the
    /// edge-model refinement does, correlations between corners included); None: independent
    /// corners with the solve's σ_u.
    pub covariance: Option<SMatrix<f64, 8, 8>>,
}

/// A detection that matched no marker of the network (another site's tag, a false decode).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IgnoredDetection {
    pub camera: NodeId,
    pub family: TagFamily,
    pub id: u32,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    #[error(transparent)]
    Network(#[from] NetworkError),
    #[error("node {name:?} is not a camera")]
    NotACamera { name: String },
    #[error("node {name:?} is not a marker")]
    NotAMarker { name: String },
    #[error("tag {id} is not on marker {marker:?}")]
    TagNotOnMarker { marker: String, id: u32 },
    #[error("camera {camera:?} saw tag {id} with a non-finite corner")]
    NonFiniteCorner { camera: String, id: u32 },
    #[error(
        "camera {camera:?} saw tag {id} with a corner covariance that is not a finite, symmetric, \
         positive-definite 8×8 matrix"
    )]
    BadCovariance { camera: String, id: u32 },
    #[error("camera {camera:?} saw tag {id} of marker {marker:?} twice in one frame")]
    DuplicateObservation {
        camera: String,
        marker: String,
        id: u32,
    },
}

/// The observations of one instant, from any number of cameras.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Frame {
    observations: Vec<TagObservation>,
    ignored: Vec<IgnoredDetection>,
}

impl Frame {
    pub fn new() -> Self {
        Self::default()
    }

    /// A frame holding one camera's detections; see [`Frame::add_detections`].
    pub fn from_detections(
        net: &Network,
        camera: NodeId,
        detections: &[Detection],
    ) -> Result<Self, ObservationError> {
        let mut frame = Frame::new();
        frame.add_detections(net, camera, detections)?;
        Ok(frame)
    }

    /// Adds one camera's detections: each is matched by (family, id) to the marker carrying
    /// that tag; detections of tags no marker carries are recorded in [`Frame::ignored`].
    /// Returns how many were matched. On error the frame is left unchanged.
    ///
    /// Two detections of one tag by one camera are an error: one of them is false and there is
    /// no telling which (the same rule as [`crate::estimate_marker_pose`]).
    pub fn add_detections(
        &mut self,
        net: &Network,
        camera: NodeId,
        detections: &[Detection],
    ) -> Result<usize, ObservationError> {
        camera_of(net, camera)?;
        let before = (self.observations.len(), self.ignored.len());
        for d in detections {
            let result = match net.marker_with_tag(d.family, d.id) {
                Some(marker) => self.push(
                    net,
                    TagObservation {
                        camera,
                        marker,
                        tag_id: d.id,
                        corners: d.corners,
                        covariance: d.corner_covariance,
                    },
                ),
                None => {
                    self.ignored.push(IgnoredDetection {
                        camera,
                        family: d.family,
                        id: d.id,
                    });
                    Ok(())
                }
            };
            if let Err(e) = result {
                self.observations.truncate(before.0);
                self.ignored.truncate(before.1);
                return Err(e);
            }
        }
        Ok(self.observations.len() - before.0)
    }

    /// Adds one observation, checking that it names a camera, a marker and a tag of that
    /// marker, that its corners are finite and that the camera has not seen that tag already.
    pub fn push(&mut self, net: &Network, obs: TagObservation) -> Result<(), ObservationError> {
        let (_, board) = check(net, &obs)?;
        if board.tag(obs.tag_id).is_none() {
            return Err(ObservationError::TagNotOnMarker {
                marker: net.node(obs.marker)?.name.clone(),
                id: obs.tag_id,
            });
        }
        if !obs
            .corners
            .iter()
            .all(|c| c.x.is_finite() && c.y.is_finite())
        {
            return Err(ObservationError::NonFiniteCorner {
                camera: net.node(obs.camera)?.name.clone(),
                id: obs.tag_id,
            });
        }
        if let Some(c) = &obs.covariance
            && whitening_of(c).is_none()
        {
            return Err(ObservationError::BadCovariance {
                camera: net.node(obs.camera)?.name.clone(),
                id: obs.tag_id,
            });
        }
        if self
            .observations
            .iter()
            .any(|o| o.camera == obs.camera && o.marker == obs.marker && o.tag_id == obs.tag_id)
        {
            return Err(ObservationError::DuplicateObservation {
                camera: net.node(obs.camera)?.name.clone(),
                marker: net.node(obs.marker)?.name.clone(),
                id: obs.tag_id,
            });
        }
        self.observations.push(obs);
        Ok(())
    }

    pub fn observations(&self) -> &[TagObservation] {
        &self.observations
    }

    /// Detections that matched no marker, in the order they were added.
    pub fn ignored(&self) -> &[IgnoredDetection] {
        &self.ignored
    }

    pub fn is_empty(&self) -> bool {
        self.observations.is_empty()
    }
}

fn camera_of(net: &Network, id: NodeId) -> Result<&CameraModel, ObservationError> {
    let node = net.node(id)?;
    match &node.kind {
        NodeKind::Camera(c) => Ok(c),
        _ => Err(ObservationError::NotACamera {
            name: node.name.clone(),
        }),
    }
}

fn marker_of(net: &Network, id: NodeId) -> Result<&MarkerBoard, ObservationError> {
    let node = net.node(id)?;
    match &node.kind {
        NodeKind::Marker(m) => Ok(m),
        _ => Err(ObservationError::NotAMarker {
            name: node.name.clone(),
        }),
    }
}

/// The camera model and board an observation refers to, checking both belong to `net`.
pub(crate) fn check<'a>(
    net: &'a Network,
    obs: &TagObservation,
) -> Result<(&'a CameraModel, &'a MarkerBoard), ObservationError> {
    Ok((camera_of(net, obs.camera)?, marker_of(net, obs.marker)?))
}

/// An observation with its camera model, marker points and node indices looked up, as the
/// estimator uses it.
#[derive(Debug, Clone)]
pub(crate) struct Resolved<'a> {
    pub camera: usize,
    pub marker: usize,
    pub tag_id: u32,
    pub model: &'a CameraModel,
    pub points: [Point3<f64>; 4],
    pub pixels: [Point2<f64>; 4],
    /// L⁻¹ for the corners' covariance L·Lᵀ, if the observation carries one.
    pub whitening: Option<SMatrix<f64, 8, 8>>,
}

impl Resolved<'_> {
    /// The matrix that turns the 8 stacked corner residuals into independent unit-variance ones.
    pub fn whiten(&self, sigma_u: f64) -> SMatrix<f64, 8, 8> {
        self.whitening
            .unwrap_or_else(|| SMatrix::<f64, 8, 8>::identity() / sigma_u)
    }
}

/// L⁻¹ of a covariance's Cholesky factor, or None if it is not a proper covariance.
pub(crate) fn whitening_of(c: &SMatrix<f64, 8, 8>) -> Option<SMatrix<f64, 8, 8>> {
    let symmetric = (c - c.transpose()).abs().max() <= 1e-9 * c.abs().max();
    if !c.iter().all(|v| v.is_finite()) || !symmetric {
        return None;
    }
    let l = c.cholesky()?.l();
    l.solve_lower_triangular(&SMatrix::<f64, 8, 8>::identity())
}

/// Looks up every observation of a frame in the network (re-checking what [`Frame::push`]
/// checked, since the frame may have been built against another network).
pub(crate) fn resolve<'a>(
    net: &'a Network,
    frame: &Frame,
) -> Result<Vec<Resolved<'a>>, ObservationError> {
    frame
        .observations()
        .iter()
        .map(|obs| {
            let (model, board) = check(net, obs)?;
            let points =
                board
                    .corners_of(obs.tag_id)
                    .ok_or_else(|| ObservationError::TagNotOnMarker {
                        marker: net.name_of(obs.marker.index()).into(),
                        id: obs.tag_id,
                    })?;
            Ok(Resolved {
                camera: obs.camera.index(),
                marker: obs.marker.index(),
                tag_id: obs.tag_id,
                model,
                points,
                pixels: obs.corners,
                whitening: obs.covariance.as_ref().and_then(whitening_of),
            })
        })
        .collect()
}

/// One corner's residual `π_c(T_w_c⁻¹ · T_w_m · p) − z` (px) and its 2×6 Jacobian with respect
/// to the left perturbation `T_w_m ← exp(δ) T_w_m` of the marker's pose; the Jacobian with
/// respect to the camera's left perturbation is its negative.
///
/// Why: with `p_w = T_w_m p`, perturbing the marker moves p_w by `[−[p_w]×, I] δ`, and
/// perturbing the camera by the same δ moves the camera, which in the camera frame is the
/// opposite motion of the point. `w` is any frame the two poses share (the estimator's working
/// frame).
pub(crate) fn corner_residual(
    camera: &CameraModel,
    t_w_c: &Isometry3<f64>,
    t_w_m: &Isometry3<f64>,
    p_marker: &Point3<f64>,
    pixel: &Point2<f64>,
) -> Result<(Vector2<f64>, Matrix2x6<f64>), CameraError> {
    let p_w = t_w_m * p_marker;
    let p_c = t_w_c.inverse_transform_point(&p_w);
    let projection = camera.project_with_jacobians(&p_c)?;
    let r_c_w = t_w_c.rotation.inverse().to_rotation_matrix().into_inner();
    let jacobian = projection.d_point * r_c_w * point_jacobian_wrt_pose(&p_w);
    Ok((projection.pixel - pixel, jacobian))
}

/// One corner's Jacobians: with respect to the marker's left perturbation (as
/// [`corner_residual`]) and with respect to the camera's intrinsics
/// `[fx, fy, cx, cy, k1, k2, p1, p2, k3]` (for the calibration term).
pub(crate) fn corner_jacobians(
    camera: &CameraModel,
    t_w_c: &Isometry3<f64>,
    t_w_m: &Isometry3<f64>,
    p_marker: &Point3<f64>,
) -> Result<(Matrix2x6<f64>, IntrinsicsJacobian), CameraError> {
    let p_w = t_w_m * p_marker;
    let p_c = t_w_c.inverse_transform_point(&p_w);
    let projection = camera.project_with_jacobians(&p_c)?;
    let r_c_w = t_w_c.rotation.inverse().to_rotation_matrix().into_inner();
    let jacobian = projection.d_point * r_c_w * point_jacobian_wrt_pose(&p_w);
    Ok((jacobian, projection.d_intrinsics))
}

/// The residual alone, for evaluating a cost.
pub(crate) fn corner_error(
    camera: &CameraModel,
    t_w_c: &Isometry3<f64>,
    t_w_m: &Isometry3<f64>,
    p_marker: &Point3<f64>,
    pixel: &Point2<f64>,
) -> Result<Vector2<f64>, CameraError> {
    let p_c = t_w_c.inverse_transform_point(&(t_w_m * p_marker));
    Ok(camera.project(&p_c)? - pixel)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::retract_left;
    use digsight_vision::Distortion;
    use nalgebra::{Translation3, UnitQuaternion, Vector6};

    fn distorted() -> CameraModel {
        CameraModel::pinhole(1280, 960, 1731.0, 1725.0, 639.5, 479.5).with_distortion(Distortion {
            k1: -0.2,
            k2: 0.05,
            p1: 0.001,
            ..Distortion::default()
        })
    }

    #[test]
    fn corner_jacobians_match_finite_differences_for_both_poses() {
        let cam = distorted();
        // A camera at 2.5 m looking roughly north, a marker 6 m away turned towards it: both
        // poses far from the identity so every term of the Jacobian is exercised.
        let t_w_c = Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 2.5),
            UnitQuaternion::from_euler_angles(-1.75, 0.05, 0.1),
        );
        let t_w_m = Isometry3::from_parts(
            Translation3::new(0.9, 6.0, 1.2),
            UnitQuaternion::from_euler_angles(-1.4, 0.3, 0.2),
        );
        let board = MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.1, 0);
        let pixel = Point2::new(600.0, 500.0);
        for tag in board.tags() {
            for p in board.tag_corners(&tag) {
                let (_, j_m) = corner_residual(&cam, &t_w_c, &t_w_m, &p, &pixel).unwrap();
                let h = 1e-7;
                let mut num_m = Matrix2x6::zeros();
                let mut num_c = Matrix2x6::zeros();
                for k in 0..6 {
                    let mut e = Vector6::zeros();
                    e[k] = h;
                    let f = |c: &Isometry3<f64>, m: &Isometry3<f64>| {
                        corner_error(&cam, c, m, &p, &pixel).unwrap()
                    };
                    num_m.set_column(
                        k,
                        &((f(&t_w_c, &retract_left(&t_w_m, &e))
                            - f(&t_w_c, &retract_left(&t_w_m, &-e)))
                            / (2.0 * h)),
                    );
                    num_c.set_column(
                        k,
                        &((f(&retract_left(&t_w_c, &e), &t_w_m)
                            - f(&retract_left(&t_w_c, &-e), &t_w_m))
                            / (2.0 * h)),
                    );
                }
                let scale = j_m.abs().max();
                let err_m = (j_m - num_m).abs().max();
                let err_c = (-j_m - num_c).abs().max();
                assert!(
                    err_m < 1e-6 * scale && err_c < 1e-6 * scale,
                    "{err_m:e} {err_c:e} of {scale}\n{j_m}{num_m}"
                );
            }
        }
    }

    fn network() -> (Network, NodeId, NodeId) {
        let mut net = Network::new();
        let cam = net
            .add_camera(
                "bench",
                CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5),
            )
            .unwrap();
        let m = net
            .add_marker(
                "benchmark",
                MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.1, 0),
            )
            .unwrap();
        (net, cam, m)
    }

    fn detection(family: TagFamily, id: u32) -> Detection {
        Detection {
            family,
            id,
            hamming: 0,
            decision_margin: 50.0,
            center: Point2::new(10.0, 10.0),
            corners: [Point2::new(1.0, 2.0); 4],
            corner_covariance: None,
            corner_standing_covariance: None,
        }
    }

    #[test]
    fn detections_are_matched_by_family_and_id_and_strangers_reported() {
        let (net, cam, m) = network();
        let dets = [
            detection(TagFamily::Tag36h11, 2),
            detection(TagFamily::Tag36h11, 77),
            detection(TagFamily::Tag16h5, 1),
            detection(TagFamily::Tag36h11, 0),
        ];
        let frame = Frame::from_detections(&net, cam, &dets).unwrap();
        let seen: Vec<_> = frame
            .observations()
            .iter()
            .map(|o| (o.marker, o.tag_id))
            .collect();
        assert_eq!(seen, vec![(m, 2), (m, 0)]);
        assert_eq!(
            frame.ignored(),
            &[
                IgnoredDetection {
                    camera: cam,
                    family: TagFamily::Tag36h11,
                    id: 77
                },
                IgnoredDetection {
                    camera: cam,
                    family: TagFamily::Tag16h5,
                    id: 1
                }
            ]
        );
    }

    #[test]
    fn bad_observations_are_refused_and_leave_the_frame_unchanged() {
        let (net, cam, m) = network();
        assert_eq!(
            Frame::from_detections(&net, m, &[]),
            Err(ObservationError::NotACamera {
                name: "benchmark".into()
            })
        );
        let mut frame =
            Frame::from_detections(&net, cam, &[detection(TagFamily::Tag36h11, 1)]).unwrap();
        let before = frame.clone();
        let mut nan = detection(TagFamily::Tag36h11, 3);
        nan.corners[1].y = f64::NAN;
        assert_eq!(
            frame.add_detections(&net, cam, &[detection(TagFamily::Tag36h11, 2), nan]),
            Err(ObservationError::NonFiniteCorner {
                camera: "bench".into(),
                id: 3
            })
        );
        assert_eq!(frame, before);
        assert_eq!(
            frame.add_detections(&net, cam, &[detection(TagFamily::Tag36h11, 1)]),
            Err(ObservationError::DuplicateObservation {
                camera: "bench".into(),
                marker: "benchmark".into(),
                id: 1
            })
        );
        let obs = TagObservation {
            camera: cam,
            marker: m,
            tag_id: 9,
            corners: [Point2::origin(); 4],
            covariance: None,
        };
        assert_eq!(
            frame.push(&net, obs.clone()),
            Err(ObservationError::TagNotOnMarker {
                marker: "benchmark".into(),
                id: 9
            })
        );
        assert_eq!(
            frame.push(
                &net,
                TagObservation {
                    marker: cam,
                    ..obs.clone()
                }
            ),
            Err(ObservationError::NotAMarker {
                name: "bench".into()
            })
        );
        // A camera of another network (with the same layout, so the index exists here too).
        let (_other, other_cam, _) = network();
        assert!(matches!(
            frame.push(
                &net,
                TagObservation {
                    camera: other_cam,
                    ..obs
                }
            ),
            Err(ObservationError::Network(NetworkError::UnknownNode { .. }))
        ));
    }
}
