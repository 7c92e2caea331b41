//! The camera-marker network (paper section 3.1.1): nodes, known-pose constraints between them,
//! and the rigid groups the exact constraints make.
//!
//! - **Nodes** are coordinate frames: the world (project frame, always node 0, named "world"),
//!   cameras (with their intrinsics), markers (with their board layout) and plain rigid bodies
//!   (a "cab" for a camera cluster, the excavator's "stick"). Names are unique. Tag ids are unique
//!   per family across all markers, so a detection names exactly one marker.
//! - **Constraints** are known relative poses `T_a_b`, either exact (`None`: e.g. a camera's
//!   calibrated pose in the cab when its uncertainty is negligible) or with a 6×6 covariance in
//!   the crate's convention (left perturbation, in frame a, (rotation, translation); see
//!   [`crate::se3`]): `T_a_b,true = exp(δ) · T_a_b,measured`, δ ~ N(0, P).
//! - **Rigid groups**: nodes joined by exact constraints move as one body. They are kept by
//!   union-find as constraints are added, each node storing its pose in its group's root frame.
//!   The group containing the world is fixed; every other group is one SE(3) unknown
//!   `T_world_group` of the estimator. A constraint with a covariance joins two groups as a
//!   residual (and acts as a prior: a surveyed marker with a covariance becomes a variable whose
//!   prior is its survey).
//!
//! The constraint residual (`constraint_residual`) is the left error of the predicted
//! relative pose with respect to the measured one, `r = log(T_a_b(X) · T_a_b,measured⁻¹)` with
//! `T_a_b(X) = T_world_a⁻¹ · T_world_b`: the same convention as the covariance, so `rᵀ P⁻¹ r` is
//! the constraint's χ².

use std::collections::HashMap;
use std::sync::atomic::{AtomicU32, Ordering};

use digsight_vision::camera::N_INTRINSICS;
use digsight_vision::{CameraError, CameraModel, MarkerBoard, MarkerError, TagFamily};
use nalgebra::{DMatrix, Isometry3, Matrix6, SMatrix, Vector6};

use crate::se3::{adjoint, left_jacobian_se3_inv, local_left, log_se3};

/// Exact constraints that close a loop must agree to this (rad, and m): a micro-radian and a
/// micrometre are far below any calibration's or survey's uncertainty, yet above the rounding of
/// poses printed with 9 or more digits. Two exact constraints that disagree by more contradict
/// each other, and silently keeping one would hide a configuration error.
pub const EXACT_LOOP_TOLERANCE: f64 = 1e-6;

/// A constraint covariance must be symmetric to this, relative to its largest entry: covariances
/// computed as `A P Aᵀ` in double precision are symmetric to ~1e-16, files to their digits.
pub const SYMMETRY_TOLERANCE: f64 = 1e-9;

/// A rotation's quaternion must have unit norm to this.
pub const UNIT_TOLERANCE: f64 = 1e-9;

/// Hands out a serial per network so that a [`NodeId`] from one network is refused by another.
static NEXT_SERIAL: AtomicU32 = AtomicU32::new(0);

/// A node of one network. Copyable and cheap; only valid with the network that made it (and its
/// clones).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId {
    pub(crate) serial: u32,
    index: u32,
}

impl NodeId {
    /// The node's position in its network's node list (0 is the world).
    pub fn index(&self) -> usize {
        self.index as usize
    }
}

/// A constraint of one network, in the order they were added.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ConstraintId(pub(crate) usize);

