//! The calibration's share of the estimate's uncertainty: the C term of `P_X` (DESIGN.md, "the
//! paper's future work, which we do").
//!
//! The estimator holds the calibration C fixed at its calibrated value (`Z = F(X; Y, C)`): each
//! camera's intrinsics, and every calibrated pose ([`Network::add_calibrated_constraint`]: a
//! camera's pose in its cluster, the stick marker's pose on the stick, a surveyed marker). The
//! calibrated values are wrong by some γ ~ N(0, P_C), and that error reaches the estimate:
//!
//! - through the solve: the residuals change by `J_γ γ`, so `X̂` moves by `D γ` with
//!   `D = −(J̃ᵀJ̃)⁻¹ J̃ᵀ J̃_γ` (J̃ whitened by the measurement covariance) — the paper's
//!   "J_C P_C J_Cᵀ added to the measurement side", `P_X = H⁻¹ Jᵀ P_Z⁻¹ (P_Z + J_C P_C J_Cᵀ)
//!   P_Z⁻¹ J H⁻¹`, written so that no (8k × 8k) matrix is formed;
//! - and directly: a node whose pose in its rigid group is a calibrated pose moves with it by
//!   `G_n γ` (at fixed group poses).
//!
//! A node's working-frame left perturbation is then `e_n = (image part) + (D_g + G_n) γ`, and the
//! covariance of two nodes is `P_img[g_a, g_b] + M_a P_C M_bᵀ` with `M_n = D_g + G_n`. Image noise
//! and calibration error are independent, so the two parts add; they are kept apart so that a
//! caller can say how much of an uncertainty each gives ([`crate::Estimate::point_parts`]).
//!
//! Parameterisation of γ, block by block:
//! - a camera's intrinsics `[fx, fy, cx, cy, k1, k2, p1, p2, k3]`, additive;
//! - a calibrated constraint `T_a_b`: `T_a_b,used = exp(γ_k) T_a_b,true`, left perturbation in
//!   frame a, (rotation, translation), as its covariance. Within its rigid group the constraint
//!   splits the exact constraints' tree in two sides; the side without the world moves (for a
//!   group without the world, b's side: which side moves is a gauge the group's own pose
//!   absorbs). A node n on b's side moves as `T_root_n ← exp(Ad(T_root_a) γ_k) T_root_n`, on a's
//!   side with the opposite sign.
//!
//! First order, like the image part: valid while the calibration error is small against the
//! geometry (a 0.1° rotation is, a metre of survey error is not).

use digsight_vision::CameraError;
use digsight_vision::camera::N_INTRINSICS;
use nalgebra::{DMatrix, Isometry3, Matrix6, SMatrix};

use crate::bundle_adjustment::Problem;
use crate::graph::{Network, NetworkError, constraint_residual};
use crate::observation::corner_jacobians;
use crate::se3::adjoint;

/// What one block of γ perturbs.
#[derive(Debug, Clone, PartialEq)]
enum Block {
    /// A camera's nine intrinsics (node index).
    Intrinsics { camera: usize },
    /// A calibrated constraint's pose: the nodes it moves, relative to frame `a`, with `sign`.
    Mounting {
        a: usize,
        moved: Vec<usize>,
        sign: f64,
    },
}

/// The calibration parameters γ of a network and their covariance P_C (block diagonal: separate
/// calibrations are independent).
#[derive(Debug, Clone)]
pub(crate) struct Parameters {
    /// (offset into γ, block).
    blocks: Vec<(usize, Block)>,
    covariance: DMatrix<f64>,
}

