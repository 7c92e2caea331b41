//! The covariance of the network's estimate (paper eq. 3): `P = (Jᵀ P_Z⁻¹ J)⁻¹` over all
//! variable groups jointly, its marginals for any node, and the covariance of a point fixed on a
//! node — what the bucket teeth and the guidance use.
//!
//! Conventions. Each variable group g has a left perturbation δ_g of `T_world_g` in the world
//! frame, (rotation, translation). Because the perturbation is on the left, every node n of the
//! group shares it: `T_world_n = exp(δ_g) T_world_g T_g_n = exp(δ_g) T_world_n`, so a node's
//! marginal covariance is its group's block, whatever the group's root. Nodes of the world's
//! group are exact (zero covariance).
//!
//! Working frame. Project coordinates can be 10⁵–10⁶ m from their origin (UTM). A rotation
//! perturbation about so distant an origin is numerically almost a translation, which makes the
//! normal matrix ill-conditioned (κ grows as (distance to origin / network size)²) and a
//! world-frame point covariance a difference of huge, nearly equal terms: the prototype placed at
//! (500 km, 5200 km) had a numerically singular information matrix without the working frame,
//! and agrees with the local one to 1e-11 with it (test `project_coordinates_far_from_the_origin`). So the estimator works in a frame translated to the
//! centroid of the network's cameras and markers, and points are propagated there;
//! [`Estimate::covariance`] converts a group's block to the world frame with the adjoint of that
//! translation, which is exact but, far from the origin, strongly correlated between rotation and
//! translation — prefer [`Estimate::point`] for positions.

use nalgebra::{DMatrix, Isometry3, Matrix3, Matrix6, Point3, Translation3, Vector3};

use crate::calibration_covariance::CalibrationTerm;
use crate::graph::{Network, NodeId};
use crate::se3::{hat, point_jacobian_wrt_pose};

/// Smallest eigenvalue (to within the dimension) of the Jacobi-scaled information matrix for the
/// estimate to count as determined: as for a single marker ([`crate::marker_pose`]), double
/// precision leaves ~1e-16 of rounding in JᵀJ and below 1e-12 its inverse is dominated by it.
pub const RCOND_TOLERANCE: f64 = 1e-12;

/// Poses of a network's groups with their joint covariance: the result of a solve
/// ([`crate::Solution::estimate`]) or of a prediction ([`crate::Prediction::estimate`]).
#[derive(Debug, Clone)]
pub struct Estimate {
    serial: u32,
    /// Working frame = world translated by −offset.
    offset: Vector3<f64>,
    root: Vec<usize>,
    t_root_node: Vec<Isometry3<f64>>,
    /// `T_work_root` for each estimated group root (None for other nodes).
    group_pose: Vec<Option<Isometry3<f64>>>,
    /// The variable index of each group root (None for the fixed world group and the rest).
    var_of_root: Vec<Option<usize>>,
    /// 6n × 6n, working-frame left perturbations of the variable groups: the image noise's part.
    covariance: DMatrix<f64>,
    /// The calibration's part, when it was asked for and the network has a calibration with a
    /// covariance ([`crate::calibration_covariance`]).
    calibration: Option<CalibrationTerm>,
}

/// A node-fixed point's world position and its 3×3 covariance, and the two parts that covariance
/// is the sum of: from the image noise, and from the calibration's uncertainty (zero when the
/// estimate has no calibration term).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointUncertainty {
    pub position: Point3<f64>,
    pub covariance: Matrix3<f64>,
    pub image: Matrix3<f64>,
    pub calibration: Matrix3<f64>,
}

impl Estimate {
    pub(crate) fn new(
        net: &Network,
        offset: Vector3<f64>,
        group_pose: Vec<Option<Isometry3<f64>>>,
        var_of_root: Vec<Option<usize>>,
        covariance: DMatrix<f64>,
        calibration: Option<CalibrationTerm>,
    ) -> Self {
        let n = net.node_count();
        Estimate {
            serial: net.serial(),
            offset,
            root: (0..n).map(|i| net.root_of(i)).collect(),
            t_root_node: (0..n).map(|i| *net.t_root(i)).collect(),
            group_pose,
            var_of_root,
            covariance,
            calibration,
        }
    }

    fn index(&self, node: NodeId) -> Option<usize> {
        // A NodeId carries its network's serial: ids of another network are not ours.
        let i = node.index();
        (i < self.root.len() && node.serial == self.serial).then_some(i)
    }