impl ConstraintId {
    pub fn index(&self) -> usize {
        self.0
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum NodeKind {
    World,
    Camera(CameraModel),
    Marker(MarkerBoard),
    /// A rigid body with no sensor of its own: it carries cameras or markers by constraints.
    Body,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub name: String,
    pub kind: NodeKind,
}

/// A known relative pose `T_a_b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Constraint {
    pub a: NodeId,
    pub b: NodeId,
    pub t_a_b: Isometry3<f64>,
    /// Left-perturbation covariance in frame a, (rotation, translation); `None` = exact.
    pub covariance: Option<Matrix6<f64>>,
    /// For an exact constraint that is a calibration (a camera's pose in its cluster, the stick
    /// marker's pose on the stick, a surveyed marker): the calibration's covariance, same
    /// convention. The estimator holds the constraint exact and adds this uncertainty to its
    /// result ([`crate::calibration_covariance`]).
    pub calibration: Option<Matrix6<f64>>,
    /// `L⁻¹` for the covariance's Cholesky factor `P = L Lᵀ`: `‖L⁻¹ r‖² = rᵀ P⁻¹ r`.
    pub(crate) sqrt_information: Option<Matrix6<f64>>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NetworkError {
    #[error("a node is already named {name:?}")]
    DuplicateName { name: String },
    #[error("a node name must not be empty")]
    EmptyName,
    #[error("node #{index} is not a node of this network")]
    UnknownNode { index: usize },
    #[error("no node is named {name:?}")]
    UnknownName { name: String },
    #[error("camera {name:?}: {source}")]
    InvalidCamera { name: String, source: CameraError },
    #[error("marker {name:?}: {source}")]
    InvalidBoard { name: String, source: MarkerError },
    #[error("{family} tag {id} is on both marker {first:?} and marker {second:?}")]
    DuplicateTag {
        family: TagFamily,
        id: u32,
        first: String,
        second: String,
    },
    #[error("a constraint between {node:?} and itself")]
    SelfConstraint { node: String },
    #[error("the pose of {b:?} in {a:?} is not finite")]
    NonFinitePose { a: String, b: String },
    #[error("the pose of {b:?} in {a:?} has a rotation quaternion of norm {norm}, not 1")]
    NonUnitRotation { a: String, b: String, norm: f64 },
    #[error("the covariance of {b:?} in {a:?} is not finite")]
    NonFiniteCovariance { a: String, b: String },
    #[error("the covariance of {b:?} in {a:?} is not symmetric (asymmetry {asymmetry:e})")]
    NotSymmetric {
        a: String,
        b: String,
        asymmetry: f64,
    },
    #[error("the covariance of {b:?} in {a:?} is not positive definite")]
    NotPositiveDefinite { a: String, b: String },
    #[error(
        "the calibrated pose of {b:?} in {a:?} would close a loop of exact constraints: a \
         calibration's uncertainty needs one side that it moves"
    )]
    CalibratedLoop { a: String, b: String },
    #[error("the calibration covariance of {b:?} in {a:?} is {why}")]
    InvalidCalibrationCovariance { a: String, b: String, why: String },
    #[error("the intrinsics covariance of camera {camera:?} is {why}")]
    InvalidIntrinsicsCovariance { camera: String, why: String },
    #[error("{name:?} is not a camera")]
    NotACamera { name: String },
    #[error(
        "the exact pose of {b:?} in {a:?} contradicts the exact constraints already joining them \
         ({rotation_rad:e} rad, {translation_m:e} m apart)"
    )]
    InconsistentExactLoop {
        a: String,
        b: String,
        rotation_rad: f64,
        translation_m: f64,
    },
}

/// The camera-marker network. See the module documentation.
#[derive(Debug, Clone)]
pub struct Network {
    serial: u32,
    nodes: Vec<Node>,
    /// Union-find kept flat: the root (lowest index, the world for the world's group) of each
    /// node's rigid group, and the node's pose in the root's frame.
    root: Vec<usize>,
    t_root_node: Vec<Isometry3<f64>>,
    constraints: Vec<Constraint>,
    tags: HashMap<(TagFamily, u32), usize>,
    /// Per node: the covariance of a camera's intrinsics `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`,
    /// part of the calibration C ([`crate::calibration_covariance`]).
    intrinsics_covariance: Vec<Option<SMatrix<f64, N_INTRINSICS, N_INTRINSICS>>>,
}

impl Default for Network {
    fn default() -> Self {
        Self::new()
    }
}

