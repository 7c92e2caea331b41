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
//! the marker origin in the camera at σ_u, `tr(J P Jᵀ)`, `J = [−[t]×, I]`, P the single-marker
//! pose covariance; for a constraint the same quantity from its own covariance. Why this cost:
//! it is what the single-marker solution already gives; along a chain of independent relative
//! poses the position variances add, so a path's cost approximates its end's position variance;
//! and it ranks edges by what matters most — depth variance grows as distance⁴, so a far or
//! small marker is avoided when a better view exists. It ignores the lever arm of rotation
//! errors along the path, which the bundle adjustment then accounts for exactly.
//!
//! IPPE ambiguity: a marker seen small or face-on has two poses that fit its own corners almost
//! equally well (see [`crate::marker_pose`]). For every *ambiguous* edge on the chosen tree (its
//! own Δχ² between the two below [`AMBIGUITY_MARGIN`]), the
//! alternative is tried, and the combination with the lowest total robust cost over all the
//! frame's observations and constraints is kept: a loop (a second camera seeing the marker, a
//! second marker seen by the camera) makes the wrong mirror solution visible in the other
//! observations. Each combination is scored by the cost *after* the bundle adjustment has
//! refined it, not at its initial poses: under an initial pose a second camera's residuals are
//! dominated by the depth error both mirror candidates share (several pixels at 8 m for a small
//! tag), which swamps the rotation difference the loop is there to reveal — with that score the
//! wrong candidate was kept in a test (a 0.15 m tag at 8 m, a second camera 37° aside) where the
//! second camera plainly rules it out.
//! All 2ᵏ combinations are tried for k ≤ [`crate::SolveSettings::max_exhaustive_ambiguities`]
//! ambiguous tree edges, greedy single flips beyond. Each ambiguous edge keeps the cost margin
//! to its other solution: without a loop it is small (the mirror fits almost as well) and the
//! solve reports the ambiguity as unresolved.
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

/// Below this margin Δχ² (whitened Σρ of the other solution minus the chosen one's) the data
/// do not tell an edge's two IPPE solutions apart, so the edge is a flip candidate, and if no
/// loop raises the margin of the converged solves above it the solve reports the ambiguity as
/// unresolved ([`crate::Solution::unresolved_ambiguities`]).
///
/// Why 16 (a 4σ-equivalent in one degree of freedom, likelihood ratio e⁻⁸): measured over 5000
/// noisy views each (σ_u = 0.2 px) of prototype.md's single 0.46 m tags, the best solution was
/// the mirror one in 21 views of the benchmark at 8 m (largest margin 7.1), 493 of the stick
/// marker at 10 m (largest 11.5) and 1605 at 15 m (largest 7.2); the 2×2 board never. The
/// single-marker ratio test ([`crate::DEFAULT_AMBIGUITY_THRESHOLD`]) missed one such flip at a
/// ratio of 4.45: with one tag's 2 residual degrees of freedom, a ratio of fit is too variable,
/// a difference of χ² is what the likelihood compares.
pub const AMBIGUITY_MARGIN: f64 = 16.0;

/// The cost of one corner behind its camera when judging a combination: that of a corner
/// 1000 σ off, i.e. far worse than any real detection, but finite so that combinations can
/// still be compared.
pub(crate) const BEHIND_CAMERA_S: f64 = 1e3;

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
    /// The single-marker ambiguity ratio (RMS of the alternative / best; ∞ for constraints and
    /// views with one minimum). For information: the candidacy uses `own_margin`.
    pub ambiguity_ratio: f64,
    /// The edge's own Δχ² between its two solutions: `N (rms_alt² − rms_best²) / σ_u²` over
    /// its N corners (∞ without an alternative).
    pub own_margin: f64,
    /// Whether both solutions were candidates: an alternative exists and `own_margin` is below
    /// [`AMBIGUITY_MARGIN`].
    pub ambiguous: bool,
    /// Whether the edge is on the tree of best paths from the world.
    pub in_tree: bool,
    /// Whether the initial poses use the edge's alternative (second-best) solution.
    pub flipped: bool,
    /// For an ambiguous tree edge: how much higher the converged robust cost (Σρ, whitened) is
    /// with this edge's other solution — a log-likelihood ratio ×2 between the two mirror
    /// explanations. ∞ if both converge to the same minimum (a loop pulls the wrong one back)
    /// and for edges that are not ambiguous tree edges. See [`AMBIGUITY_MARGIN`].
    pub flip_margin: f64,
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
    /// Group roots in the order Dijkstra reached them (the world's first) and the tree edge
    /// that reached each.
    order: Vec<usize>,
    parent: Vec<Option<usize>>,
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

    /// How many combinations of ambiguous tree edges' solutions were scored (1 if none was
    /// ambiguous).
    pub fn combinations_tried(&self) -> usize {
        self.combinations
    }

    /// Total robust cost (whitened, Σ ρ) at the initial poses of the all-best combination.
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
        let sigma2 = settings.sigma_u_px * settings.sigma_u_px;
        let own_margin = pose.alternative.as_ref().map_or(f64::INFINITY, |alt| {
            points.len() as f64 * (alt.rms_px.powi(2) - pose.best.rms_px.powi(2)) / sigma2
        });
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
            own_margin,
            ambiguous: candidates.len() == 2 && own_margin < AMBIGUITY_MARGIN,
            in_tree: false,
            flipped: false,
            flip_margin: f64::INFINITY,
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
            own_margin: f64::INFINITY,
            ambiguous: false,
            in_tree: false,
            flipped: false,
            flip_margin: f64::INFINITY,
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

    let mut init = Initialisation {
        group_pose: Vec::new(),
        edges,
        failures,
        order,
        parent,
        combinations: 1,
        cost: 0.0,
    };
    init.group_pose = init.tree_poses();
    init.cost = total_cost(
        net,
        observations,
        &init.group_pose,
        settings.sigma_u_px,
        &settings.loss,
    );
    init
}