impl Parameters {
    /// Every camera with an intrinsics covariance and every calibrated constraint of `net`.
    pub(crate) fn of(net: &Network) -> Result<Self, NetworkError> {
        let mut blocks = Vec::new();
        let mut covariances: Vec<DMatrix<f64>> = Vec::new();
        let mut offset = 0;
        for i in 0..net.node_count() {
            if let Some(p) = net.intrinsics_covariance(net.id(i)) {
                blocks.push((offset, Block::Intrinsics { camera: i }));
                covariances.push(DMatrix::from_column_slice(9, 9, p.as_slice()));
                offset += N_INTRINSICS;
            }
        }
        for (k, c) in net.constraints().iter().enumerate() {
            let Some(p) = &c.calibration else { continue };
            let (a, b) = (c.a.index(), c.b.index());
            let b_side = side(net, k, b);
            if b_side.contains(&a) {
                return Err(NetworkError::CalibratedLoop {
                    a: net.name_of(a).into(),
                    b: net.name_of(b).into(),
                });
            }
            let (moved, sign) = if b_side.contains(&0) {
                (side(net, k, a), -1.0)
            } else {
                (b_side, 1.0)
            };
            blocks.push((offset, Block::Mounting { a, moved, sign }));
            covariances.push(DMatrix::from_column_slice(6, 6, p.as_slice()));
            offset += 6;
        }
        let mut covariance = DMatrix::zeros(offset, offset);
        for ((start, _), p) in blocks.iter().zip(&covariances) {
            covariance
                .view_mut((*start, *start), (p.nrows(), p.ncols()))
                .copy_from(p);
        }
        Ok(Parameters { blocks, covariance })
    }

    pub(crate) fn dim(&self) -> usize {
        self.covariance.nrows()
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// `G_n`: the derivative (6 × dim) of node n's working-frame left perturbation with respect
    /// to γ at fixed group poses (`poses`: `T_work_root` per node index). None if no calibrated
    /// pose moves the node.
    pub(crate) fn node_sensitivity(
        &self,
        net: &Network,
        poses: &[Option<Isometry3<f64>>],
        n: usize,
    ) -> Option<DMatrix<f64>> {
        let mut g: Option<DMatrix<f64>> = None;
        for (start, block) in &self.blocks {
            let Block::Mounting { a, moved, sign } = block else {
                continue;
            };
            if !moved.contains(&n) {
                continue;
            }
            let t_work_root = poses[net.root_of(n)]?;
            let ad = adjoint(&t_work_root) * adjoint(net.t_root(*a)) * *sign;
            g.get_or_insert_with(|| DMatrix::zeros(6, self.dim()))
                .fixed_view_mut::<6, 6>(0, *start)
                .copy_from(&ad);
        }
        g
    }

    /// Where camera `c`'s intrinsics sit in γ, if they are part of it.
    fn intrinsics_offset(&self, c: usize) -> Option<usize> {
        self.blocks.iter().find_map(|(start, block)| {
            (*block == Block::Intrinsics { camera: c }).then_some(*start)
        })
    }
}

/// The nodes reached from `start` through exact constraints other than constraint `skip`.
fn side(net: &Network, skip: usize, start: usize) -> Vec<usize> {
    let mut seen = vec![start];
    let mut stack = vec![start];
    while let Some(n) = stack.pop() {
        for (k, c) in net.constraints().iter().enumerate() {
            if k == skip || c.covariance.is_some() {
                continue;
            }
            let (a, b) = (c.a.index(), c.b.index());
            let other = if a == n {
                b
            } else if b == n {
                a
            } else {
                continue;
            };
            if !seen.contains(&other) {
                seen.push(other);
                stack.push(other);
            }
        }
    }
    seen
}

/// The calibration part of an estimate: see the module documentation.
#[derive(Debug, Clone)]
pub(crate) struct CalibrationTerm {
    /// `D = dX̂/dγ`, 6·(variables) × dim.
    d: DMatrix<f64>,
    /// `G_n` per node index.
    g: Vec<Option<DMatrix<f64>>>,
    covariance: DMatrix<f64>,
}

impl CalibrationTerm {
    /// The term at the solution `poses` of `problem`, whose image-only covariance is
    /// `covariance = H⁻¹`.
    pub(crate) fn new(
        problem: &Problem,
        poses: &[Option<Isometry3<f64>>],
        parameters: &Parameters,
        covariance: &DMatrix<f64>,
    ) -> Result<Self, CameraError> {
        let net = problem.net;
        let g: Vec<Option<DMatrix<f64>>> = (0..net.node_count())
            .map(|n| parameters.node_sensitivity(net, poses, n))
            .collect();
        let cross = problem.calibration_cross(poses, parameters, &g)?;
        Ok(CalibrationTerm {
            d: -(covariance * cross),
            g,
            covariance: parameters.covariance.clone(),
        })
    }