impl Network {
    /// A network holding only the world.
    pub fn new() -> Self {
        Network {
            serial: NEXT_SERIAL.fetch_add(1, Ordering::Relaxed),
            nodes: vec![Node {
                name: "world".into(),
                kind: NodeKind::World,
            }],
            root: vec![0],
            t_root_node: vec![Isometry3::identity()],
            constraints: Vec::new(),
            tags: HashMap::new(),
            intrinsics_covariance: vec![None],
        }
    }

    /// The world (project) frame.
    pub fn world(&self) -> NodeId {
        self.id(0)
    }

    /// Adds a rigid body with no sensor of its own.
    pub fn add_body(&mut self, name: &str) -> Result<NodeId, NetworkError> {
        self.add_node(name, NodeKind::Body)
    }

    /// Adds a camera. Its model is validated (sizes, finite parameters, positive focal lengths).
    pub fn add_camera(&mut self, name: &str, model: CameraModel) -> Result<NodeId, NetworkError> {
        model
            .validate()
            .map_err(|source| NetworkError::InvalidCamera {
                name: name.into(),
                source,
            })?;
        self.add_node(name, NodeKind::Camera(model))
    }

    /// Adds a marker board. Its tags must not be on another marker (per family).
    pub fn add_marker(&mut self, name: &str, board: MarkerBoard) -> Result<NodeId, NetworkError> {
        board
            .validate()
            .map_err(|source| NetworkError::InvalidBoard {
                name: name.into(),
                source,
            })?;
        self.check_name(name)?;
        for &id in &board.ids {
            if let Some(&other) = self.tags.get(&(board.family, id)) {
                return Err(NetworkError::DuplicateTag {
                    family: board.family,
                    id,
                    first: self.nodes[other].name.clone(),
                    second: name.into(),
                });
            }
        }
        let index = self.nodes.len();
        for &id in &board.ids {
            self.tags.insert((board.family, id), index);
        }
        self.add_node(name, NodeKind::Marker(board))
    }