    /// `T_work_node`, if the node's group was estimated.
    fn work_pose(&self, i: usize) -> Option<Isometry3<f64>> {
        Some(self.group_pose[self.root[i]]? * self.t_root_node[i])
    }

    /// `T_world_node`, or None if the node's group is unobserved (or the id is not of this
    /// network).
    pub fn pose(&self, node: NodeId) -> Option<Isometry3<f64>> {
        let i = self.index(node)?;
        Some(Translation3::from(self.offset) * self.work_pose(i)?)
    }

    /// The 6×6 covariance of `T_world_node` (left perturbation in the world frame, (rotation,
    /// translation)); zeros for the world's rigid group.
    pub fn covariance(&self, node: NodeId) -> Option<Matrix6<f64>> {
        self.covariance_between(node, node)
    }

    /// The 6×6 cross-covariance E[δ_a δ_bᵀ] of two nodes' world left perturbations: with the
    /// marginals, what the relative pose of two bodies needs.
    pub fn covariance_between(&self, a: NodeId, b: NodeId) -> Option<Matrix6<f64>> {
        let block = self.work_block(self.index(a)?, self.index(b)?)?;
        let ad = translation_adjoint(&self.offset);
        Some(ad * block * ad.transpose())
    }

    /// Working-frame covariance of two nodes: image part plus calibration part.
    fn work_block(&self, a: usize, b: usize) -> Option<Matrix6<f64>> {
        Some(self.image_block(a, b)? + self.calibration_block(a, b)?)
    }

    /// The calibration part of two nodes' working-frame covariance (zero without the term).
    fn calibration_block(&self, a: usize, b: usize) -> Option<Matrix6<f64>> {
        let (ra, rb) = (self.root[a], self.root[b]);
        self.group_pose[ra]?;
        self.group_pose[rb]?;
        Some(match &self.calibration {
            Some(term) => term.block(a, self.var_of_root[ra], b, self.var_of_root[rb]),
            None => Matrix6::zeros(),
        })
    }

    /// The image-noise part of two nodes' working-frame covariance: their groups' block.
    fn image_block(&self, a: usize, b: usize) -> Option<Matrix6<f64>> {
        let (ra, rb) = (self.root[a], self.root[b]);
        self.group_pose[ra]?;
        self.group_pose[rb]?;
        match (self.var_of_root[ra], self.var_of_root[rb]) {
            (Some(va), Some(vb)) => Some(
                self.covariance
                    .fixed_view::<6, 6>(6 * va, 6 * vb)
                    .into_owned(),
            ),
            // One of them is in the fixed world group.
            _ => Some(Matrix6::zeros()),
        }
    }

    /// A point fixed on a node, `p_node` in the node's frame: its world position and 3×3
    /// covariance `J P Jᵀ` with `J = [−[p]×, I]` (p in the working frame).
    pub fn point(&self, node: NodeId, p_node: &Point3<f64>) -> Option<(Point3<f64>, Matrix3<f64>)> {
        let i = self.index(node)?;
        let p_work = self.work_pose(i)? * p_node;
        let block = self.work_block(i, i)?;
        let j = point_jacobian_wrt_pose(&p_work);
        Some((p_work + self.offset, j * block * j.transpose()))
    }

    /// [`Estimate::point`] with its covariance split into the image noise's and the
    /// calibration's parts.
    pub fn point_parts(&self, node: NodeId, p_node: &Point3<f64>) -> Option<PointUncertainty> {
        let i = self.index(node)?;
        let p_work = self.work_pose(i)? * p_node;
        let j = point_jacobian_wrt_pose(&p_work);
        let image = j * self.image_block(i, i)? * j.transpose();
        let calibration = j * self.calibration_block(i, i)? * j.transpose();
        Some(PointUncertainty {
            position: p_work + self.offset,
            covariance: image + calibration,
            image,
            calibration,
        })
    }

    /// Whether the covariances include the calibration's uncertainty, and over how many
    /// calibration parameters (0: they are the image noise's alone).
    pub fn calibration_parameters(&self) -> usize {
        self.calibration.as_ref().map_or(0, |t| t.dim())
    }

