//! Initialisation by graph paths (paper section 3.1.1: "if at least one path exists between any
//! two nodes, the relative pose between them can be estimated").
//!
//! The graph's vertices are the rigid groups. Its edges are
//! - one per (camera, marker) pair seen in the frame, in different groups: the marker's pose in
//!   the camera from all the pair's tags ([`crate::planar_pose`]: IPPE, both solutions refined);
//! - one per constraint with a covariance between different groups.
//!
//! From the world's group, every reachable group gets its pose along the *best-conditioned*
//! path: Dijkstra with an edge cost equal to the predicted variance of the edge's far node
//! position in its near node's frame — for an observation, the trace (m²) of the covariance of
//! the marker origin in the camera at σ_u, `tr(J P Jᵀ)`, J = [−[t]×, I], P the single-marker
//! pose covariance; for a constraint the same quantity from its own covariance. Why this cost:
//! it is what the single-marker solution already gives; along a chain of independent relative
//! poses the position variances add, so a path's cost approximates its end's position variance;
//! and it ranks edges by what matters most — depth variance grows as distance⁴, so a far or
//! small marker is avoided when a better view exists. It ignores the lever arm of rotation
//! errors along the path, which the bundle adjustment then accounts for exactly.
//!
//! IPPE ambiguity: a marker seen small or face-on has two poses that fit its own corners almost
//! equally well (see [`crate::marker_pose`]). For every *ambiguous* edge on the chosen tree, the
//! alternative is tried, and the combination with the lowest total robust cost over all the
//! frame's observations and constraints under the resulting initial poses is kept: a loop (a
//! second camera seeing the marker, a second marker seen by the camera) makes the wrong mirror
//! solution visible in the other observations. All 2ᵏ combinations are tried for k ≤
//! [`crate::SolveSettings::max_exhaustive_ambiguities`] ambiguous tree edges, a greedy pass of
//! single flips beyond.
//!
//! Groups not reachable from the world are left without an estimate (reported as unobserved by
//! the solve, not an error).

use digsight_vision::CameraError;
use nalgebra::{Isometry3, Point2, Point3};

use crate::bundle_adjustment::SolveSettings;
use crate::graph::{ConstraintId, Network, NodeId, constraint_residual};
use crate::marker_pose::{MarkerPoseError, planar_pose};
use crate::observation::{Resolved, corner_error};
use crate::robust::Loss;
use crate::se3::point_jacobian_wrt_pose;

/// The cost of one corner behind its camera when judging a combination: that of a corner
/// 1000 σ off, i.e. far worse than any real detection, but finite so that combinations can
/// still be compared.
const BEHIND_CAMERA_S: f64 = 1e3;

/// Where an edge of the initialisation graph comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum EdgeSource {
    /// A camera's view of a marker, from these tags.
    Observation {
        camera: NodeId,
        marker: NodeId,
        tag_ids: Vec<u32>,
    },
    /// A constraint with a covariance.
    Constraint(ConstraintId),
}

/// An edge between two rigid groups, each named by its root node.
#[derive(Debug, Clone, PartialEq)]
pub struct InitEdge {
    pub source: EdgeSource,
    /// Root of the camera's (or constraint's a) group.
    pub from: NodeId,
    /// Root of the marker's (or constraint's b) group.
    pub to: NodeId,
    /// Dijkstra cost: predicted position variance of the edge, m² (see the module docs).
    pub cost: f64,
    /// The single-marker ambiguity ratio (∞ for constraints and unambiguous views).
    pub ambiguity_ratio: f64,
    /// Whether the edge's two IPPE solutions were both candidates.
    pub ambiguous: bool,
    /// Whether the edge is on the tree of best paths from the world.
    pub in_tree: bool,
    /// Whether the initial poses use the edge's alternative (second-best) solution.
    pub flipped: bool,
    /// `T_from_to` for the best solution and, if any, the alternative.
    candidates: Vec<Isometry3<f64>>,
}

impl InitEdge {
    /// `T_from_to` as used (best, or alternative if flipped).
    pub fn relative_pose(&self) -> Isometry3<f64> {
        self.candidates[usize::from(self.flipped)]
    }
}

/// A (camera, marker) pair whose single-marker pose failed: no edge, its observations are used by
/// the bundle adjustment only if other paths reach both groups.
#[derive(Debug, Clone, PartialEq)]
pub struct PairFailure {
    pub camera: NodeId,
    pub marker: NodeId,
    pub error: MarkerPoseError,
}

/// The initial poses and how they were found.
#[derive(Debug, Clone)]
pub struct Initialisation {
    /// `T_world_root` per node index, for group roots that were reached.
    pub(crate) group_pose: Vec<Option<Isometry3<f64>>>,
    edges: Vec<InitEdge>,
    failures: Vec<PairFailure>,
    combinations: usize,
    cost: f64,
}