    /// `M_n = D_g + G_n` for node n in the group of variable `var` (None: the world's group).
    fn sensitivity(&self, n: usize, var: Option<usize>) -> DMatrix<f64> {
        let mut m = match var {
            Some(v) => self.d.rows(6 * v, 6).into_owned(),
            None => DMatrix::zeros(6, self.d.ncols()),
        };
        if let Some(g) = &self.g[n] {
            m += g;
        }
        m
    }

    /// The calibration part `M_a P_C M_bᵀ` of two nodes' working-frame covariance.
    pub(crate) fn block(
        &self,
        a: usize,
        var_a: Option<usize>,
        b: usize,
        var_b: Option<usize>,
    ) -> Matrix6<f64> {
        let m_a = self.sensitivity(a, var_a);
        let m_b = if a == b {
            m_a.clone()
        } else {
            self.sensitivity(b, var_b)
        };
        let p = &m_a * &self.covariance * m_b.transpose();
        Matrix6::from_iterator(p.iter().copied())
    }

    /// The number of calibration parameters.
    pub(crate) fn dim(&self) -> usize {
        self.covariance.nrows()
    }
}

impl Problem<'_> {
    /// `B = J̃ᵀ J̃_γ` (6·variables × dim), least squares, at `poses`; `g` holds `G_n` per node.
    pub(crate) fn calibration_cross(
        &self,
        poses: &[Option<Isometry3<f64>>],
        parameters: &Parameters,
        g: &[Option<DMatrix<f64>>],
    ) -> Result<DMatrix<f64>, CameraError> {
        let nc = parameters.dim();
        let mut cross = DMatrix::zeros(self.dim(), nc);
        // The pose part of J_γ for a residual whose Jacobian is +J for node `plus` and −J for
        // node `minus`: J (G_plus − G_minus).
        let relative = |plus: usize, minus: usize| -> Option<DMatrix<f64>> {
            match (&g[plus], &g[minus]) {
                (None, None) => None,
                (Some(p), None) => Some(p.clone()),
                (None, Some(m)) => Some(-m),
                (Some(p), Some(m)) => Some(p - m),
            }
        };
        for o in &self.observations {
            let (vm, vc) = (self.var(o.marker), self.var(o.camera));
            if vm == vc {
                continue;
            }
            let t_c = self.node_pose(poses, o.camera);
            let t_m = self.node_pose(poses, o.marker);
            let g_rel = relative(o.marker, o.camera);
            let k_offset = parameters.intrinsics_offset(o.camera);
            let mut j8 = SMatrix::<f64, 8, 6>::zeros();
            let mut jc8 = DMatrix::zeros(8, nc);
            for (k, p) in o.points.iter().enumerate() {
                let (j, dk) = corner_jacobians(o.model, &t_c, &t_m, p)?;
                j8.fixed_rows_mut::<2>(2 * k).copy_from(&j);
                if let Some(g_rel) = &g_rel {
                    jc8.rows_mut(2 * k, 2)
                        .copy_from(&(DMatrix::from_column_slice(2, 6, j.as_slice()) * g_rel));
                }
                if let Some(start) = k_offset {
                    let mut view = jc8.view_mut((2 * k, start), (2, N_INTRINSICS));
                    view += dk;
                }
            }
            let whiten = o.whiten(self.sigma);
            let jw = DMatrix::from_column_slice(8, 6, (whiten * j8).as_slice());
            let block =
                jw.transpose() * (DMatrix::from_column_slice(8, 8, whiten.as_slice()) * jc8);
            add_rows(&mut cross, vm, &block, 1.0);
            add_rows(&mut cross, vc, &block, -1.0);
        }
        for &k in &self.constraints {
            let c = &self.net.constraints()[k];
            let w = c
                .sqrt_information
                .as_ref()
                .expect("filtered in Problem::new");
            let (ia, ib) = (c.a.index(), c.b.index());
            let Some(g_rel) = relative(ib, ia) else {
                continue;
            };
            let (_, d_b) = constraint_residual(
                &self.node_pose(poses, ia),
                &self.node_pose(poses, ib),
                &c.t_a_b,
            );
            let j = DMatrix::from_column_slice(6, 6, (w * d_b).as_slice());
            let block = j.transpose() * (&j * g_rel);
            add_rows(&mut cross, self.var(ib), &block, 1.0);
            add_rows(&mut cross, self.var(ia), &block, -1.0);
        }
        Ok(cross)
    }
}

