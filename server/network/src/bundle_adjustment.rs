//! Bundle adjustment of the whole network (paper eq. 2): `X̂ = argmin ‖Ẑ − F(X; Y, C)‖²_{P_Z}`
//! over the poses `T_world_g` of all variable groups jointly, by Levenberg–Marquardt on the
//! manifold (left perturbations, see [`crate::se3`]), with a robust loss on each corner
//! ([`crate::robust`]) and a χ² gate on each tag observation; then the covariance
//! ([`crate::covariance`]).
//!
//! The residuals:
//! - per corner, `(π_c(T_world_c⁻¹ T_world_m p) − z) / σ_u` ([`crate::observation`]);
//! - per constraint with a covariance, `L⁻¹ log(T_a_b(X) T_a_b,measured⁻¹)` ([`crate::graph`]).
//!   Constraints are calibrations and surveys, trusted to their covariance: no robust loss.
//!
//! The normal equations are dense (6n × 6n for n variable groups) and solved by Cholesky. That is
//! the right tool up to ~40 groups: with 33 groups (198 unknowns) a whole solve takes ~14 ms, two
//! LM runs of ~11 iterations (bench `bundle_adjustment`); a site with hundreds of independently
//! moving bodies would want the sparse Schur complement.
//!
//! Gating: after each solve, a tag observation's χ² is the sum of its 8 squared whitened
//! residuals (no robust loss). If any is above the `gate_probability` quantile of χ²(8), the
//! worst is rejected and the problem solved again without it, up to `max_gating_rounds` times.
//! Worst first, because a gross error still biases the poses its neighbours share: with a 20 px
//! shift on one tag of a 2×2 board, a good neighbour also crossed the gate until the bad one
//! was gone. χ²(8) is conservative: the fit absorbs up to 6 of the 8 degrees of freedom of a tag
//! that alone determines its group, so a tag without redundancy (one tag, one camera) cannot be
//! rejected — no estimator could tell it is wrong.
//!
//! A group left without an estimate because the gate rejected what linked it to the world is
//! told apart from one nothing linked: [`Solution::cut_off_by`] names the rejections
//! ([`crate::lost_links`]).
//!
//! The working frame: see [`crate::covariance`] — the solve runs in the world frame translated
//! to the centroid of the initialised cameras and markers.

use digsight_vision::CameraError;
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix6, SMatrix, SVector, Translation3, Vector3, Vector6,
};

use crate::calibration_covariance::{CalibrationTerm, Parameters};
use crate::chi_square::chi_square_quantile;
use crate::covariance::{Estimate, invert_information};
use crate::graph::{Network, NetworkError, NodeId, NodeKind, constraint_residual};
use crate::initialisation::{AMBIGUITY_MARGIN, BEHIND_CAMERA_S, Initialisation, initialise};
use crate::lost_links::cut_off;
use crate::marker_pose::{LmSettings, MAX_DAMPING, MarkerPoseSettings};
use crate::observation::{
    Frame, ObservationError, Resolved, corner_error, corner_residual, resolve,
};
use crate::robust::Loss;
use crate::se3::{exp_se3, local_left};

/// Default σ_u, px (paper fig. 11; DESIGN.md).
pub const DEFAULT_SIGMA_U_PX: f64 = 0.2;

/// Default probability of the χ²(8) gate: a good observation is rejected once in a thousand.
pub const DEFAULT_GATE_PROBABILITY: f64 = 0.999;

/// Safety factor on the rounding estimate of a cost, as in [`crate::marker_pose`].
const COST_RESOLUTION_FACTOR: f64 = 64.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveSettings {
    /// Corner noise, px per coordinate.
    pub sigma_u_px: f64,
    /// Robust loss on each corner's whitened residual length.
    pub loss: Loss,
    /// Observations with χ² above this quantile of χ²(8) are rejected.
    pub gate_probability: f64,
    /// How many times the problem may be re-solved after rejecting an outlier (the worst per
    /// round; 0: no gating).
    pub max_gating_rounds: usize,
    /// Levenberg–Marquardt settings (shared with the single-marker refinement).
    pub lm: LmSettings,
    /// Single-marker poses for the initialisation.
    pub marker_pose: MarkerPoseSettings,
    /// Up to this many ambiguous tree edges all 2ᵏ combinations are solved and compared; beyond,
    /// greedy single flips. Each combination costs one LM run.
    pub max_exhaustive_ambiguities: usize,
    /// Add the calibration's uncertainty (intrinsics and calibrated poses with a covariance) to
    /// the estimate's covariance ([`crate::calibration_covariance`]); off, the covariance is the
    /// image noise's alone (the paper's). The estimate itself is the same either way.
    pub calibration_covariance: bool,
}

impl Default for SolveSettings {
    fn default() -> Self {
        SolveSettings {
            sigma_u_px: DEFAULT_SIGMA_U_PX,
            loss: Loss::default(),
            gate_probability: DEFAULT_GATE_PROBABILITY,
            max_gating_rounds: 5,
            lm: LmSettings::default(),
            marker_pose: MarkerPoseSettings::default(),
            max_exhaustive_ambiguities: 4,
            calibration_covariance: true,
        }
    }
}