impl Initialisation {
    /// Every edge built, tree or not.
    pub fn edges(&self) -> &[InitEdge] {
        &self.edges
    }

    pub fn failures(&self) -> &[PairFailure] {
        &self.failures
    }

    /// How many combinations of ambiguous solutions were evaluated (1 if none was ambiguous).
    pub fn combinations_tried(&self) -> usize {
        self.combinations
    }

    /// Total robust cost (whitened, Σ ρ) of the chosen initial poses.
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// The initial `T_world_node`, if its group was reached.
    pub fn pose(&self, net: &Network, node: NodeId) -> Option<Isometry3<f64>> {
        let i = net.check(node).ok()?;
        Some(self.group_pose[net.root_of(i)]? * net.t_root(i))
    }
}

/// Initial poses of the frame's reachable groups; see the module documentation.
pub(crate) fn initialise(
    net: &Network,
    observations: &[Resolved],
    settings: &SolveSettings,
) -> Initialisation {
    let mut edges = Vec::new();
    let mut failures = Vec::new();

    // One edge per (camera, marker) pair, in order of first appearance.
    let mut pairs: Vec<((usize, usize), Vec<usize>)> = Vec::new();
    for (k, o) in observations.iter().enumerate() {
        match pairs.iter_mut().find(|(p, _)| *p == (o.camera, o.marker)) {
            Some((_, list)) => list.push(k),
            None => pairs.push(((o.camera, o.marker), vec![k])),
        }
    }
    for ((cam, marker), list) in &pairs {
        let (rc, rm) = (net.root_of(*cam), net.root_of(*marker));
        if rc == rm {
            // A camera rigidly joined to the marker it sees says nothing about any group's pose.
            continue;
        }
        let model = observations[list[0]].model;
        let mut points: Vec<Point3<f64>> = Vec::with_capacity(4 * list.len());
        let mut pixels: Vec<Point2<f64>> = Vec::with_capacity(4 * list.len());
        for &k in list {
            points.extend_from_slice(&observations[k].points);
            pixels.extend_from_slice(&observations[k].pixels);
        }
        let pose = match planar_pose(model, &points, &pixels, &settings.marker_pose) {
            Ok(p) => p,
            Err(error) => {
                failures.push(PairFailure {
                    camera: net.id(*cam),
                    marker: net.id(*marker),
                    error,
                });
                continue;
            }
        };
        let to_groups =
            |t_c_m: &Isometry3<f64>| net.t_root(*cam) * t_c_m * net.t_root(*marker).inverse();
        let mut candidates = vec![to_groups(&pose.best.t_camera_marker)];
        if let Some(alt) = &pose.alternative {
            candidates.push(to_groups(&alt.t_camera_marker));
        }
        let p = pose.best.covariance(settings.sigma_u_px);
        let j =
            point_jacobian_wrt_pose(&Point3::from(pose.best.t_camera_marker.translation.vector));
        let cost = (j * p * j.transpose()).trace();
        if !cost.is_finite() {
            continue;
        }
        edges.push(InitEdge {
            source: EdgeSource::Observation {
                camera: net.id(*cam),
                marker: net.id(*marker),
                tag_ids: list.iter().map(|&k| observations[k].tag_id).collect(),
            },
            from: net.id(rc),
            to: net.id(rm),
            cost,
            ambiguity_ratio: pose.ambiguity_ratio,
            ambiguous: pose.ambiguous && candidates.len() == 2,
            in_tree: false,
            flipped: false,
            candidates,
        });
    }
    for (k, c) in net.constraints().iter().enumerate() {
        let Some(p) = &c.covariance else { continue };
        let (ia, ib) = (c.a.index(), c.b.index());
        let (ra, rb) = (net.root_of(ia), net.root_of(ib));
        if ra == rb {
            continue;
        }
        let j = point_jacobian_wrt_pose(&Point3::from(c.t_a_b.translation.vector));
        edges.push(InitEdge {
            source: EdgeSource::Constraint(ConstraintId(k)),
            from: net.id(ra),
            to: net.id(rb),
            cost: (j * p * j.transpose()).trace(),
            ambiguity_ratio: f64::INFINITY,
            ambiguous: false,
            in_tree: false,
            flipped: false,
            candidates: vec![net.t_root(ia) * c.t_a_b * net.t_root(ib).inverse()],
        });
    }

    // Dijkstra over group roots from the world's (0). Dense O(V·E): a network has tens of
    // groups, not thousands.
    let n = net.node_count();
    let mut dist = vec![f64::INFINITY; n];
    let mut parent: Vec<Option<usize>> = vec![None; n];
    let mut done = vec![false; n];
    let mut order = Vec::new();
    dist[0] = 0.0;
    loop {
        let next = (0..n)
            .filter(|&g| !done[g] && dist[g].is_finite())
            .min_by(|&a, &b| dist[a].total_cmp(&dist[b]));
        let Some(g) = next else { break };
        done[g] = true;
        order.push(g);
        for (e, edge) in edges.iter().enumerate() {
            let (f, t) = (edge.from.index(), edge.to.index());
            let other = if f == g {
                t
            } else if t == g {
                f
            } else {
                continue;
            };
            let d = dist[g] + edge.cost;
            if !done[other] && d < dist[other] {
                dist[other] = d;
                parent[other] = Some(e);
            }
        }
    }
    for e in parent.iter().flatten() {
        edges[*e].in_tree = true;
    }

    let poses_for = |edges: &[InitEdge]| {
        let mut poses: Vec<Option<Isometry3<f64>>> = vec![None; n];
        poses[0] = Some(Isometry3::identity());
        for &g in &order[1..] {
            let e = &edges[parent[g].expect("reached groups have a parent")];
            let t = e.relative_pose();
            poses[g] = if e.to.index() == g {
                poses[e.from.index()].map(|p| p * t)
            } else {
                poses[e.to.index()].map(|p| p * t.inverse())
            };
        }
        poses
    };
    let cost_of = |poses: &[Option<Isometry3<f64>>]| {
        total_cost(
            net,
            observations,
            poses,
            settings.sigma_u_px,
            &settings.loss,
        )
    };

    // Loop consistency for the ambiguous tree edges.
    let ambiguous: Vec<usize> = (0..edges.len())
        .filter(|&e| edges[e].in_tree && edges[e].ambiguous)
        .collect();
    let mut best_cost = cost_of(&poses_for(&edges));
    let mut combinations = 1;
    if ambiguous.len() <= settings.max_exhaustive_ambiguities {
        let mut best_mask = 0usize;
        for mask in 1..(1usize << ambiguous.len()) {
            for (bit, &e) in ambiguous.iter().enumerate() {
                edges[e].flipped = mask & (1 << bit) != 0;
            }
            let c = cost_of(&poses_for(&edges));
            combinations += 1;
            if c < best_cost {
                best_cost = c;
                best_mask = mask;
            }
        }
        for (bit, &e) in ambiguous.iter().enumerate() {
            edges[e].flipped = best_mask & (1 << bit) != 0;
        }
    } else {
        // Greedy: flip one edge at a time, keep a flip that lowers the cost, until none does.
        let mut improved = true;
        while improved {
            improved = false;
            for &e in &ambiguous {
                edges[e].flipped = !edges[e].flipped;
                let c = cost_of(&poses_for(&edges));
                combinations += 1;
                if c < best_cost {
                    best_cost = c;
                    improved = true;
                } else {
                    edges[e].flipped = !edges[e].flipped;
                }
            }
        }
    }
    let group_pose = poses_for(&edges);
    Initialisation {
        group_pose,
        edges,
        failures,
        combinations,
        cost: best_cost,
    }
}