fn add_rows(cross: &mut DMatrix<f64>, var: Option<usize>, block: &DMatrix<f64>, sign: f64) {
    if let Some(v) = var {
        let mut rows = cross.rows_mut(6 * v, 6);
        rows += block * sign;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bundle_adjustment::{SolveSettings, solve};
    use crate::graph::NodeId;
    use crate::observation::{Frame, TagObservation};
    use crate::se3::exp_se3;
    use crate::testing::camera;
    use digsight_vision::{CameraModel, MarkerBoard, TagFamily};
    use nalgebra::{DVector, Matrix3, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
    use std::f64::consts::FRAC_PI_2;

    /// The calibration's parameters in the order `Parameters::of` lists them: c1's and c2's
    /// intrinsics, then the calibrated poses (c1→cab, world→benchmark, dipper→stick).
    const DIM: usize = 9 + 9 + 6 + 6 + 6;

    struct Site {
        net: Network,
        frame: Frame,
        cab: NodeId,
        c2: NodeId,
        dipper: NodeId,
    }

    fn p_c() -> DMatrix<f64> {
        let mut sigma = DVector::zeros(DIM);
        let intrinsics = [0.8, 0.7, 0.5, 0.6, 2e-3, 4e-3, 1e-4, 1e-4, 0.0];
        for k in 0..9 {
            sigma[k] = intrinsics[k];
            sigma[9 + k] = intrinsics[k] * 1.3;
        }
        let pose = [2e-4, 3e-4, 1e-4, 1e-3, 2e-3, 1.5e-3];
        for k in 0..6 {
            sigma[18 + k] = pose[k];
            sigma[24 + k] = pose[k] * 0.5;
            sigma[30 + k] = pose[k] * 2.0;
        }
        DMatrix::from_diagonal(&sigma.component_mul(&sigma))
    }

    fn block6(p: &DMatrix<f64>, start: usize) -> Matrix6<f64> {
        Matrix6::from_iterator(p.view((start, start), (6, 6)).iter().copied())
    }

    fn block9(p: &DMatrix<f64>, start: usize) -> SMatrix<f64, 9, 9> {
        SMatrix::<f64, 9, 9>::from_iterator(p.view((start, start), (9, 9)).iter().copied())
    }

    fn perturbed(model: &CameraModel, gamma: &DVector<f64>, start: usize) -> CameraModel {
        let mut p = model.params();
        for (k, v) in p.iter_mut().enumerate() {
            *v += gamma[start + k];
        }
        model.with_params(&p)
    }

    fn pose_gamma(gamma: &DVector<f64>, start: usize) -> Isometry3<f64> {
        exp_se3(&Vector6::from_iterator(
            gamma.rows(start, 6).iter().copied(),
        ))
    }

    /// A cab whose frame is calibrated from camera c1 (so the calibration moves the cab, not
    /// the camera), a camera c2 held to the cab by a soft prior, a calibrated (surveyed)
    /// benchmark, and a stick marker calibrated on the dipper. Corners are the true projections
    /// through the true calibration; the network uses the calibration perturbed by γ.
    fn site(gamma: &DVector<f64>) -> Site {
        let truth_model = camera().with_distortion(digsight_vision::Distortion {
            k1: -0.1,
            k2: 0.02,
            ..Default::default()
        });
        let look_north = UnitQuaternion::from_euler_angles(-FRAC_PI_2, 0.0, 0.0);
        let t_w_cab = Isometry3::translation(0.1, -0.2, 2.5);
        let t_c1_cab =
            Isometry3::from_parts(Translation3::new(0.0, 0.1, 0.0), look_north).inverse();
        let t_cab_c2 = Isometry3::from_parts(
            Translation3::new(0.4, 0.0, 0.1),
            look_north * UnitQuaternion::from_euler_angles(0.1, 0.05, 0.0),
        );
        let facing_south = UnitQuaternion::from_euler_angles(-FRAC_PI_2, 0.0, 0.0);
        let t_w_bm = Isometry3::from_parts(Translation3::new(-0.8, 6.0, 1.0), facing_south);
        let t_w_dipper = Isometry3::from_parts(
            Translation3::new(0.7, 7.0, 1.3),
            UnitQuaternion::from_euler_angles(0.05, 0.1, 0.2),
        );
        let t_dipper_stick = Isometry3::from_parts(
            Translation3::new(0.0, -0.3, 0.2),
            facing_south * UnitQuaternion::from_euler_angles(0.2, -0.3, 0.1),
        );

        let mut net = Network::new();
        let m1 = perturbed(&truth_model, gamma, 0);
        let m2 = perturbed(&truth_model, gamma, 9);
        let c1 = net.add_camera("c1", m1).unwrap();
        let c2 = net.add_camera("c2", m2).unwrap();
        let cab = net.add_body("cab").unwrap();
        let dipper = net.add_body("dipper").unwrap();
        let bm = net
            .add_marker(
                "bm",
                MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.3, 0.05, 0),
            )
            .unwrap();
        let stick = net
            .add_marker(
                "stick",
                MarkerBoard::grid(TagFamily::Tag36h11, 1, 2, 0.3, 0.05, 10),
            )
            .unwrap();
        let p = p_c();
        net.set_intrinsics_covariance(c1, block9(&p, 0)).unwrap();
        net.set_intrinsics_covariance(c2, block9(&p, 9)).unwrap();
        net.add_calibrated_constraint(c1, cab, pose_gamma(gamma, 18) * t_c1_cab, block6(&p, 18))
            .unwrap();
        let prior = Matrix6::from_diagonal(&Vector6::new(1e-6, 1e-6, 1e-6, 1e-5, 1e-5, 1e-5));
        net.add_constraint(cab, c2, t_cab_c2, Some(prior)).unwrap();
        net.add_calibrated_constraint(
            net.world(),
            bm,
            pose_gamma(gamma, 24) * t_w_bm,
            block6(&p, 24),
        )
        .unwrap();
        net.add_calibrated_constraint(
            dipper,
            stick,
            pose_gamma(gamma, 30) * t_dipper_stick,
            block6(&p, 30),
        )
        .unwrap();

        let t_w_c1 = t_w_cab * t_c1_cab.inverse();
        let t_w_c2 = t_w_cab * t_cab_c2;
        let t_w_stick = t_w_dipper * t_dipper_stick;
        let mut frame = Frame::new();
        let views = [
            (c1, t_w_c1, bm, t_w_bm),
            (c2, t_w_c2, bm, t_w_bm),
            (c2, t_w_c2, stick, t_w_stick),
        ];
        for (c, t_w_c, m, t_w_m) in views {
            let board = net.marker(m).unwrap().clone();
            let t_c_m = t_w_c.inverse() * t_w_m;
            for tag in board.tags() {
                let corners = board
                    .tag_corners(&tag)
                    .map(|p| truth_model.project(&(t_c_m * p)).unwrap());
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
        Site {
            net,
            frame,
            cab,
            c2,
            dipper,
        }
    }

    fn settings() -> SolveSettings {
        let mut s = SolveSettings::default();
        s.lm.step_tolerance = 1e-13;
        s.lm.cost_tolerance = 1e-30;
        s
    }

    /// Points on the bodies the guidance reads: the teeth on the dipper, a point on the cab
    /// (calibration moves the cab directly), one on c2 (a soft prior to the moved cab).
    fn points(s: &Site) -> [(NodeId, Point3<f64>); 3] {
        [
            (s.dipper, Point3::new(0.3, -1.2, 0.4)),
            (s.cab, Point3::new(-0.5, 0.2, -1.0)),
            (s.c2, Point3::new(0.0, 0.0, 0.5)),
        ]
    }

    #[test]
    fn calibration_part_matches_re_solving_with_a_perturbed_calibration() {
        let zero = DVector::zeros(DIM);
        let base = site(&zero);
        let solution = solve(&base.net, &base.frame, &settings()).unwrap();
        assert_eq!(solution.estimate().calibration_parameters(), DIM);
        let p = p_c();
        for (k, (node, point)) in points(&base).iter().enumerate() {
            // d(world position)/dγ by central differences of whole solves.
            let mut a = nalgebra::Matrix3xX::<f64>::zeros(DIM);
            for j in 0..DIM {
                let h = 0.05 * p[(j, j)].sqrt();
                if p[(j, j)] == 0.0 {
                    continue;
                }
                let position = |sign: f64| {
                    let mut gamma = DVector::zeros(DIM);
                    gamma[j] = sign * h;
                    let s = site(&gamma);
                    let solved = solve(&s.net, &s.frame, &settings()).unwrap();
                    // Node ids belong to their network: the same node of the perturbed site.
                    let (node, point) = points(&s)[k];
                    solved.point(node, &point).unwrap().0
                };
                a.set_column(j, &((position(1.0) - position(-1.0)) / (2.0 * h)));
            }
            let numeric: Matrix3<f64> = &a * &p * a.transpose();
            let parts = solution.estimate().point_parts(*node, point).unwrap();
            let error = (parts.calibration - numeric).abs().max() / numeric.abs().max();
            eprintln!("point {k}: calibration part vs re-solved, relative error {error:e}");
            assert!(
                error < 1e-4,
                "point {k}: relative error {error:e}\nanalytic {}numeric {}",
                parts.calibration,
                numeric
            );
            assert!(
                std::env::var("KEEP").is_ok()
                    || parts.calibration.trace() > 0.1 * parts.image.trace(),
                "point {k}: the calibration matters in this layout"
            );
            let total = solution.point(*node, point).unwrap().1;
            assert!((total - parts.image - parts.calibration).abs().max() < 1e-18);
        }
    }

    #[test]
    fn switched_off_the_estimate_is_the_same_and_the_covariance_the_images_alone() {
        let s = site(&DVector::zeros(DIM));
        let on = solve(&s.net, &s.frame, &settings()).unwrap();
        let mut off_settings = settings();
        off_settings.calibration_covariance = false;
        let off = solve(&s.net, &s.frame, &off_settings).unwrap();
        assert_eq!(off.estimate().calibration_parameters(), 0);
        for (node, point) in points(&s) {
            let a = on.estimate().point_parts(node, &point).unwrap();
            let b = off.estimate().point_parts(node, &point).unwrap();
            assert!((a.position - b.position).norm() < 1e-12);
            assert!((a.image - b.covariance).abs().max() < 1e-18);
            assert_eq!(b.calibration, Matrix3::zeros());
        }
    }

    #[test]
    fn a_calibrated_pose_must_not_close_an_exact_loop() {
        let mut net = Network::new();
        let cab = net.add_body("cab").unwrap();
        let c1 = net.add_camera("c1", camera()).unwrap();
        net.add_constraint(cab, c1, Isometry3::identity(), None)
            .unwrap();
        let err = net
            .add_calibrated_constraint(cab, c1, Isometry3::identity(), Matrix6::identity())
            .unwrap_err();
        assert!(matches!(err, NetworkError::CalibratedLoop { .. }), "{err}");
        // Closed later by an exact constraint: refused when the parameters are formed.
        let c2 = net.add_camera("c2", camera()).unwrap();
        net.add_calibrated_constraint(cab, c2, Isometry3::identity(), Matrix6::identity())
            .unwrap();
        net.add_constraint(c1, c2, Isometry3::identity(), None)
            .unwrap();
        let err = Parameters::of(&net).unwrap_err();
        assert!(matches!(err, NetworkError::CalibratedLoop { .. }), "{err}");
    }

    #[test]
    fn invalid_calibration_covariances_are_refused() {
        let mut net = Network::new();
        let cab = net.add_body("cab").unwrap();
        let c1 = net.add_camera("c1", camera()).unwrap();
        let mut p = Matrix6::identity();
        p[(0, 1)] = 0.5;
        let err = net
            .add_calibrated_constraint(cab, c1, Isometry3::identity(), p)
            .unwrap_err();
        assert!(err.to_string().contains("not symmetric"), "{err}");
        let err = net
            .add_calibrated_constraint(cab, c1, Isometry3::identity(), -Matrix6::identity())
            .unwrap_err();
        assert!(err.to_string().contains("semi-definite"), "{err}");
        let err = net
            .set_intrinsics_covariance(cab, SMatrix::<f64, 9, 9>::identity())
            .unwrap_err();
        assert!(matches!(err, NetworkError::NotACamera { .. }), "{err}");
        // Zero variance (a parameter held fixed) is allowed.
        net.set_intrinsics_covariance(c1, SMatrix::<f64, 9, 9>::zeros())
            .unwrap();
        let _ = Vector3::<f64>::zeros();
    }
}