impl SolveSettings {
    pub fn validate(&self) -> Result<(), SolveError> {
        let bad = |name, value, why| Err(SolveError::InvalidSetting { name, value, why });
        if !(self.sigma_u_px.is_finite() && self.sigma_u_px > 0.0) {
            return bad("sigma_u_px", self.sigma_u_px, "must be positive and finite");
        }
        if !(self.gate_probability > 0.0 && self.gate_probability < 1.0) {
            return bad(
                "gate_probability",
                self.gate_probability,
                "must be strictly between 0 and 1",
            );
        }
        if let Some(k) = self.loss.scale()
            && !(k.is_finite() && k > 0.0)
        {
            return bad("loss.k", k, "must be positive and finite");
        }
        if self.max_exhaustive_ambiguities > 12 {
            return bad(
                "max_exhaustive_ambiguities",
                self.max_exhaustive_ambiguities as f64,
                "costs 2^k solves: at most 12",
            );
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error("setting {name} = {value} {why}")]
    InvalidSetting {
        name: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error(transparent)]
    Observation(#[from] ObservationError),
    #[error(
        "the observations do not determine the pose of the rigid group(s) rooted at {groups:?} \
         (singular information matrix)"
    )]
    Singular { groups: Vec<String> },
    #[error("projection failed at an accepted step: {0}")]
    Projection(#[from] CameraError),
    #[error("calibration: {0}")]
    Calibration(#[from] NetworkError),
    #[error("initial pose: {0}")]
    Start(NetworkError),
}

/// What became of one observation of the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObservationStatus {
    /// Used in the final solve.
    Inlier,
    /// Removed by the χ² gate (or behind its camera under the initial poses).
    Rejected,
    /// Its camera's or marker's group was not reached from the world: not used.
    Unused,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ObservationReport {
    pub camera: NodeId,
    pub marker: NodeId,
    pub tag_id: u32,
    pub status: ObservationStatus,
    /// Σ of the 8 squared whitened residuals at the final estimate (∞ if a corner is behind
    /// the camera); None if unused.
    pub chi2: Option<f64>,
    /// RMS over the 4 corners of the residual length, px; None if unused or behind the camera.
    pub rms_px: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub camera: NodeId,
    pub marker: NodeId,
    pub tag_id: u32,
    /// χ² when it was rejected (∞: a corner behind the camera under the initial poses).
    pub chi2: f64,
    /// The gating round that rejected it (0: before the first solve).
    pub round: usize,
}

impl Rejection {
    /// "camera bench: tag36h11 id 0 (marker benchmark) at χ² 41.3 > 26.1", for reports;
    /// `gate_chi2` is [`Solution::gate_chi2`].
    pub fn describe(&self, net: &Network, gate_chi2: f64) -> String {
        let name = |id: NodeId| net.node(id).map_or("?", |n| n.name.as_str()).to_string();
        let family = net
            .marker(self.marker)
            .map_or_else(|| "tag".to_string(), |b| b.family.to_string());
        let fit = if self.chi2.is_finite() {
            format!("at χ² {:.1} > {gate_chi2:.1}", self.chi2)
        } else {
            "behind the camera under the initial poses".to_string()
        };
        format!(
            "camera {}: {family} id {} (marker {}) {fit}",
            name(self.camera),
            self.tag_id,
            name(self.marker)
        )
    }
}

/// The result of [`solve`].
#[derive(Debug, Clone)]
pub struct Solution {
    estimate: Estimate,
    initialisation: Initialisation,
    observations: Vec<ObservationReport>,
    rejected: Vec<Rejection>,
    unobserved: Vec<NodeId>,
    /// Per node index, indices into `rejected`: see [`Solution::cut_off_by`].
    cut_off: Vec<Vec<usize>>,
    iterations: usize,
    converged: bool,
    rounds: usize,
    gating_exhausted: bool,
    rms_px: f64,
    gate_chi2: f64,
}

impl Solution {
    /// `T_world_node`; None for unobserved nodes.
    pub fn pose(&self, node: NodeId) -> Option<Isometry3<f64>> {
        self.estimate.pose(node)
    }

    /// 6×6 covariance of `T_world_node` (world left perturbation, (rotation, translation)).
    pub fn covariance(&self, node: NodeId) -> Option<Matrix6<f64>> {
        self.estimate.covariance(node)
    }

    /// World position and 3×3 covariance of a point fixed on a node.
    pub fn point(
        &self,
        node: NodeId,
        p_node: &nalgebra::Point3<f64>,
    ) -> Option<(nalgebra::Point3<f64>, nalgebra::Matrix3<f64>)> {
        self.estimate.point(node, p_node)
    }

    /// Poses with the joint covariance, and the helpers on them.
    pub fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    pub fn initialisation(&self) -> &Initialisation {
        &self.initialisation
    }

    /// Every observation of the frame, in frame order, with its fate.
    pub fn observations(&self) -> &[ObservationReport] {
        &self.observations
    }

    pub fn rejected(&self) -> &[Rejection] {
        &self.rejected
    }

    /// Nodes whose groups were not reached from the world: no estimate.
    pub fn unobserved(&self) -> &[NodeId] {
        &self.unobserved
    }

    /// The gate's rejections that cut an unobserved node off from the world: each lay on a path
    /// that linked the node's group to the world, and with them rejected no path is left (see
    /// [`crate::lost_links`]). Empty for an observed node, and for one that nothing the frame
    /// kept or rejected linked to the world (it was simply not seen).
    pub fn cut_off_by(&self, node: NodeId) -> Vec<&Rejection> {
        self.cut_off
            .get(node.index())
            .map(|ks| ks.iter().map(|&k| &self.rejected[k]).collect())
            .unwrap_or_default()
    }

    /// RMS over the inlier corners of the reprojection error's length, px (0 without inliers).
    pub fn rms_px(&self) -> f64 {
        self.rms_px
    }

    /// LM iterations, summed over every run (each scored ambiguity combination, each gating
    /// round).
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// Whether the last solve met a convergence criterion before its iteration limit.
    pub fn converged(&self) -> bool {
        self.converged
    }

    /// Solves run (1 + re-solves after rejections).
    pub fn rounds(&self) -> usize {
        self.rounds
    }

    /// True if observations above the gate remain because `max_gating_rounds` ran out.
    pub fn gating_exhausted(&self) -> bool {
        self.gating_exhausted
    }

    /// Ambiguous tree edges whose other IPPE solution the frame cannot rule out (flip margin
    /// below [`AMBIGUITY_MARGIN`]): the estimate of everything beyond such an edge may be the
    /// mirror solution. Empty when every ambiguity was resolved by a loop or none arose.
    pub fn unresolved_ambiguities(&self) -> Vec<&crate::InitEdge> {
        self.initialisation
            .edges()
            .iter()
            .filter(|e| {
                // NaN (the other combination was never scored) counts as unresolved.
                e.in_tree
                    && e.ambiguous
                    && (e.flip_margin.is_nan() || e.flip_margin < AMBIGUITY_MARGIN)
            })
            .collect()
    }

    /// The χ² threshold used by the gate.
    pub fn gate_chi2(&self) -> f64 {
        self.gate_chi2
    }
}

/// One LM run from one combination of initial poses.
struct Attempt {
    /// `T_work_root` per node index.
    poses: Vec<Option<Isometry3<f64>>>,
    status: Vec<ObservationStatus>,
    rejected: Vec<Rejection>,
    /// Converged robust cost plus the behind-camera penalty of pre-rejected observations.
    cost: f64,
    iterations: usize,
    converged: bool,
}

/// Estimates every group reachable from the world from one frame: initialisation by graph
/// paths, robust LM (from every combination of ambiguous initial solutions), χ² gating,
/// covariance. See the module documentation.
pub fn solve(
    net: &Network,
    frame: &Frame,
    settings: &SolveSettings,
) -> Result<Solution, SolveError> {
    solve_from(net, frame, settings, &[])
}

/// [`solve`], and also from given initial poses `T_world_node` for the groups of those nodes
/// (other groups start as the graph initialises them; groups the frame does not link to the
/// world stay unobserved): whichever start converges to the lower robust cost is kept. A start
/// can so only help — reach a minimum the graph's initialisation misses — and never make the
/// solve settle in a worse one, e.g. a mirrored IPPE solution that fits its own tags as well as
/// the right one (the χ² gate cannot reject that; the comparison of costs does). With no start
/// it is [`solve`].
pub fn solve_from(
    net: &Network,
    frame: &Frame,
    settings: &SolveSettings,
    start: &[(NodeId, Isometry3<f64>)],
) -> Result<Solution, SolveError> {
    settings.validate()?;
    let obs = resolve(net, frame)?;
    let mut initialisation = initialise(net, &obs, settings);
    let started = if start.is_empty() {
        None
    } else {
        Some(
            initialisation
                .poses_from(net, start)
                .map_err(SolveError::Start)?,
        )
    };
    let offset = centroid(net, &initialisation.group_pose);
    let to_work = Translation3::from(-offset);
    let sigma = settings.sigma_u_px;
    let gate_chi2 = chi_square_quantile(8.0, settings.gate_probability);
    let behind_penalty = 4.0 * settings.loss.rho(BEHIND_CAMERA_S * BEHIND_CAMERA_S);

    let attempt = |world: &[Option<Isometry3<f64>>]| -> Result<Attempt, SolveError> {
        let mut poses: Vec<Option<Isometry3<f64>>> =
            world.iter().map(|p| p.map(|t| to_work * t)).collect();
        let mut status = vec![ObservationStatus::Unused; obs.len()];
        let mut rejected = Vec::new();
        for (k, o) in obs.iter().enumerate() {
            if !(posed(net, &poses, o.camera) && posed(net, &poses, o.marker)) {
                continue;
            }
            // A corner behind its camera under the initial poses cannot be linearised: the
            // detection contradicts the initial geometry (a false decode matched to a far
            // marker, or a wrong mirror solution elsewhere on the path).
            if chi2_of(net, o, &poses, sigma).is_some() {
                status[k] = ObservationStatus::Inlier;
            } else {
                status[k] = ObservationStatus::Rejected;
                rejected.push(Rejection {
                    camera: net.id(o.camera),
                    marker: net.id(o.marker),
                    tag_id: o.tag_id,
                    chi2: f64::INFINITY,
                    round: 0,
                });
            }
        }
        prune_unreachable(net, &obs, &mut status, &mut poses);
        let problem = Problem::new(net, &obs, &status, &poses, sigma);
        let (iterations, converged, cost) =
            levenberg_marquardt(&problem, &mut poses, &settings.loss, &settings.lm)?;
        Ok(Attempt {
            cost: cost + behind_penalty * rejected.len() as f64,
            poses,
            status,
            rejected,
            iterations,
            converged,
        })
    };
    let same_minimum =
        |a: &Result<Attempt, SolveError>, b: &Result<Attempt, SolveError>| match (a, b) {
            (Ok(a), Ok(b)) => a.poses.iter().zip(&b.poses).all(|(p, q)| match (p, q) {
                (Some(p), Some(q)) => {
                    let d = local_left(p, q);
                    d.fixed_rows::<3>(0).norm() < SAME_MINIMUM_TOLERANCE
                        && (p.translation.vector - q.translation.vector).norm()
                            < SAME_MINIMUM_TOLERANCE
                }
                (None, None) => true,
                _ => false,
            }),
            _ => false,
        };
    let mut total_iterations = 0;
    let searched = initialisation.resolve_ambiguities(
        settings.max_exhaustive_ambiguities,
        |world| {
            let a = attempt(world);
            if let Ok(a) = &a {
                total_iterations += a.iterations;
            }
            a
        },
        |a| a.as_ref().map_or(f64::INFINITY, |a| a.cost),
        same_minimum,
    )?;
    let chosen = match &started {
        None => searched,
        Some(poses) => {
            let a = attempt(poses)?;
            total_iterations += a.iterations;
            // Lower by more than rounding, as in the ambiguity search.
            if a.cost < searched.cost - 1e-9 * (1.0 + searched.cost.abs()) {
                a
            } else {
                searched
            }
        }
    };
    let Attempt {
        mut poses,
        mut status,
        mut rejected,
        iterations: _,
        mut converged,
        ..
    } = chosen;
    let mut iterations = total_iterations;

    // Gating, worst first: one gross error biases its neighbours' χ² too (through the poses
    // they share), so only the worst observation is removed before re-solving; the others
    // are judged again without it.
    let mut rounds = 1;
    let mut gating_exhausted = false;
    loop {
        let worst = obs
            .iter()
            .enumerate()
            .filter(|(k, _)| status[*k] == ObservationStatus::Inlier)
            .map(|(k, o)| (k, chi2_of(net, o, &poses, sigma).unwrap_or(f64::INFINITY)))
            .filter(|&(_, chi2)| chi2 > gate_chi2)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let Some((k, chi2)) = worst else { break };
        if rounds > settings.max_gating_rounds {
            gating_exhausted = true;
            break;
        }
        status[k] = ObservationStatus::Rejected;
        rejected.push(Rejection {
            camera: net.id(obs[k].camera),
            marker: net.id(obs[k].marker),
            tag_id: obs[k].tag_id,
            chi2,
            round: rounds,
        });
        prune_unreachable(net, &obs, &mut status, &mut poses);
        let problem = Problem::new(net, &obs, &status, &poses, sigma);
        let (it, conv, _) =
            levenberg_marquardt(&problem, &mut poses, &settings.loss, &settings.lm)?;
        iterations += it;
        converged = conv;
        rounds += 1;
    }

    // Covariance at the solution: least-squares information of the inliers and constraints.
    let problem = Problem::new(net, &obs, &status, &poses, sigma);
    let information = problem.linearise(&poses, &Loss::Squared)?;
    let covariance = invert_information(&information.h).ok_or_else(|| SolveError::Singular {
        groups: problem.variable_names(),
    })?;
    let calibration = if settings.calibration_covariance {
        calibration_term(&problem, &poses, &covariance)?
    } else {
        None
    };

    let mut reports = Vec::with_capacity(obs.len());
    let (mut sse, mut corners) = (0.0, 0usize);
    for (k, o) in obs.iter().enumerate() {
        let posed_now = posed(net, &poses, o.camera) && posed(net, &poses, o.marker);
        let errors = posed_now.then(|| corner_errors(net, o, &poses)).flatten();
        // Whitened as the gate whitens it (a refined tag's own covariance), not by σ_u alone.
        let chi2 = posed_now.then(|| chi2_of(net, o, &poses, sigma).unwrap_or(f64::INFINITY));
        let rms_px = errors
            .as_ref()
            .map(|e| (e.iter().sum::<f64>() / 4.0).sqrt());
        if status[k] == ObservationStatus::Inlier
            && let Some(e) = &errors
        {
            sse += e.iter().sum::<f64>();
            corners += 4;
        }
        reports.push(ObservationReport {
            camera: net.id(o.camera),
            marker: net.id(o.marker),
            tag_id: o.tag_id,
            // Pruning already turned inliers of unreached groups into unused ones.
            status: status[k],
            chi2,
            rms_px,
        });
    }
    let unobserved = (0..net.node_count())
        .filter(|&i| poses[net.root_of(i)].is_none())
        .map(|i| net.id(i))
        .collect();
    let cut_off = cut_off(net, &obs, &status, &rejected, |i| {
        poses[net.root_of(i)].is_some()
    });
    Ok(Solution {
        estimate: Estimate::new(
            net,
            offset,
            poses,
            problem.var_of_root.clone(),
            covariance,
            calibration,
        ),
        initialisation,
        observations: reports,
        rejected,
        unobserved,
        cut_off,
        iterations,
        converged,
        rounds,
        gating_exhausted,
        rms_px: if corners > 0 {
            (sse / corners as f64).sqrt()
        } else {
            0.0
        },
        gate_chi2,
    })
}

/// The calibration part of the covariance ([`crate::calibration_covariance`]), None if the
/// network's calibration has no covariance.
pub(crate) fn calibration_term(
    problem: &Problem,
    poses: &[Option<Isometry3<f64>>],
    covariance: &DMatrix<f64>,
) -> Result<Option<CalibrationTerm>, SolveError> {
    let parameters = Parameters::of(problem.net)?;
    if parameters.is_empty() {
        return Ok(None);
    }
    Ok(Some(CalibrationTerm::new(
        problem,
        poses,
        &parameters,
        covariance,
    )?))
}

/// Two LM runs reached the same minimum if every pose agrees to this (rad, m): converged runs
/// agree to ~1e-9; distinct mirror minima differ by degrees.
const SAME_MINIMUM_TOLERANCE: f64 = 1e-6;

fn posed(net: &Network, poses: &[Option<Isometry3<f64>>], i: usize) -> bool {
    poses[net.root_of(i)].is_some()
}

/// The working-frame origin: the centroid of the cameras and markers whose groups have a pose
/// (world frame poses, `T_world_root` per node index); zero if there are none.
pub(crate) fn centroid(net: &Network, group_pose: &[Option<Isometry3<f64>>]) -> Vector3<f64> {
    let mut sum = Vector3::zeros();
    let mut count = 0;
    for i in 0..net.node_count() {
        if !matches!(net.kind_of(i), NodeKind::Camera(_) | NodeKind::Marker(_)) {
            continue;
        }
        if let Some(p) = group_pose[net.root_of(i)] {
            sum += (p * net.t_root(i)).translation.vector;
            count += 1;
        }
    }
    if count == 0 { sum } else { sum / count as f64 }
}

/// Squared residual lengths of an observation's 4 corners (px²), or None if one is behind the
/// camera. Poses are working-frame `T_work_root`.
fn corner_errors(
    net: &Network,
    o: &Resolved,
    poses: &[Option<Isometry3<f64>>],
) -> Option<[f64; 4]> {
    let t_c = poses[net.root_of(o.camera)]? * net.t_root(o.camera);
    let t_m = poses[net.root_of(o.marker)]? * net.t_root(o.marker);
    let mut out = [0.0; 4];
    for (k, (p, z)) in o.points.iter().zip(&o.pixels).enumerate() {
        out[k] = corner_error(o.model, &t_c, &t_m, p, z).ok()?.norm_squared();
    }
    Some(out)
}

/// Σ of the 8 squared whitened residuals of one observation.
fn chi2_of(
    net: &Network,
    o: &Resolved,
    poses: &[Option<Isometry3<f64>>],
    sigma: f64,
) -> Option<f64> {
    let t_c = poses[net.root_of(o.camera)]? * net.t_root(o.camera);
    let t_m = poses[net.root_of(o.marker)]? * net.t_root(o.marker);
    let r = stacked_errors(o, &t_c, &t_m).ok()?;
    Some((o.whiten(sigma) * r).norm_squared())
}

/// The four corner residuals of an observation stacked (u₀, v₀, u₁, v₁, …), px.
fn stacked_errors(
    o: &Resolved,
    t_c: &Isometry3<f64>,
    t_m: &Isometry3<f64>,
) -> Result<SVector<f64, 8>, CameraError> {
    let mut r = SVector::<f64, 8>::zeros();
    for (k, (p, z)) in o.points.iter().zip(&o.pixels).enumerate() {
        r.fixed_rows_mut::<2>(2 * k)
            .copy_from(&corner_error(o.model, t_c, t_m, p, z)?);
    }
    Ok(r)
}

/// Drops the poses of groups no longer connected to the world by an inlier observation or a
/// constraint (after rejections), and marks their observations unused.
fn prune_unreachable(
    net: &Network,
    obs: &[Resolved],
    status: &mut [ObservationStatus],
    poses: &mut [Option<Isometry3<f64>>],
) {
    let mut edges: Vec<(usize, usize)> = obs
        .iter()
        .zip(status.iter())
        .filter(|(_, s)| **s == ObservationStatus::Inlier)
        .map(|(o, _)| (net.root_of(o.camera), net.root_of(o.marker)))
        .collect();
    edges.extend(
        net.constraints()
            .iter()
            .filter(|c| c.covariance.is_some())
            .map(|c| (net.root_of(c.a.index()), net.root_of(c.b.index()))),
    );
    let reached = reachable(net.node_count(), &edges, |g| poses[g].is_some());
    for (g, pose) in poses.iter_mut().enumerate() {
        if !reached[g] {
            *pose = None;
        }
    }
    for (o, s) in obs.iter().zip(status.iter_mut()) {
        if *s == ObservationStatus::Inlier
            && (poses[net.root_of(o.camera)].is_none() || poses[net.root_of(o.marker)].is_none())
        {
            *s = ObservationStatus::Unused;
        }
    }
}

/// Group roots reachable from the world's (0) over undirected edges between roots, through
/// groups for which `allowed` holds.
pub(crate) fn reachable(
    n: usize,
    edges: &[(usize, usize)],
    allowed: impl Fn(usize) -> bool,
) -> Vec<bool> {
    let mut reached = vec![false; n];
    reached[0] = true;
    let mut stack = vec![0];
    while let Some(g) = stack.pop() {
        for &(a, b) in edges {
            let other = if a == g {
                b
            } else if b == g {
                a
            } else {
                continue;
            };
            if !reached[other] && allowed(other) {
                reached[other] = true;
                stack.push(other);
            }
        }
    }
    reached
}

/// The least-squares problem over the posed groups: which residuals, which variables.
pub(crate) struct Problem<'a> {
    pub(crate) net: &'a Network,
    pub(crate) observations: Vec<&'a Resolved<'a>>,
    pub(crate) constraints: Vec<usize>,
    /// Variable index per node index (group roots with a pose, except the world's).
    pub(crate) var_of_root: Vec<Option<usize>>,
    roots: Vec<usize>,
    pub(crate) sigma: f64,
}

/// The problem linearised at a point: `H = Σ w J̃ᵀJ̃`, `g = Σ w J̃ᵀr̃`, `cost = Σ ρ`.
pub(crate) struct Linearised {
    pub(crate) h: DMatrix<f64>,
    g: DVector<f64>,
    cost: f64,
    /// How precisely the cost can be evaluated (see [`crate::marker_pose`]).
    resolution: f64,
}

impl<'a> Problem<'a> {
    /// Inlier observations and constraints with a covariance between posed groups.
    pub(crate) fn new(
        net: &'a Network,
        obs: &'a [Resolved<'a>],
        status: &[ObservationStatus],
        poses: &[Option<Isometry3<f64>>],
        sigma: f64,
    ) -> Self {
        let mut var_of_root = vec![None; net.node_count()];
        let mut roots = Vec::new();
        for g in net.roots().skip(1) {
            if poses[g].is_some() {
                var_of_root[g] = Some(roots.len());
                roots.push(g);
            }
        }
        let posed = |i: usize| poses[net.root_of(i)].is_some();
        let observations = obs
            .iter()
            .zip(status)
            .filter(|(o, s)| **s == ObservationStatus::Inlier && posed(o.camera) && posed(o.marker))
            .map(|(o, _)| o)
            .collect();
        let constraints = net
            .constraints()
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                c.sqrt_information.is_some()
                    && posed(c.a.index())
                    && posed(c.b.index())
                    && net.root_of(c.a.index()) != net.root_of(c.b.index())
            })
            .map(|(k, _)| k)
            .collect();
        Problem {
            net,
            observations,
            constraints,
            var_of_root,
            roots,
            sigma,
        }
    }

    pub(crate) fn dim(&self) -> usize {
        6 * self.roots.len()
    }

    pub(crate) fn variable_names(&self) -> Vec<String> {
        self.roots
            .iter()
            .map(|&g| self.net.name_of(g).to_string())
            .collect()
    }

    pub(crate) fn node_pose(&self, poses: &[Option<Isometry3<f64>>], i: usize) -> Isometry3<f64> {
        // Every node of the problem's residuals is in a posed group (filtered in `new`).
        poses[self.net.root_of(i)].expect("posed group") * self.net.t_root(i)
    }

    pub(crate) fn var(&self, i: usize) -> Option<usize> {
        self.var_of_root[self.net.root_of(i)]
    }

    /// H, g and the cost (Σ ρ over corners, Σ ‖r̃‖² over constraints) at `poses`.
    pub(crate) fn linearise(
        &self,
        poses: &[Option<Isometry3<f64>>],
        loss: &Loss,
    ) -> Result<Linearised, CameraError> {
        let n = self.dim();
        let mut h = DMatrix::zeros(n, n);
        let mut g = DVector::zeros(n);
        let mut cost = 0.0;
        let mut rounding = 0.0;
        for o in &self.observations {
            let t_c = self.node_pose(poses, o.camera);
            let t_m = self.node_pose(poses, o.marker);
            let (vm, vc) = (self.var(o.marker), self.var(o.camera));
            // Whitened as a whole: a measured corner covariance correlates the four corners.
            let whiten = o.whiten(self.sigma);
            let mut r8 = SVector::<f64, 8>::zeros();
            let mut j8 = SMatrix::<f64, 8, 6>::zeros();
            let mut observation_rounding = 0.0;
            for (k, (p, z)) in o.points.iter().zip(&o.pixels).enumerate() {
                let (r, j) = corner_residual(o.model, &t_c, &t_m, p, z)?;
                r8.fixed_rows_mut::<2>(2 * k).copy_from(&r);
                j8.fixed_rows_mut::<2>(2 * k).copy_from(&j);
                observation_rounding += r.norm() * (1.0 + z.coords.norm());
            }
            // Each observation's own whitening scales its own rounding only.
            rounding += observation_rounding * whiten.abs().max();
            let (rw, jw) = (whiten * r8, whiten * j8);
            // The robust loss acts on each corner's pair of whitened residuals.
            for k in 0..4 {
                let r = rw.fixed_rows::<2>(2 * k);
                let j = jw.fixed_rows::<2>(2 * k);
                let s2 = r.norm_squared();
                let w = loss.weight(s2);
                cost += loss.rho(s2);
                if vm != vc {
                    let jt = j.transpose() * w;
                    accumulate(&mut h, &mut g, vm, vc, &(jt * j), &(jt * r));
                }
            }
        }
        for &k in &self.constraints {
            let c = &self.net.constraints()[k];
            let w = c.sqrt_information.as_ref().expect("filtered in new");
            let (ia, ib) = (c.a.index(), c.b.index());
            let (r, d_b) = constraint_residual(
                &self.node_pose(poses, ia),
                &self.node_pose(poses, ib),
                &c.t_a_b,
            );
            let r = w * r;
            let j = w * d_b;
            cost += r.norm_squared();
            rounding += r.norm() * w.abs().max() * (1.0 + c.t_a_b.translation.vector.norm());
            let jt = j.transpose();
            accumulate(
                &mut h,
                &mut g,
                self.var(ib),
                self.var(ia),
                &(jt * j),
                &(jt * r),
            );
        }
        Ok(Linearised {
            h,
            g,
            cost,
            resolution: COST_RESOLUTION_FACTOR * f64::EPSILON * rounding,
        })
    }

    /// The cost alone, or None if a corner falls behind its camera.
    fn cost(&self, poses: &[Option<Isometry3<f64>>], loss: &Loss) -> Option<f64> {
        let mut cost = 0.0;
        for o in &self.observations {
            let t_c = self.node_pose(poses, o.camera);
            let t_m = self.node_pose(poses, o.marker);
            let rw = o.whiten(self.sigma) * stacked_errors(o, &t_c, &t_m).ok()?;
            for k in 0..4 {
                cost += loss.rho(rw.fixed_rows::<2>(2 * k).norm_squared());
            }
        }
        for &k in &self.constraints {
            let c = &self.net.constraints()[k];
            let w = c.sqrt_information.as_ref().expect("filtered in new");
            let (r, _) = constraint_residual(
                &self.node_pose(poses, c.a.index()),
                &self.node_pose(poses, c.b.index()),
                &c.t_a_b,
            );
            cost += (w * r).norm_squared();
        }
        Some(cost)
    }

    /// `T_work_g ← exp(δ_g) T_work_g` for every variable.
    fn retract(
        &self,
        poses: &[Option<Isometry3<f64>>],
        delta: &DVector<f64>,
    ) -> Vec<Option<Isometry3<f64>>> {
        let mut out = poses.to_vec();
        for (v, &g) in self.roots.iter().enumerate() {
            let d = Vector6::from_iterator(delta.rows(6 * v, 6).iter().copied());
            out[g] = out[g].map(|t| exp_se3(&d) * t);
        }
        out
    }

    /// Whether the undamped Gauss–Newton step from here is negligible (as in
    /// [`crate::marker_pose`]: judged by that step, not by the damped one, which can all but
    /// freeze a weakly determined direction).
    fn converged(
        &self,
        lin: &Linearised,
        poses: &[Option<Isometry3<f64>>],
        lm: &LmSettings,
    ) -> bool {
        if self.roots.is_empty() {
            return true;
        }
        let Some(chol) = lin.h.clone().cholesky() else {
            return false;
        };
        let step = -chol.solve(&lin.g);
        let small = self.roots.iter().enumerate().all(|(v, &g)| {
            let distance = poses[g].map_or(1.0, |t| t.translation.vector.norm().max(1.0));
            step.rows(6 * v, 3).norm() <= lm.step_tolerance
                && step.rows(6 * v + 3, 3).norm() <= lm.step_tolerance * distance
        });
        let decrease = -lin.g.dot(&step);
        small || decrease <= (lm.cost_tolerance * lin.cost).max(lin.resolution)
    }
}