impl Initialisation {
    /// `T_world_root` along the tree with the edges' current choices.
    fn tree_poses(&self) -> Vec<Option<Isometry3<f64>>> {
        let mut poses: Vec<Option<Isometry3<f64>>> = vec![None; self.parent.len()];
        poses[0] = Some(Isometry3::identity());
        for &g in &self.order[1..] {
            let Some(e) = self.parent[g].map(|e| &self.edges[e]) else {
                continue;
            };
            let t = e.relative_pose();
            poses[g] = if e.to.index() == g {
                poses[e.from.index()].map(|p| p * t)
            } else {
                poses[e.to.index()].map(|p| p * t.inverse())
            };
        }
        poses
    }

    /// The initial poses with those of the reached groups of `start`'s nodes (`T_world_node`)
    /// replaced; the world's group and unreached groups keep theirs.
    pub(crate) fn poses_from(
        &self,
        net: &Network,
        start: &[(NodeId, Isometry3<f64>)],
    ) -> Result<Vec<Option<Isometry3<f64>>>, crate::NetworkError> {
        let mut poses = self.group_pose.clone();
        for (node, t_world_node) in start {
            let i = net.check(*node)?;
            let root = net.root_of(i);
            if root != 0 && poses[root].is_some() {
                poses[root] = Some(t_world_node * net.t_root(i).inverse());
            }
        }
        Ok(poses)
    }

    /// Chooses among the ambiguous tree edges' solutions by loop consistency (module docs).
    ///
    /// `score` evaluates the initial poses of one combination — the solve refines them to
    /// convergence and returns the robust cost there, because the cost at the *initial* poses
    /// misjudges: a second camera's residuals under an initial pose are dominated by the depth
    /// error both mirror candidates share (several pixels at 8 m for a small tag), which swamps
    /// the rotation difference the loop is there to reveal. `same` tells whether two scored
    /// combinations reached the same minimum. Returns the chosen combination's score and sets
    /// each ambiguous edge's `flipped` and `flip_margin`.
    pub(crate) fn resolve_ambiguities<S>(
        &mut self,
        max_exhaustive: usize,
        mut score: impl FnMut(&[Option<Isometry3<f64>>]) -> S,
        cost: impl Fn(&S) -> f64,
        same: impl Fn(&S, &S) -> bool,
    ) -> S {
        let ambiguous: Vec<usize> = (0..self.edges.len())
            .filter(|&e| self.edges[e].in_tree && self.edges[e].ambiguous)
            .collect();
        let k = ambiguous.len();
        let mut evaluated: Vec<(Vec<bool>, S)> = Vec::new();
        let mut eval = |this: &mut Self, choice: &[bool], evaluated: &mut Vec<(Vec<bool>, S)>| {
            if evaluated.iter().any(|(c, _)| c == choice) {
                return;
            }
            for (&e, &f) in ambiguous.iter().zip(choice) {
                this.edges[e].flipped = f;
            }
            let s = score(&this.tree_poses());
            evaluated.push((choice.to_vec(), s));
        };
        let cost_of = |evaluated: &[(Vec<bool>, S)], choice: &[bool]| {
            evaluated
                .iter()
                .find(|(c, _)| c == choice)
                .map_or(f64::INFINITY, |(_, s)| cost(s))
        };
        // Lower by more than rounding: two starts that reach the same minimum differ in cost by
        // ~1e-12 relative, and the fewer-flips combination met first should then stay.
        let lower = |a: f64, b: f64| a < b - 1e-9 * (1.0 + b.abs());
        let mut best = vec![false; k];
        eval(self, &best, &mut evaluated);
        if k > 0 && k <= max_exhaustive {
            for mask in 1..(1usize << k) {
                let choice: Vec<bool> = (0..k).map(|b| mask & (1 << b) != 0).collect();
                eval(self, &choice, &mut evaluated);
                if lower(cost_of(&evaluated, &choice), cost_of(&evaluated, &best)) {
                    best = choice;
                }
            }
        } else if k > 0 {
            // Greedy single flips until none lowers the cost; the last pass has then
            // evaluated every single flip of the result, which the margins need.
            let mut improved = true;
            while improved {
                improved = false;
                for b in 0..k {
                    let mut choice = best.clone();
                    choice[b] = !choice[b];
                    eval(self, &choice, &mut evaluated);
                    if lower(cost_of(&evaluated, &choice), cost_of(&evaluated, &best)) {
                        best = choice;
                        improved = true;
                    }
                }
            }
        }
        self.combinations = evaluated.len();
        let position = |evaluated: &[(Vec<bool>, S)], choice: &[bool]| {
            evaluated.iter().position(|(c, _)| c == choice)
        };
        let chosen = position(&evaluated, &best).expect("evaluated");
        for (b, &e) in ambiguous.iter().enumerate() {
            let mut other = best.clone();
            other[b] = !other[b];
            self.edges[e].flip_margin = match position(&evaluated, &other) {
                Some(o) if same(&evaluated[o].1, &evaluated[chosen].1) => f64::INFINITY,
                Some(o) => cost(&evaluated[o].1) - cost(&evaluated[chosen].1),
                None => f64::NAN,
            };
            self.edges[e].flipped = best[b];
        }
        self.group_pose = self.tree_poses();
        evaluated.swap_remove(chosen).1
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