    /// Adds the known pose `T_a_b` of node b in node a, exact (`covariance = None`) or with a
    /// left-perturbation covariance in frame a, (rotation, translation).
    ///
    /// An exact constraint merges the two nodes' rigid groups; if they are already one group it
    /// must agree with the pose the group implies (see [`EXACT_LOOP_TOLERANCE`]). A constraint
    /// with a covariance between nodes of the same rigid group is kept but has no effect: nothing
    /// it relates can move.
    pub fn add_constraint(
        &mut self,
        a: NodeId,
        b: NodeId,
        t_a_b: Isometry3<f64>,
        covariance: Option<Matrix6<f64>>,
    ) -> Result<ConstraintId, NetworkError> {
        let (ia, ib) = (self.check(a)?, self.check(b)?);
        let names = || (self.nodes[ia].name.clone(), self.nodes[ib].name.clone());
        if ia == ib {
            return Err(NetworkError::SelfConstraint {
                node: self.nodes[ia].name.clone(),
            });
        }
        let finite = t_a_b.translation.vector.iter().all(|v| v.is_finite())
            && t_a_b.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            let (a, b) = names();
            return Err(NetworkError::NonFinitePose { a, b });
        }
        let norm = t_a_b.rotation.coords.norm();
        if (norm - 1.0).abs() > UNIT_TOLERANCE {
            let (a, b) = names();
            return Err(NetworkError::NonUnitRotation { a, b, norm });
        }
        let sqrt_information = match &covariance {
            None => None,
            Some(p) => Some(sqrt_information(p).map_err(|e| {
                let (a, b) = names();
                match e {
                    CovarianceFault::NonFinite => NetworkError::NonFiniteCovariance { a, b },
                    CovarianceFault::Asymmetric(asymmetry) => {
                        NetworkError::NotSymmetric { a, b, asymmetry }
                    }
                    CovarianceFault::NotPositiveDefinite => {
                        NetworkError::NotPositiveDefinite { a, b }
                    }
                }
            })?),
        };
        if covariance.is_none() {
            self.merge(ia, ib, &t_a_b)?;
        }
        self.constraints.push(Constraint {
            a,
            b,
            t_a_b,
            covariance: covariance.map(|p| (p + p.transpose()) * 0.5),
            calibration: None,
            sqrt_information,
        });
        Ok(ConstraintId(self.constraints.len() - 1))
    }

    /// Adds a calibrated pose `T_a_b`: exact for the estimator (it merges the two rigid groups,
    /// and the estimate uses the calibrated value), with the calibration's covariance (left
    /// perturbation in frame a, (rotation, translation); positive semi-definite: a direction
    /// the calibration fixed exactly may have zero variance), which the estimator adds to its
    /// result when asked ([`crate::SolveSettings::calibration_covariance`]).
    ///
    /// The two nodes must be in different rigid groups: a calibration inside a loop of exact
    /// constraints would have no side for its error to move.
    pub fn add_calibrated_constraint(
        &mut self,
        a: NodeId,
        b: NodeId,
        t_a_b: Isometry3<f64>,
        covariance: Matrix6<f64>,
    ) -> Result<ConstraintId, NetworkError> {
        let (ia, ib) = (self.check(a)?, self.check(b)?);
        let names = || (self.nodes[ia].name.clone(), self.nodes[ib].name.clone());
        if ia != ib && self.root[ia] == self.root[ib] {
            let (a, b) = names();
            return Err(NetworkError::CalibratedLoop { a, b });
        }
        let covariance = semi_definite(&covariance).map_err(|why| {
            let (a, b) = names();
            NetworkError::InvalidCalibrationCovariance { a, b, why }
        })?;
        let id = self.add_constraint(a, b, t_a_b, None)?;
        self.constraints[id.0].calibration = Some(covariance);
        Ok(id)
    }

    /// Sets the covariance of a camera's intrinsics `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`
    /// (from its calibration; zero rows for parameters it held fixed), which the estimator adds
    /// to its result when asked.
    pub fn set_intrinsics_covariance(
        &mut self,
        camera: NodeId,
        covariance: SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
    ) -> Result<(), NetworkError> {
        let i = self.check(camera)?;
        let name = self.nodes[i].name.clone();
        if !matches!(self.nodes[i].kind, NodeKind::Camera(_)) {
            return Err(NetworkError::NotACamera { name });
        }
        let covariance = semi_definite(&covariance)
            .map_err(|why| NetworkError::InvalidIntrinsicsCovariance { camera: name, why })?;
        self.intrinsics_covariance[i] = Some(covariance);
        Ok(())
    }

    /// The covariance of a camera's intrinsics, if one was set.
    pub fn intrinsics_covariance(
        &self,
        camera: NodeId,
    ) -> Option<&SMatrix<f64, N_INTRINSICS, N_INTRINSICS>> {
        self.intrinsics_covariance
            .get(self.check(camera).ok()?)?
            .as_ref()
    }

    /// The node with this name.
    pub fn find(&self, name: &str) -> Result<NodeId, NetworkError> {
        self.nodes
            .iter()
            .position(|n| n.name == name)
            .map(|i| self.id(i))
            .ok_or_else(|| NetworkError::UnknownName { name: name.into() })
    }

    pub fn node(&self, id: NodeId) -> Result<&Node, NetworkError> {
        Ok(&self.nodes[self.check(id)?])
    }

    /// Every node with its id, the world first.
    pub fn nodes(&self) -> impl Iterator<Item = (NodeId, &Node)> {
        self.nodes.iter().enumerate().map(|(i, n)| (self.id(i), n))
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    pub fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }

    /// The camera model of a camera node.
    pub fn camera(&self, id: NodeId) -> Option<&CameraModel> {
        match &self.node(id).ok()?.kind {
            NodeKind::Camera(c) => Some(c),
            _ => None,
        }
    }

    /// The board of a marker node.
    pub fn marker(&self, id: NodeId) -> Option<&MarkerBoard> {
        match &self.node(id).ok()?.kind {
            NodeKind::Marker(m) => Some(m),
            _ => None,
        }
    }

    /// The marker carrying this tag, if any.
    pub fn marker_with_tag(&self, family: TagFamily, id: u32) -> Option<NodeId> {
        self.tags.get(&(family, id)).map(|&i| self.id(i))
    }

    /// Whether two nodes are rigidly joined by exact constraints.
    pub fn same_group(&self, a: NodeId, b: NodeId) -> Result<bool, NetworkError> {
        Ok(self.root[self.check(a)?] == self.root[self.check(b)?])
    }

    /// The nodes rigidly joined to `node` (itself included), in index order.
    pub fn group_members(&self, node: NodeId) -> Result<Vec<NodeId>, NetworkError> {
        let r = self.root[self.check(node)?];
        Ok((0..self.nodes.len())
            .filter(|&i| self.root[i] == r)
            .map(|i| self.id(i))
            .collect())
    }

    /// `T_root_node`: the node's pose in its rigid group's root frame (the world's for the
    /// world's group, so this is then `T_world_node`).
    pub fn pose_in_group(&self, node: NodeId) -> Result<Isometry3<f64>, NetworkError> {
        Ok(self.t_root_node[self.check(node)?])
    }

    /// The root of a node's rigid group: the node whose frame is the group's.
    pub fn group_root(&self, node: NodeId) -> Result<NodeId, NetworkError> {
        Ok(self.id(self.root[self.check(node)?]))
    }

    // --- crate internals, by index ---

    pub(crate) fn serial(&self) -> u32 {
        self.serial
    }

    pub(crate) fn id(&self, index: usize) -> NodeId {
        NodeId {
            serial: self.serial,
            index: index as u32,
        }
    }

    /// The index of a node of this network.
    pub(crate) fn check(&self, id: NodeId) -> Result<usize, NetworkError> {
        let index = id.index as usize;
        if id.serial != self.serial || index >= self.nodes.len() {
            return Err(NetworkError::UnknownNode { index });
        }
        Ok(index)
    }

    pub(crate) fn name_of(&self, index: usize) -> &str {
        &self.nodes[index].name
    }

    pub(crate) fn kind_of(&self, index: usize) -> &NodeKind {
        &self.nodes[index].kind
    }

    pub(crate) fn root_of(&self, index: usize) -> usize {
        self.root[index]
    }

    pub(crate) fn t_root(&self, index: usize) -> &Isometry3<f64> {
        &self.t_root_node[index]
    }

    /// Group roots (distinct), in index order; the world's (0) first.
    pub(crate) fn roots(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.nodes.len()).filter(|&i| self.root[i] == i)
    }

    fn check_name(&self, name: &str) -> Result<(), NetworkError> {
        if name.is_empty() {
            return Err(NetworkError::EmptyName);
        }
        if self.nodes.iter().any(|n| n.name == name) {
            return Err(NetworkError::DuplicateName { name: name.into() });
        }
        Ok(())
    }

    fn add_node(&mut self, name: &str, kind: NodeKind) -> Result<NodeId, NetworkError> {
        self.check_name(name)?;
        let index = self.nodes.len();
        self.nodes.push(Node {
            name: name.into(),
            kind,
        });
        self.root.push(index);
        self.t_root_node.push(Isometry3::identity());
        self.intrinsics_covariance.push(None);
        Ok(self.id(index))
    }

    /// Merges the groups of a and b under the exact pose `T_a_b`.
    fn merge(&mut self, a: usize, b: usize, t_a_b: &Isometry3<f64>) -> Result<(), NetworkError> {
        let (ra, rb) = (self.root[a], self.root[b]);
        // T_ra_rb implied by the new constraint.
        let t_ra_rb = self.t_root_node[a] * t_a_b * self.t_root_node[b].inverse();
        if ra == rb {
            let d = log_se3(&t_ra_rb);
            let (rotation_rad, translation_m) = (
                d.fixed_rows::<3>(0).norm(),
                t_ra_rb.translation.vector.norm(),
            );
            if rotation_rad > EXACT_LOOP_TOLERANCE || translation_m > EXACT_LOOP_TOLERANCE {
                return Err(NetworkError::InconsistentExactLoop {
                    a: self.nodes[a].name.clone(),
                    b: self.nodes[b].name.clone(),
                    rotation_rad,
                    translation_m,
                });
            }
            return Ok(());
        }
        // The lower root survives, so the world (0) always roots its group.
        let (keep, gone, t_keep_gone) = if ra < rb {
            (ra, rb, t_ra_rb)
        } else {
            (rb, ra, t_ra_rb.inverse())
        };
        for n in 0..self.nodes.len() {
            if self.root[n] == gone {
                self.root[n] = keep;
                self.t_root_node[n] = t_keep_gone * self.t_root_node[n];
            }
        }
        Ok(())
    }
}