/// Σ ρ over every corner whose camera and marker groups are posed, plus Σ ‖L⁻¹ r‖² over the
/// posed constraints. Poses are `T_world_root` per node index.
pub(crate) fn total_cost(
    net: &Network,
    observations: &[Resolved],
    poses: &[Option<Isometry3<f64>>],
    sigma: f64,
    loss: &Loss,
) -> f64 {
    let pose_of = |i: usize| poses[net.root_of(i)].map(|p| p * net.t_root(i));
    let behind = loss.rho(BEHIND_CAMERA_S * BEHIND_CAMERA_S);
    let mut cost = 0.0;
    for o in observations {
        let (Some(t_c), Some(t_m)) = (pose_of(o.camera), pose_of(o.marker)) else {
            continue;
        };
        for (p, z) in o.points.iter().zip(&o.pixels) {
            cost += match corner_error(o.model, &t_c, &t_m, p, z) {
                Ok(r) => loss.rho(r.norm_squared() / (sigma * sigma)),
                Err(CameraError::BehindCamera { .. }) | Err(_) => behind,
            };
        }
    }
    for c in net.constraints() {
        let Some(w) = &c.sqrt_information else {
            continue;
        };
        let (Some(t_a), Some(t_b)) = (pose_of(c.a.index()), pose_of(c.b.index())) else {
            continue;
        };
        let (r, _) = constraint_residual(&t_a, &t_b, &c.t_a_b);
        cost += (w * r).norm_squared();
    }
    cost
}
