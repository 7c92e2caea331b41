//! Prediction of the covariance a planned layout can give, without images (paper 3.3.2).
//!
//! "Evaluating the Jacobian matrix J of F at that X, and then applying equation (3)": given the
//! network, the true pose of every group and which cameras see which tags, the corners are
//! projected noise-free, J is formed at the truth exactly as the bundle adjustment forms it at
//! its solution, and `P = (Jᵀ P_Z⁻¹ J)⁻¹` — constraints contributing their covariance — is the
//! covariance a solve of that frame would report (the best the layout can give at σ_u). It
//! drives the layout planner.
//!
//! Which tags are seen: listed (camera, marker) pairs (every tag of the marker), or
//! automatically every (camera, tag) for which the tag's four corners are in front of the camera
//! and project inside the image, and the tag faces the camera (the camera is on the printed side
//! of the board, `t·n > 0` with t the tag centre and n the board's z axis in the camera frame).
//! Auto does not model detectability (a tag a few pixels wide, motion blur, occlusion): that is
//! the detector's business, and a planner should add its own minimum size.

use nalgebra::{Isometry3, Matrix3, Matrix6, Point2, Point3, Translation3, Vector3};

use crate::bundle_adjustment::{
    ObservationStatus, Problem, SolveError, calibration_term, centroid, reachable,
};
use crate::covariance::{Estimate, invert_information};
use crate::graph::{EXACT_LOOP_TOLERANCE, Network, NetworkError, NodeId, NodeKind};
use crate::observation::Resolved;
use crate::se3::local_left;

/// Which (camera, tag) pairs observe each other.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Pairs {
    /// Every tag in front of, inside the image of, and facing a camera (module docs).
    #[default]
    Auto,
    /// These (camera, marker) pairs, every tag of the marker.
    Listed(Vec<(NodeId, NodeId)>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct PredictSettings {
    pub sigma_u_px: f64,
    pub pairs: Pairs,
    /// Include the calibration's uncertainty, as [`crate::SolveSettings::calibration_covariance`].
    pub calibration_covariance: bool,
}

impl Default for PredictSettings {
    fn default() -> Self {
        PredictSettings {
            sigma_u_px: crate::bundle_adjustment::DEFAULT_SIGMA_U_PX,
            pairs: Pairs::Auto,
            calibration_covariance: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PredictError {
    #[error("sigma_u_px = {0} must be positive and finite")]
    InvalidSigma(f64),
    #[error(transparent)]
    Network(#[from] NetworkError),
    #[error("the true pose of {node:?} is not finite")]
    NonFinitePose { node: String },
    #[error(
        "the true pose of {node:?} contradicts another given for its rigid group \
         ({rotation_rad:e} rad, {translation_m:e} m apart)"
    )]
    InconsistentTruth {
        node: String,
        rotation_rad: f64,
        translation_m: f64,
    },
    #[error("no true pose was given for the rigid group of {node:?}")]
    NoTruth { node: String },
    #[error("node {name:?} is not a camera")]
    NotACamera { name: String },
    #[error("node {name:?} is not a marker")]
    NotAMarker { name: String },
    #[error("tag {tag} of marker {marker:?} is behind camera {camera:?}")]
    BehindCamera {
        camera: String,
        marker: String,
        tag: u32,
    },
    #[error(
        "the layout does not determine the pose of the rigid group(s) rooted at {groups:?} \
         (singular information matrix)"
    )]
    Singular { groups: Vec<String> },
}

/// One (camera, tag) the prediction assumed seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PredictedObservation {
    pub camera: NodeId,
    pub marker: NodeId,
    pub tag_id: u32,
}

/// The result of [`predict`].
#[derive(Debug, Clone)]
pub struct Prediction {
    estimate: Estimate,
    observations: Vec<PredictedObservation>,
    unobserved: Vec<NodeId>,
}

impl Prediction {
    /// The true `T_world_node` (as given or implied by the exact constraints).
    pub fn pose(&self, node: NodeId) -> Option<Isometry3<f64>> {
        self.estimate.pose(node)
    }

    /// Predicted 6×6 covariance of `T_world_node` (world left perturbation).
    pub fn covariance(&self, node: NodeId) -> Option<Matrix6<f64>> {
        self.estimate.covariance(node)
    }