    /// The 1σ of a node-fixed point's world position along `direction` (any length; None if
    /// zero), e.g. `Vector3::z()` for the height.
    pub fn sigma_along(
        &self,
        node: NodeId,
        p_node: &Point3<f64>,
        direction: &Vector3<f64>,
    ) -> Option<f64> {
        let u = direction.try_normalize(0.0)?;
        let (_, cov) = self.point(node, p_node)?;
        Some((u.transpose() * cov * u)[0].max(0.0).sqrt())
    }

    /// The largest 1σ of a node-fixed point's world position and its direction (a unit vector,
    /// sign arbitrary): the principal axis of the 3×3 covariance.
    pub fn largest_uncertainty(
        &self,
        node: NodeId,
        p_node: &Point3<f64>,
    ) -> Option<(f64, Vector3<f64>)> {
        let (_, cov) = self.point(node, p_node)?;
        let eig = cov.symmetric_eigen();
        let k = eig.eigenvalues.imax();
        Some((
            eig.eigenvalues[k].max(0.0).sqrt(),
            eig.eigenvectors.column(k).into_owned(),
        ))
    }

    /// Number of variable groups (6 unknowns each).
    pub fn variable_count(&self) -> usize {
        self.covariance.nrows() / 6
    }

    /// Whether the node's group was estimated (or is the world's).
    pub fn is_estimated(&self, node: NodeId) -> bool {
        self.index(node)
            .is_some_and(|i| self.group_pose[self.root[i]].is_some())
    }
}

/// The adjoint of a pure translation t: carries a left perturbation from the frame translated by
/// −t (the working frame) to the original: `[[I, 0], [[t]×, I]]`.
pub(crate) fn translation_adjoint(t: &Vector3<f64>) -> Matrix6<f64> {
    let mut ad = Matrix6::identity();
    ad.fixed_view_mut::<3, 3>(3, 0).copy_from(&hat(t));
    ad
}

/// `H⁻¹` for a symmetric information matrix, or None if it is numerically singular. Judged and
/// inverted after Jacobi scaling (unit diagonal) so that the test is about the geometry, not the
/// units (rotation columns are ~distance times translation ones): the scaled matrix's largest
/// eigenvalue is at most its dimension n, and 1/‖inverse‖_F is its smallest to within √n.
pub(crate) fn invert_information(h: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = h.nrows();
    if n == 0 {
        return Some(DMatrix::zeros(0, 0));
    }
    let d = h.diagonal();
    if !d.iter().all(|&v| v > 0.0 && v.is_finite()) {
        return None;
    }
    let s = d.map(|v| 1.0 / v.sqrt());
    let scaled = DMatrix::from_fn(n, n, |i, j| h[(i, j)] * s[i] * s[j]);
    let inverse = scaled.cholesky()?.inverse();
    // A NaN norm counts as singular too.
    let scaled_norm = inverse.norm() * RCOND_TOLERANCE;
    if scaled_norm.is_nan() || scaled_norm >= 1.0 {
        return None;
    }
    let mut p = DMatrix::from_fn(n, n, |i, j| inverse[(i, j)] * s[i] * s[j]);
    // Exactly symmetric, so marginals and point covariances are too.
    p = (&p + p.transpose()) * 0.5;
    Some(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{exp_se3, retract_left};
    use nalgebra::Vector6;

    #[test]
    fn translation_adjoint_moves_a_perturbation_between_frames() {
        // T_world = Tr(o) · T_work; a work-frame left perturbation δ is Ad(o) δ in the world.
        let o = Vector3::new(4.0e5, 5.2e6, 100.0);
        let t_work = exp_se3(&Vector6::new(0.1, 0.2, -0.3, 1.0, 2.0, 3.0));
        let delta = Vector6::new(1e-3, -2e-3, 5e-4, 1e-2, 0.0, -1e-2);
        let shift = Translation3::from(o);
        let lhs = shift * retract_left(&t_work, &delta);
        let rhs = retract_left(&(shift * t_work), &(translation_adjoint(&o) * delta));
        assert!((lhs.to_homogeneous() - rhs.to_homogeneous()).abs().max() < 1e-8);
    }

    #[test]
    fn singular_information_is_refused() {
        let mut h = DMatrix::<f64>::identity(6, 6);
        assert!(invert_information(&h).is_some());
        h[(5, 5)] = 0.0;
        assert!(invert_information(&h).is_none());
        let mut rank1 = DMatrix::<f64>::from_element(3, 3, 1.0);
        rank1[(0, 0)] += 1e-15;
        assert!(invert_information(&rank1).is_none());
    }
}