/// The covariance symmetrised, if it is a finite, symmetric, positive semi-definite matrix (its
/// smallest eigenvalue may fall below zero by rounding: 1e-12 of the largest).
fn semi_definite<const N: usize>(p: &SMatrix<f64, N, N>) -> Result<SMatrix<f64, N, N>, String> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err("not finite".into());
    }
    let scale = p.abs().max();
    let asymmetry = (p - p.transpose()).abs().max();
    if asymmetry > SYMMETRY_TOLERANCE * scale {
        return Err(format!("not symmetric (asymmetry {asymmetry:e})"));
    }
    let sym = (p + p.transpose()) * 0.5;
    // Dynamic: the eigen-decomposition's bounds are not expressible for a generic size.
    let smallest = DMatrix::from_column_slice(N, N, sym.as_slice())
        .symmetric_eigenvalues()
        .min();
    if smallest < -1e-12 * scale {
        return Err(format!(
            "not positive semi-definite (eigenvalue {smallest:e})"
        ));
    }
    Ok(sym)
}

enum CovarianceFault {
    NonFinite,
    Asymmetric(f64),
    NotPositiveDefinite,
}

/// `L⁻¹` with `P = L Lᵀ` (after symmetrising P).
fn sqrt_information(p: &Matrix6<f64>) -> Result<Matrix6<f64>, CovarianceFault> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(CovarianceFault::NonFinite);
    }
    let scale = p.abs().max();
    let asymmetry = (p - p.transpose()).abs().max();
    if asymmetry > SYMMETRY_TOLERANCE * scale {
        return Err(CovarianceFault::Asymmetric(asymmetry));
    }
    let sym = (p + p.transpose()) * 0.5;
    let l = sym
        .cholesky()
        .ok_or(CovarianceFault::NotPositiveDefinite)?
        .l();
    let inv = l
        .solve_lower_triangular(&Matrix6::identity())
        .ok_or(CovarianceFault::NotPositiveDefinite)?;
    if !inv.iter().all(|v| v.is_finite()) {
        return Err(CovarianceFault::NotPositiveDefinite);
    }
    Ok(inv)
}