    /// World position and predicted 3×3 covariance of a point fixed on a node.
    pub fn point(&self, node: NodeId, p_node: &Point3<f64>) -> Option<(Point3<f64>, Matrix3<f64>)> {
        self.estimate.point(node, p_node)
    }

    /// Predicted 1σ of a node-fixed point along a direction (e.g. `Vector3::z()`).
    pub fn sigma_along(
        &self,
        node: NodeId,
        p_node: &Point3<f64>,
        direction: &Vector3<f64>,
    ) -> Option<f64> {
        self.estimate.sigma_along(node, p_node, direction)
    }

    /// Largest predicted 1σ of a node-fixed point and its direction.
    pub fn largest_uncertainty(
        &self,
        node: NodeId,
        p_node: &Point3<f64>,
    ) -> Option<(f64, Vector3<f64>)> {
        self.estimate.largest_uncertainty(node, p_node)
    }

    pub fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    /// The (camera, tag) pairs assumed seen.
    pub fn observations(&self) -> &[PredictedObservation] {
        &self.observations
    }

    /// Nodes whose groups the layout does not connect to the world (or that had no truth).
    pub fn unobserved(&self) -> &[NodeId] {
        &self.unobserved
    }
}

/// The covariance a solve would give for this layout at σ_u; see the module documentation.
/// `truth` holds `T_world_node` for at least one node of every group to be predicted; several
/// nodes of one group must agree (to [`EXACT_LOOP_TOLERANCE`]); groups without truth are
/// unobserved.
pub fn predict(
    net: &Network,
    truth: &[(NodeId, Isometry3<f64>)],
    settings: &PredictSettings,
) -> Result<Prediction, PredictError> {
    let sigma = settings.sigma_u_px;
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(PredictError::InvalidSigma(sigma));
    }
    let n = net.node_count();
    let mut poses: Vec<Option<Isometry3<f64>>> = vec![None; n];
    poses[0] = Some(Isometry3::identity());
    for (node, t_world_node) in truth {
        let i = net.check(*node)?;
        let finite = t_world_node
            .translation
            .vector
            .iter()
            .all(|v| v.is_finite())
            && t_world_node.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(PredictError::NonFinitePose {
                node: net.name_of(i).into(),
            });
        }
        let r = net.root_of(i);
        let t_world_root = t_world_node * net.t_root(i).inverse();
        match poses[r] {
            None => poses[r] = Some(t_world_root),
            Some(existing) => {
                let d = local_left(&existing, &t_world_root);
                let (rotation_rad, translation_m) = (
                    d.fixed_rows::<3>(0).norm(),
                    (t_world_root.translation.vector - existing.translation.vector).norm(),
                );
                if rotation_rad > EXACT_LOOP_TOLERANCE || translation_m > EXACT_LOOP_TOLERANCE {
                    return Err(PredictError::InconsistentTruth {
                        node: net.name_of(i).into(),
                        rotation_rad,
                        translation_m,
                    });
                }
            }
        }
    }
    let pose_of = |i: usize| poses[net.root_of(i)].map(|p| p * net.t_root(i));

    let mut obs: Vec<Resolved> = Vec::new();
    match &settings.pairs {
        Pairs::Auto => {
            for c in 0..n {
                let NodeKind::Camera(model) = net.kind_of(c) else {
                    continue;
                };
                let Some(t_w_c) = pose_of(c) else { continue };
                for m in 0..n {
                    let NodeKind::Marker(board) = net.kind_of(m) else {
                        continue;
                    };
                    if net.root_of(m) == net.root_of(c) {
                        continue;
                    }
                    let Some(t_w_m) = pose_of(m) else { continue };
                    let t_c_m = t_w_c.inverse() * t_w_m;
                    let normal = t_c_m.rotation * Vector3::z();
                    for tag in board.tags() {
                        let centre = t_c_m * tag.centre;
                        if centre.coords.dot(&normal) <= 0.0 {
                            continue;
                        }
                        let points = board.tag_corners(&tag);
                        let pixels: Option<Vec<Point2<f64>>> = points
                            .iter()
                            .map(|p| {
                                model
                                    .project(&(t_c_m * p))
                                    .ok()
                                    .filter(|u| model.contains(u))
                            })
                            .collect();
                        let Some(pixels) = pixels else { continue };
                        obs.push(Resolved {
                            camera: c,
                            marker: m,
                            tag_id: tag.id,
                            model,
                            points,
                            pixels: [pixels[0], pixels[1], pixels[2], pixels[3]],
                            whitening: None,
                        });
                    }
                }
            }
        }
        Pairs::Listed(pairs) => {
            for (camera, marker) in pairs {
                let (c, m) = (net.check(*camera)?, net.check(*marker)?);
                let NodeKind::Camera(model) = net.kind_of(c) else {
                    return Err(PredictError::NotACamera {
                        name: net.name_of(c).into(),
                    });
                };
                let NodeKind::Marker(board) = net.kind_of(m) else {
                    return Err(PredictError::NotAMarker {
                        name: net.name_of(m).into(),
                    });
                };
                let no_truth = |i: usize| PredictError::NoTruth {
                    node: net.name_of(i).into(),
                };
                let t_w_c = pose_of(c).ok_or_else(|| no_truth(c))?;
                let t_w_m = pose_of(m).ok_or_else(|| no_truth(m))?;
                let t_c_m = t_w_c.inverse() * t_w_m;
                for tag in board.tags() {
                    let points = board.tag_corners(&tag);
                    let mut pixels = [Point2::origin(); 4];
                    for (u, p) in pixels.iter_mut().zip(&points) {
                        *u = model.project(&(t_c_m * p)).map_err(|_| {
                            PredictError::BehindCamera {
                                camera: net.name_of(c).into(),
                                marker: net.name_of(m).into(),
                                tag: tag.id,
                            }
                        })?;
                    }
                    obs.push(Resolved {
                        camera: c,
                        marker: m,
                        tag_id: tag.id,
                        model,
                        points,
                        pixels,
                        whitening: None,
                    });
                }
            }
        }
    }

    // Only groups the layout connects to the world are determined.
    let mut edges: Vec<(usize, usize)> = obs
        .iter()
        .map(|o| (net.root_of(o.camera), net.root_of(o.marker)))
        .collect();
    edges.extend(
        net.constraints()
            .iter()
            .filter(|c| c.covariance.is_some())
            .map(|c| (net.root_of(c.a.index()), net.root_of(c.b.index()))),
    );
    let reached = reachable(n, &edges, |g| poses[g].is_some());
    for (g, pose) in poses.iter_mut().enumerate() {
        if !reached[g] {
            *pose = None;
        }
    }
    let offset = centroid(net, &poses);
    let to_work = Translation3::from(-offset);
    let poses: Vec<Option<Isometry3<f64>>> = poses.iter().map(|p| p.map(|t| to_work * t)).collect();
    let status = vec![ObservationStatus::Inlier; obs.len()];
    let problem = Problem::new(net, &obs, &status, &poses, sigma);
    // Residuals are zero by construction; only J matters, and the loss is least squares.
    let information = problem
        .linearise(&poses, &crate::robust::Loss::Squared)
        .map_err(|_| PredictError::Singular {
            groups: problem.variable_names(),
        })?;
    let covariance = invert_information(&information.h).ok_or_else(|| PredictError::Singular {
        groups: problem.variable_names(),
    })?;
    let calibration = if settings.calibration_covariance {
        calibration_term(&problem, &poses, &covariance).map_err(|e| match e {
            SolveError::Calibration(e) => PredictError::Network(e),
            _ => PredictError::Singular {
                groups: problem.variable_names(),
            },
        })?
    } else {
        None
    };
    let observations = obs
        .iter()
        .filter(|o| {
            poses[net.root_of(o.camera)].is_some() && poses[net.root_of(o.marker)].is_some()
        })
        .map(|o| PredictedObservation {
            camera: net.id(o.camera),
            marker: net.id(o.marker),
            tag_id: o.tag_id,
        })
        .collect();
    let unobserved = (0..n)
        .filter(|&i| poses[net.root_of(i)].is_none())
        .map(|i| net.id(i))
        .collect();
    Ok(Prediction {
        estimate: Estimate::new(
            net,
            offset,
            poses,
            problem.var_of_root.clone(),
            covariance,
            calibration,
        ),
        observations,
        unobserved,
    })
}