/// Adds a residual block whose Jacobian is +J with respect to variable `plus` and −J with
/// respect to `minus` (either may be fixed): `jtj = w JᵀJ`, `jtr = w Jᵀr`.
fn accumulate(
    h: &mut DMatrix<f64>,
    g: &mut DVector<f64>,
    plus: Option<usize>,
    minus: Option<usize>,
    jtj: &Matrix6<f64>,
    jtr: &Vector6<f64>,
) {
    if let Some(p) = plus {
        let mut block = h.fixed_view_mut::<6, 6>(6 * p, 6 * p);
        block += jtj;
        let mut rows = g.fixed_rows_mut::<6>(6 * p);
        rows += jtr;
    }
    if let Some(m) = minus {
        let mut block = h.fixed_view_mut::<6, 6>(6 * m, 6 * m);
        block += jtj;
        let mut rows = g.fixed_rows_mut::<6>(6 * m);
        rows -= jtr;
    }
    if let (Some(p), Some(m)) = (plus, minus) {
        let mut block = h.fixed_view_mut::<6, 6>(6 * p, 6 * m);
        block -= jtj;
        let mut block = h.fixed_view_mut::<6, 6>(6 * m, 6 * p);
        block -= jtj;
    }
}

/// Levenberg–Marquardt with Nielsen's damping, as [`crate::refine_pose`] does for one pose:
/// `(H + λ·diag(H)) δ = −g`, λ adapted by the gain ratio; a trial step that raises the cost or
/// puts a corner behind its camera is rejected. Returns (iterations, converged, final cost).
fn levenberg_marquardt(
    problem: &Problem,
    poses: &mut Vec<Option<Isometry3<f64>>>,
    loss: &Loss,
    lm: &LmSettings,
) -> Result<(usize, bool, f64), CameraError> {
    let mut lin = problem.linearise(poses, loss)?;
    let mut lambda = lm.initial_damping;
    let mut nu = 2.0;
    let mut iterations = 0;
    let n = problem.dim();
    loop {
        if problem.converged(&lin, poses, lm) {
            return Ok((iterations, true, lin.cost));
        }
        if iterations == lm.max_iterations || lambda > MAX_DAMPING {
            return Ok((iterations, false, lin.cost));
        }
        iterations += 1;
        // A floor on the scaling keeps the damped matrix definite if a column of J vanishes.
        let floor = 1e-12 * lin.h.diagonal().max();
        let scaling = lin.h.diagonal().map(|d| d.max(floor));
        let mut damped = lin.h.clone();
        for i in 0..n {
            damped[(i, i)] += lambda * scaling[i];
        }
        let accepted = damped.cholesky().and_then(|c| {
            let delta = -c.solve(&lin.g);
            let candidate = problem.retract(poses, &delta);
            let trial = problem.cost(&candidate, loss)?;
            let predicted = delta.dot(&(delta.component_mul(&scaling) * lambda - &lin.g));
            let rho = (lin.cost - trial) / predicted;
            (rho > 0.0).then_some((candidate, rho))
        });
        match accepted {
            Some((candidate, rho)) => {
                *poses = candidate;
                lin = problem.linearise(poses, loss)?;
                lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
            }
            None => {
                lambda *= nu;
                nu *= 2.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::TagObservation;
    use crate::testing::camera;
    use digsight_vision::{MarkerBoard, TagFamily};
    use nalgebra::UnitQuaternion;

    /// A cab with two cameras, a surveyed benchmark (a variable with a prior) and a stick
    /// marker, each camera seeing both markers; corners from poses a little off the ones the
    /// problem is linearised at, so every residual is non-zero.
    fn problem_inputs() -> (Network, Frame, Vec<Option<Isometry3<f64>>>) {
        let mut net = Network::new();
        let cab = net.add_body("cab").unwrap();
        let c1 = net.add_camera("c1", camera()).unwrap();
        let c2 = net.add_camera("c2", camera()).unwrap();
        let look_north = UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        net.add_constraint(
            cab,
            c1,
            Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.0), look_north),
            None,
        )
        .unwrap();
        net.add_constraint(
            cab,
            c2,
            Isometry3::from_parts(Translation3::new(0.4, 0.0, 0.1), look_north),
            None,
        )
        .unwrap();
        let bm = net
            .add_marker(
                "bm",
                MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.3, 0.05, 0),
            )
            .unwrap();
        let stick = net
            .add_marker("stick", MarkerBoard::single(TagFamily::Tag36h11, 10, 0.4))
            .unwrap();
        // Markers face south (their z axis north, into the board; y down).
        let facing_south =
            UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        let t_w_bm = Isometry3::from_parts(Translation3::new(-0.8, 6.0, 1.0), facing_south);
        let survey = Matrix6::from_diagonal(&Vector6::new(1e-5, 2e-5, 1e-5, 1e-4, 1e-4, 4e-4));
        net.add_constraint(net.world(), bm, t_w_bm, Some(survey))
            .unwrap();
        let t_w_cab = Isometry3::translation(0.1, -0.2, 2.5);
        let t_w_stick = Isometry3::from_parts(
            Translation3::new(0.7, 7.0, 1.3),
            facing_south * UnitQuaternion::from_euler_angles(0.2, -0.3, 0.1),
        );
        let truth = [(cab, t_w_cab), (bm, t_w_bm), (stick, t_w_stick)];
        let pose_of = |n: NodeId| {
            let i = n.index();
            let root = net.root_of(i);
            let t_root = truth.iter().find(|(m, _)| m.index() == root).unwrap().1;
            t_root * net.t_root(i)
        };
        let mut frame = Frame::new();
        for c in [c1, c2] {
            for m in [bm, stick] {
                let board = net.marker(m).unwrap().clone();
                for tag in board.tags() {
                    let t_c_m = pose_of(c).inverse() * pose_of(m);
                    let corners = board.tag_corners(&tag).map(|p| {
                        camera().project(&(t_c_m * p)).unwrap() + nalgebra::Vector2::new(0.3, -0.2)
                    });
                    frame
                        .push(
                            &net,
                            TagObservation {
                                camera: c,
                                marker: m,
                                tag_id: tag.id,
                                corners,
                                covariance: None,
                            },
                        )
                        .unwrap();
                }
            }
        }
        // Linearise away from the truth.
        let mut poses = vec![None; net.node_count()];
        poses[0] = Some(Isometry3::identity());
        poses[cab.index()] =
            Some(exp_se3(&Vector6::new(0.01, -0.02, 0.005, 0.03, 0.02, -0.01)) * t_w_cab);
        poses[bm.index()] =
            Some(exp_se3(&Vector6::new(-0.004, 0.003, 0.01, 0.01, 0.0, 0.02)) * t_w_bm);
        poses[stick.index()] =
            Some(exp_se3(&Vector6::new(0.02, 0.01, -0.01, -0.02, 0.05, 0.0)) * t_w_stick);
        (net, frame, poses)
    }

    #[test]
    fn the_assembled_gradient_is_half_the_gradient_of_the_cost() {
        let (net, frame, poses) = problem_inputs();
        let obs = resolve(&net, &frame).unwrap();
        let status = vec![ObservationStatus::Inlier; obs.len()];
        let problem = Problem::new(&net, &obs, &status, &poses, 0.2);
        assert_eq!(
            problem.dim(),
            18,
            "cab, benchmark and stick are the variables"
        );
        for loss in [
            Loss::Squared,
            Loss::Huber { k: 3.0 },
            Loss::Cauchy { k: 3.0 },
        ] {
            let lin = problem.linearise(&poses, &loss).unwrap();
            let h = 1e-7;
            let mut worst: f64 = 0.0;
            for k in 0..problem.dim() {
                let mut d = DVector::zeros(problem.dim());
                d[k] = h;
                let plus = problem.cost(&problem.retract(&poses, &d), &loss).unwrap();
                let minus = problem.cost(&problem.retract(&poses, &-d), &loss).unwrap();
                let numeric = (plus - minus) / (4.0 * h);
                worst = worst.max((numeric - lin.g[k]).abs() / (1.0 + lin.g[k].abs()));
            }
            assert!(worst < 1e-4, "{loss:?}: relative gradient error {worst:e}");
            // For least squares H is JᵀJ: check it against differences of the gradient.
            if loss == Loss::Squared {
                for k in [0, 4, 8, 15] {
                    let mut d = DVector::zeros(problem.dim());
                    d[k] = 1e-6;
                    let gp = problem
                        .linearise(&problem.retract(&poses, &d), &loss)
                        .unwrap()
                        .g;
                    let gm = problem
                        .linearise(&problem.retract(&poses, &-d), &loss)
                        .unwrap()
                        .g;
                    let column = (gp - gm) / 2e-6;
                    // Gauss–Newton drops the second-order terms Σ r ∂²r, small at small r but
                    // not zero here: compare loosely.
                    let err = (column - lin.h.column(k)).norm() / lin.h.column(k).norm();
                    assert!(err < 0.05, "H column {k}: {err}");
                }
            }
        }
    }
}