/// A constraint's residual `r = log(T_a_w · T_w_b · T_a_b,measured⁻¹)` and its Jacobians with
/// respect to left perturbations `T_w_x ← exp(δ_x) T_w_x` of the two poses (in the common frame
/// w; the estimator passes poses in its working frame). `d_a = −d_b`.
///
/// Derivation: perturbing b gives `T_a_w exp(δ) T_w_b = exp(Ad(T_a_w) δ) T_a_b(X)`, so
/// `r' = log(exp(Ad δ) exp(r)) ≈ r + J_l(r)⁻¹ Ad(T_a_w) δ`; perturbing a gives the same with −δ.
pub(crate) fn constraint_residual(
    t_w_a: &Isometry3<f64>,
    t_w_b: &Isometry3<f64>,
    t_a_b: &Isometry3<f64>,
) -> (Vector6<f64>, Matrix6<f64>) {
    let t_a_w = t_w_a.inverse();
    let predicted = t_a_w * t_w_b;
    let r = local_left(t_a_b, &predicted);
    let d_b = left_jacobian_se3_inv(&r) * adjoint(&t_a_w);
    (r, d_b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{exp_se3, retract_left};
    use digsight_vision::TagFamily;
    use nalgebra::{Translation3, UnitQuaternion};

    fn camera() -> CameraModel {
        CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5)
    }

    fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(0.1, -0.2, yaw),
        )
    }

    #[test]
    fn constraint_jacobians_match_finite_differences() {
        let t_w_a = pose(1.0, -2.0, 0.5, 0.7);
        let t_w_b = pose(-3.0, 4.0, 1.5, -1.9);
        // A measurement off from the prediction by a large error, so J_l⁻¹(r) is far from I.
        let measured =
            exp_se3(&Vector6::new(0.4, -0.3, 0.5, 0.2, 0.7, -0.4)) * t_w_a.inverse() * t_w_b;
        let (r0, d_b) = constraint_residual(&t_w_a, &t_w_b, &measured);
        assert!(r0.norm() > 0.5, "a residual far from zero: {r0}");
        let h = 1e-6;
        let mut num_a = Matrix6::zeros();
        let mut num_b = Matrix6::zeros();
        for k in 0..6 {
            let mut e = Vector6::zeros();
            e[k] = h;
            let (ap, _) = constraint_residual(&retract_left(&t_w_a, &e), &t_w_b, &measured);
            let (am, _) = constraint_residual(&retract_left(&t_w_a, &-e), &t_w_b, &measured);
            num_a.set_column(k, &((ap - am) / (2.0 * h)));
            let (bp, _) = constraint_residual(&t_w_a, &retract_left(&t_w_b, &e), &measured);
            let (bm, _) = constraint_residual(&t_w_a, &retract_left(&t_w_b, &-e), &measured);
            num_b.set_column(k, &((bp - bm) / (2.0 * h)));
        }
        let err_b = (d_b - num_b).abs().max();
        let err_a = (-d_b - num_a).abs().max();
        assert!(
            err_b < 1e-7 && err_a < 1e-7,
            "{err_a:e} {err_b:e}\n{d_b}{num_b}"
        );
    }

    #[test]
    fn exact_constraints_make_rigid_groups_rooted_at_the_lowest_node() {
        let mut net = Network::new();
        let cab = net.add_body("cab").unwrap();
        let c1 = net.add_camera("bench", camera()).unwrap();
        let c2 = net.add_camera("stick", camera()).unwrap();
        let t1 = pose(0.0, 0.0, 2.5, 0.3);
        let t2 = pose(0.3, 0.0, 2.5, -0.2);
        net.add_constraint(c2, cab, t2.inverse(), None).unwrap();
        assert_eq!(net.group_root(c2).unwrap(), cab);
        net.add_constraint(cab, c1, t1, None).unwrap();
        assert!(net.same_group(c1, c2).unwrap());
        assert_eq!(net.group_members(c1).unwrap(), vec![cab, c1, c2]);
        let t_1_2 = net.pose_in_group(c1).unwrap().inverse() * net.pose_in_group(c2).unwrap();
        let expected = t1.inverse() * t2;
        assert!(
            (t_1_2.to_homogeneous() - expected.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        // A consistent loop closure is accepted, a contradicting one refused by name.
        net.add_constraint(c1, c2, expected, None).unwrap();
        let wrong = Isometry3::translation(0.0, 0.0, 1e-3) * expected;
        assert!(matches!(
            net.add_constraint(c1, c2, wrong, None),
            Err(NetworkError::InconsistentExactLoop { ref a, ref b, .. }) if a == "bench" && b == "stick"
        ));
        // Joining the world makes the world the root and the poses world poses.
        let t_w_cab = pose(5.0, 6.0, 0.0, 1.0);
        net.add_constraint(net.world(), cab, t_w_cab, None).unwrap();
        assert_eq!(net.group_root(c2).unwrap(), net.world());
        let t_w_2 = net.pose_in_group(c2).unwrap();
        assert!(
            ((t_w_cab * t2).to_homogeneous() - t_w_2.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
    }

    #[test]
    fn errors_name_the_offending_thing() {
        let mut net = Network::new();
        let cab = net.add_body("cab").unwrap();
        assert_eq!(
            net.add_body("cab"),
            Err(NetworkError::DuplicateName { name: "cab".into() })
        );
        assert_eq!(
            net.add_body("world"),
            Err(NetworkError::DuplicateName {
                name: "world".into()
            })
        );
        assert_eq!(net.add_body(""), Err(NetworkError::EmptyName));
        net.add_marker(
            "bench",
            MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.1, 0),
        )
        .unwrap();
        let err = net
            .add_marker("stick", MarkerBoard::single(TagFamily::Tag36h11, 3, 0.46))
            .unwrap_err();
        assert_eq!(
            err,
            NetworkError::DuplicateTag {
                family: TagFamily::Tag36h11,
                id: 3,
                first: "bench".into(),
                second: "stick".into()
            }
        );
        assert!(err.to_string().contains("tag36h11 tag 3"), "{err}");
        // Same id, other family: fine.
        net.add_marker("other", MarkerBoard::single(TagFamily::Tag16h5, 3, 0.2))
            .unwrap();
        assert!(matches!(
            net.add_camera("bad", camera().with_params(&[f64::NAN; 9])),
            Err(NetworkError::InvalidCamera { ref name, .. }) if name == "bad"
        ));
        assert!(matches!(
            net.add_marker("tiny", MarkerBoard::single(TagFamily::Tag36h11, 40, -1.0)),
            Err(NetworkError::InvalidBoard { ref name, .. }) if name == "tiny"
        ));

        let w = net.world();
        assert_eq!(
            net.add_constraint(cab, cab, Isometry3::identity(), None),
            Err(NetworkError::SelfConstraint { node: "cab".into() })
        );
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert_eq!(
            net.add_constraint(w, cab, nan, None),
            Err(NetworkError::NonFinitePose {
                a: "world".into(),
                b: "cab".into()
            })
        );
        let mut bad_cov = Matrix6::identity();
        bad_cov[(2, 2)] = f64::INFINITY;
        assert!(matches!(
            net.add_constraint(w, cab, Isometry3::identity(), Some(bad_cov)),
            Err(NetworkError::NonFiniteCovariance { .. })
        ));
        let mut indefinite = Matrix6::identity() * 1e-4;
        indefinite[(4, 4)] = -1e-6;
        assert_eq!(
            net.add_constraint(w, cab, Isometry3::identity(), Some(indefinite)),
            Err(NetworkError::NotPositiveDefinite {
                a: "world".into(),
                b: "cab".into()
            })
        );
        let mut asym = Matrix6::identity();
        asym[(0, 1)] = 0.5;
        assert!(matches!(
            net.add_constraint(w, cab, Isometry3::identity(), Some(asym)),
            Err(NetworkError::NotSymmetric { .. })
        ));
        let singular = Matrix6::from_diagonal(&Vector6::new(1.0, 1.0, 1.0, 1.0, 1.0, 0.0));
        assert!(matches!(
            net.add_constraint(w, cab, Isometry3::identity(), Some(singular)),
            Err(NetworkError::NotPositiveDefinite { .. })
        ));
        let mut skewed = Isometry3::identity();
        skewed.rotation =
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(2.0, 0.0, 0.0, 0.0));
        assert!(matches!(
            net.add_constraint(w, cab, skewed, None),
            Err(NetworkError::NonUnitRotation { .. })
        ));

        // Ids of another network, or beyond this one's nodes, are refused.
        let other = Network::new();
        let mut foreign = other.clone();
        let stranger = foreign.add_body("stranger").unwrap();
        assert!(matches!(
            net.add_constraint(w, stranger, Isometry3::identity(), None),
            Err(NetworkError::UnknownNode { .. })
        ));
        assert!(matches!(
            net.add_constraint(other.world(), cab, Isometry3::identity(), None),
            Err(NetworkError::UnknownNode { .. })
        ));
        assert_eq!(
            net.find("nobody"),
            Err(NetworkError::UnknownName {
                name: "nobody".into()
            })
        );
        // A valid covariance is accepted.
        net.add_constraint(
            w,
            cab,
            pose(1.0, 2.0, 3.0, 0.0),
            Some(Matrix6::identity() * 1e-4),
        )
        .unwrap();
    }
}
