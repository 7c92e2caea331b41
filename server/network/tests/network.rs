//! The camera-marker network estimator on the reference scenes of `shared/scenes/prototype.md`:
//! exact recovery, Monte-Carlo consistency of the covariance (NEES), outlier rejection, loops,
//! exact against uncertain constraints, prediction against the solve, the IPPE ambiguity resolved
//! by a loop, and typed errors. Synthetic corners: true projections plus seeded Gaussian noise.

mod common;

use common::{DEG, Gaussian, Layout, Scene, SceneOptions, paper_camera, pose_error, prototype};
use digsight_network::{
    Frame, Network, ObservationError, ObservationStatus, Pairs, PredictError, PredictSettings,
    Prediction, SolveError, SolveSettings, chi_square_quantile, predict, solve,
};
use digsight_vision::render::placement::{facing, look_at, turned};
use digsight_vision::{MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Vector3, Vector6};

const SIGMA: f64 = 0.2;

fn listed(scene: &Scene) -> PredictSettings {
    PredictSettings {
        sigma_u_px: SIGMA,
        pairs: Pairs::Listed(scene.pairs.clone()),
        ..PredictSettings::default()
    }
}

fn predicted(scene: &Scene) -> Prediction {
    predict(&scene.net, &scene.truth(), &listed(scene)).expect("prediction")
}

fn origin() -> Point3<f64> {
    Point3::origin()
}

fn relative_difference<const R: usize, const C: usize>(
    a: &nalgebra::SMatrix<f64, R, C>,
    b: &nalgebra::SMatrix<f64, R, C>,
) -> f64 {
    (a - b).norm() / b.norm()
}

#[test]
fn exact_data_recovers_the_prototype_layouts_exactly() {
    for layout in [Layout::A, Layout::B] {
        for d in [5.0, 10.0, 15.0] {
            let scene = prototype(SceneOptions::new(layout, d));
            let frame = scene.frame(0.0, &mut Gaussian::new(0));
            let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
            assert!(sol.converged(), "{layout:?} {d}");
            assert!(sol.rejected().is_empty());
            assert!(sol.rms_px() < 1e-9, "{layout:?} {d}: rms {}", sol.rms_px());
            for node in [
                scene.cab,
                scene.bench,
                scene.stick_camera,
                scene.stick_marker,
            ] {
                let (rot, pos) = pose_error(&scene.world_pose(node), &sol.pose(node).unwrap());
                assert!(
                    rot < 1e-9 && pos < 1e-9,
                    "{layout:?} d={d} {:?}: {rot:e} rad {pos:e} m",
                    scene.net.node(node).unwrap().name
                );
            }
            eprintln!(
                "{layout:?} d={d:>4}: {} LM iterations, {} initialisation combinations",
                sol.iterations(),
                sol.initialisation().combinations_tried()
            );
        }
    }
}

/// Monte Carlo statistics of the stick marker's world position over `trials` noisy frames.
struct Nees {
    /// Mean NEES over the trials in the true solution's basin, and its 95 % band.
    mean: f64,
    lo: f64,
    hi: f64,
    /// Mean NEES over all trials, mirror solutions included.
    mean_all: f64,
    sigma_z_predicted: f64,
    sigma_z_observed: f64,
    largest_predicted: f64,
    mean_solve_nees: f64,
    rejected: usize,
    /// Trials that converged to the benchmark's IPPE mirror pose, and how many of them the
    /// solution flagged as an unresolved ambiguity.
    mirrors: usize,
    mirrors_flagged: usize,
    /// Trials flagged unresolved (mirror or not).
    flagged: usize,
}

fn monte_carlo(scene: &Scene, trials: usize, seed: u64) -> Nees {
    let prediction = predicted(scene);
    let (p_true, cov) = prediction.point(scene.stick_marker, &origin()).unwrap();
    assert!((p_true - scene.world_pose(scene.stick_marker) * origin()).norm() < 1e-12);
    let info = cov.try_inverse().expect("a determined position");
    // The benchmark view's two minima are ~2 × 10.7° apart in layout A (the tag is seen 10.7°
    // from face-on), and the cab's rotation 1σ is 0.8°: a cab rotation error beyond 5° is the
    // other minimum, not noise.
    let mirror_rotation = 5.0 * DEG;
    let mut noise = Gaussian::new(seed);
    let settings = SolveSettings::default();
    let (mut nees, mut nees_all, mut solve_nees, mut z2, mut rejected) = (0.0, 0.0, 0.0, 0.0, 0);
    let (mut mirrors, mut mirrors_flagged, mut flagged, mut core) = (0, 0, 0, 0);
    for _ in 0..trials {
        let frame = scene.frame(SIGMA, &mut noise);
        let sol = solve(&scene.net, &frame, &settings).unwrap();
        assert!(sol.converged());
        rejected += sol.rejected().len();
        let unresolved = !sol.unresolved_ambiguities().is_empty();
        flagged += usize::from(unresolved);
        let (p, p_cov) = sol.point(scene.stick_marker, &origin()).unwrap();
        let e = p - p_true;
        let trial_nees = (e.transpose() * info * e)[0];
        nees_all += trial_nees;
        let d_cab = digsight_network::local_left(
            &scene.world_pose(scene.cab),
            &sol.pose(scene.cab).unwrap(),
        );
        if d_cab.fixed_rows::<3>(0).norm() > mirror_rotation {
            mirrors += 1;
            mirrors_flagged += usize::from(unresolved);
            continue;
        }
        core += 1;
        nees += trial_nees;
        solve_nees += (e.transpose() * p_cov.try_inverse().unwrap() * e)[0];
        z2 += e.z * e.z;
    }
    let n = core as f64;
    Nees {
        mean: nees / n,
        lo: chi_square_quantile(3.0 * n, 0.025) / n,
        hi: chi_square_quantile(3.0 * n, 0.975) / n,
        mean_all: nees_all / trials as f64,
        sigma_z_predicted: cov[(2, 2)].sqrt(),
        sigma_z_observed: (z2 / n).sqrt(),
        largest_predicted: prediction
            .largest_uncertainty(scene.stick_marker, &origin())
            .unwrap()
            .0,
        mean_solve_nees: solve_nees / n,
        rejected,
        mirrors,
        mirrors_flagged,
        flagged,
    }
}

#[test]
fn monte_carlo_nees_of_the_stick_marker_is_in_the_chi_square_band() {
    let trials = 600;
    eprintln!(
        "σ_u = {SIGMA} px, {trials} trials each; stick marker world position vs its predicted \
         3×3 covariance (NEES over the trials in the true basin; 'all' includes mirror poses)"
    );
    eprintln!(
        "layout    d | σ_z pred | σ_z obs | largest σ | mean NEES [95% band]  | NEES all | \
         w/ solve cov | mirrors (flagged) | flagged | rejected"
    );
    let mut failures = Vec::new();
    for layout in [Layout::A, Layout::B] {
        for (k, d) in [5.0, 10.0, 15.0].into_iter().enumerate() {
            let scene = prototype(SceneOptions::new(layout, d));
            let r = monte_carlo(&scene, trials, 1000 + 10 * k as u64 + layout as u64);
            eprintln!(
                "{layout:?}      {d:>4} | {:>5.2} cm | {:>4.2} cm | {:>6.2} cm | {:.3} [{:.3}, {:.3}] | \
                 {:>8.2} | {:>12.3} | {:>9} ({}) | {:>7} | {}",
                r.sigma_z_predicted * 100.0,
                r.sigma_z_observed * 100.0,
                r.largest_predicted * 100.0,
                r.mean,
                r.lo,
                r.hi,
                r.mean_all,
                r.mean_solve_nees,
                r.mirrors,
                r.mirrors_flagged,
                r.flagged,
                r.rejected
            );
            if !(r.mean > r.lo && r.mean < r.hi) {
                failures.push(format!("{layout:?} d={d}: mean NEES {:.3}", r.mean));
            }
            // A mirror solution is never silent: the solution reports the ambiguity.
            if r.mirrors_flagged != r.mirrors {
                failures.push(format!("{layout:?} d={d}: unflagged mirror solutions"));
            }
            // Layout A's single face-on benchmark tag flips now and then (the mirror pose fits
            // its corners better: no single-frame estimator can avoid it); layout B's board
            // never may, and there every trial counts.
            let allowed = match layout {
                Layout::A => trials / 50,
                Layout::B => 0,
            };
            if r.mirrors > allowed {
                failures.push(format!("{layout:?} d={d}: {} mirror solutions", r.mirrors));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

#[test]
fn a_tag_shifted_by_20_px_is_rejected_and_the_estimate_stays_within_3_sigma() {
    let scene = prototype(SceneOptions::new(Layout::B, 10.0));
    let prediction = predicted(&scene);
    let (p_true, cov) = prediction.point(scene.stick_marker, &origin()).unwrap();
    let info = cov.try_inverse().unwrap();
    // 3σ of a 3-D Gaussian: the χ²(3) quantile at the 1-D 3σ probability 0.9973.
    let bound = chi_square_quantile(3.0, 0.9973);
    for (seed, shifted_tag) in [(1u64, 2u32), (2, 0), (3, 3), (4, 1), (5, 2)] {
        let mut noise = Gaussian::new(seed);
        let mut frame = Frame::new();
        let mut bench = scene.detections(scene.bench, scene.benchmark, SIGMA, &mut noise);
        for d in bench.iter_mut().filter(|d| d.id == shifted_tag) {
            for c in d.corners.iter_mut() {
                c.x += 20.0;
            }
        }
        frame
            .add_detections(&scene.net, scene.bench, &bench)
            .unwrap();
        let stick = scene.detections(scene.stick_camera, scene.stick_marker, SIGMA, &mut noise);
        frame
            .add_detections(&scene.net, scene.stick_camera, &stick)
            .unwrap();
        let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
        let rejected: Vec<_> = sol
            .rejected()
            .iter()
            .map(|r| (r.camera, r.marker, r.tag_id))
            .collect();
        assert_eq!(
            rejected,
            vec![(scene.bench, scene.benchmark, shifted_tag)],
            "seed {seed}"
        );
        let chi2 = sol.rejected()[0].chi2;
        let (p, _) = sol.point(scene.stick_marker, &origin()).unwrap();
        let e = p - p_true;
        let nees = (e.transpose() * info * e)[0];
        eprintln!(
            "seed {seed}, tag {shifted_tag} shifted: χ² {chi2:.0} (gate {:.1}), {} rounds, \
             stick error {:.2} cm, NEES {nees:.2} (3σ bound {bound:.2}), rms {:.3} px",
            sol.gate_chi2(),
            sol.rounds(),
            e.norm() * 100.0,
            sol.rms_px()
        );
        assert!(chi2 > 1000.0);
        assert!(nees < bound, "seed {seed}: NEES {nees}");
        let report = sol
            .observations()
            .iter()
            .find(|o| o.tag_id == shifted_tag)
            .unwrap();
        assert_eq!(report.status, ObservationStatus::Rejected);
        assert!(report.rms_px.unwrap() > 10.0);
        assert!(sol.rms_px() < 0.5);
    }
}

#[test]
fn a_third_camera_seeing_the_stick_marker_shrinks_predicted_and_observed_covariance() {
    let trials = 400;
    let mut results = Vec::new();
    for third in [false, true] {
        let scene = prototype(SceneOptions {
            third_camera: third,
            ..SceneOptions::new(Layout::B, 10.0)
        });
        let prediction = predicted(&scene);
        let (p_true, cov) = prediction.point(scene.stick_marker, &origin()).unwrap();
        let mut noise = Gaussian::new(77);
        let mut scatter = Matrix3::zeros();
        for _ in 0..trials {
            let frame = scene.frame(SIGMA, &mut noise);
            let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
            let e = sol.point(scene.stick_marker, &origin()).unwrap().0 - p_true;
            scatter += e * e.transpose();
        }
        scatter /= trials as f64;
        results.push((cov, scatter));
    }
    let [(cov2, obs2), (cov3, obs3)] = [results[0], results[1]];
    let difference = (cov2 - cov3).symmetric_eigen().eigenvalues;
    eprintln!(
        "trace of the stick position covariance, cm²: predicted {:.3} → {:.3}, observed {:.3} → \
         {:.3}; σ_z predicted {:.2} → {:.2} cm",
        cov2.trace() * 1e4,
        cov3.trace() * 1e4,
        obs2.trace() * 1e4,
        obs3.trace() * 1e4,
        cov2[(2, 2)].sqrt() * 100.0,
        cov3[(2, 2)].sqrt() * 100.0
    );
    // The loop can only add information: the decrease is positive semi-definite.
    assert!(difference.min() > -1e-12 * cov2.norm(), "{difference}");
    assert!(cov3.trace() < 0.8 * cov2.trace());
    // Observed: the sample MSE's relative standard error is ~√(2/400) = 7 %; require a
    // decrease well beyond it and consistent with the prediction.
    assert!(obs3.trace() < 0.85 * obs2.trace());
    let predicted_ratio = cov3.trace() / cov2.trace();
    let observed_ratio = obs3.trace() / obs2.trace();
    assert!(
        (observed_ratio / predicted_ratio - 1.0).abs() < 0.25,
        "{observed_ratio} vs {predicted_ratio}"
    );
}

#[test]
fn a_surveyed_benchmark_with_a_covariance_widens_the_stick_covariance() {
    // 5 mm and 1 mrad (1σ) per axis: a good total-station survey of a board.
    let survey = Matrix6::from_diagonal(&Vector6::new(1e-6, 1e-6, 1e-6, 25e-6, 25e-6, 25e-6));
    let exact = prototype(SceneOptions::new(Layout::B, 10.0));
    let surveyed = prototype(SceneOptions {
        benchmark_covariance: Some(survey),
        ..SceneOptions::new(Layout::B, 10.0)
    });
    let (_, p_exact) = predicted(&exact)
        .point(exact.stick_marker, &origin())
        .unwrap();
    let prediction = predicted(&surveyed);
    let (_, p_surveyed) = prediction.point(surveyed.stick_marker, &origin()).unwrap();
    let widening = (p_surveyed - p_exact).symmetric_eigen().eigenvalues;
    eprintln!(
        "stick σ_z: exact benchmark {:.3} cm, surveyed (5 mm, 1 mrad) {:.3} cm; trace {:.3} → \
         {:.3} cm²",
        p_exact[(2, 2)].sqrt() * 100.0,
        p_surveyed[(2, 2)].sqrt() * 100.0,
        p_exact.trace() * 1e4,
        p_surveyed.trace() * 1e4
    );
    assert!(widening.min() > -1e-12 * p_exact.norm(), "{widening}");
    assert!(p_surveyed.trace() > 1.05 * p_exact.trace());
    // The benchmark is now a variable with its survey as prior: its covariance is at most the
    // survey's (the image adds information) and not zero.
    let p_bm = prediction.covariance(surveyed.benchmark).unwrap();
    assert!(p_bm.trace() > 0.0);
    assert!((survey - p_bm).symmetric_eigen().eigenvalues.min() > -1e-15);

    // The same from solves of noise-free frames.
    let solve_cov = |scene: &Scene| {
        let frame = scene.frame(0.0, &mut Gaussian::new(0));
        let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
        sol.point(scene.stick_marker, &origin()).unwrap().1
    };
    assert!(solve_cov(&surveyed).trace() > 1.05 * solve_cov(&exact).trace());
}

#[test]
fn an_exact_constraint_gives_the_same_estimate_as_a_merged_rigid_node() {
    // The stick marker alone, or mounted on a "stick" body by an exact constraint: one rigid
    // group either way, so the same frame must give the same marker pose and covariance, and
    // the stick body's pose is the marker's composed with the constraint.
    let plain = prototype(SceneOptions::new(Layout::B, 10.0));
    let mounted = prototype(SceneOptions {
        stick_body: true,
        ..SceneOptions::new(Layout::B, 10.0)
    });
    let mut noise = Gaussian::new(5);
    let frame_plain = plain.frame(SIGMA, &mut noise);
    // The same detections against the other network.
    let mut frame_mounted = Frame::new();
    for o in frame_plain.observations() {
        let camera = mounted
            .net
            .find(&plain.net.node(o.camera).unwrap().name)
            .unwrap();
        let marker = mounted
            .net
            .find(&plain.net.node(o.marker).unwrap().name)
            .unwrap();
        frame_mounted
            .push(
                &mounted.net,
                digsight_network::TagObservation {
                    camera,
                    marker,
                    ..o.clone()
                },
            )
            .unwrap();
    }
    let settings = SolveSettings::default();
    let a = solve(&plain.net, &frame_plain, &settings).unwrap();
    let b = solve(&mounted.net, &frame_mounted, &settings).unwrap();
    let (ta, tb) = (
        a.pose(plain.stick_marker).unwrap(),
        b.pose(mounted.stick_marker).unwrap(),
    );
    let (rot, pos) = pose_error(&ta, &tb);
    let ca = a.covariance(plain.stick_marker).unwrap();
    let cb = b.covariance(mounted.stick_marker).unwrap();
    let rel = relative_difference(&cb, &ca);
    eprintln!("merged vs plain: {rot:e} rad, {pos:e} m, covariance {rel:e} relative");
    assert!(rot < 1e-12 && pos < 1e-12);
    assert!(rel < 1e-9);
    let stick = mounted.stick.unwrap();
    let t_stick_marker = mounted.net.constraints().last().unwrap().t_a_b;
    let (rot, pos) = pose_error(&(tb * t_stick_marker.inverse()), &b.pose(stick).unwrap());
    assert!(rot < 1e-12 && pos < 1e-12);
    // Left perturbations in the world frame are shared by the whole group.
    assert_eq!(b.covariance(stick).unwrap(), cb);
}

#[test]
fn prediction_equals_the_covariance_of_a_solve_at_the_truth() {
    let survey = Matrix6::from_diagonal(&Vector6::new(4e-6, 4e-6, 4e-6, 1e-5, 1e-5, 1e-5));
    for options in [
        SceneOptions::new(Layout::A, 10.0),
        SceneOptions::new(Layout::B, 15.0),
        SceneOptions {
            third_camera: true,
            benchmark_covariance: Some(survey),
            ..SceneOptions::new(Layout::B, 5.0)
        },
    ] {
        let scene = prototype(options);
        let prediction = predicted(&scene);
        let frame = scene.frame(0.0, &mut Gaussian::new(0));
        let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
        let mut worst: f64 = 0.0;
        for node in [scene.cab, scene.stick_marker, scene.benchmark] {
            let p = prediction.covariance(node).unwrap();
            let s = sol.covariance(node).unwrap();
            if p.norm() == 0.0 {
                assert_eq!(s.norm(), 0.0);
                continue;
            }
            worst = worst.max(relative_difference(&s, &p));
        }
        let cross_p = prediction
            .estimate()
            .covariance_between(scene.cab, scene.stick_marker)
            .unwrap();
        let cross_s = sol
            .estimate()
            .covariance_between(scene.cab, scene.stick_marker)
            .unwrap();
        worst = worst.max(relative_difference(&cross_s, &cross_p));
        eprintln!(
            "{:?} d={} third={} survey={}: worst relative difference {worst:e}",
            options.layout,
            options.distance,
            options.third_camera,
            options.benchmark_covariance.is_some()
        );
        assert!(worst < 1e-9, "{worst:e}");
    }
}

#[test]
fn project_coordinates_far_from_the_origin_give_the_same_estimate() {
    // UTM-like: 500 km east, 5200 km north. Solved in a working frame at the network's
    // centroid, the covariance and the estimate's error must not notice.
    let far = Vector3::new(500_000.0, 5_200_000.0, 300.0);
    let local = prototype(SceneOptions::new(Layout::B, 10.0));
    let utm = prototype(SceneOptions {
        origin: far,
        ..SceneOptions::new(Layout::B, 10.0)
    });
    let (_, p_local) = predicted(&local)
        .point(local.stick_marker, &origin())
        .unwrap();
    let prediction = predicted(&utm);
    let (p_world, p_utm) = prediction.point(utm.stick_marker, &origin()).unwrap();
    let rel = relative_difference(&p_utm, &p_local);
    assert!((p_world - (local.world_pose(local.stick_marker) * origin() + far)).norm() < 1e-9);
    // Same noise, same frame (pixels do not depend on the origin).
    let frame_local = local.frame(SIGMA, &mut Gaussian::new(8));
    let frame_utm = utm.frame(SIGMA, &mut Gaussian::new(8));
    let settings = SolveSettings::default();
    let a = solve(&local.net, &frame_local, &settings).unwrap();
    let b = solve(&utm.net, &frame_utm, &settings).unwrap();
    let ea = a.point(local.stick_marker, &origin()).unwrap().0
        - local.world_pose(local.stick_marker) * origin();
    let eb = b.point(utm.stick_marker, &origin()).unwrap().0
        - utm.world_pose(utm.stick_marker) * origin();
    let cov_rel = relative_difference(
        &b.point(utm.stick_marker, &origin()).unwrap().1,
        &a.point(local.stick_marker, &origin()).unwrap().1,
    );
    eprintln!(
        "origin at {far:?}: predicted covariance {rel:e} relative; estimate error differs by \
         {:.1e} m; solve covariance {cov_rel:e} relative",
        (ea - eb).norm()
    );
    assert!(rel < 1e-6, "{rel:e}");
    assert!(cov_rel < 1e-6, "{cov_rel:e}");
    // Coordinates of 5e6 m carry ~1e-9 m of rounding each.
    assert!((ea - eb).norm() < 1e-6, "{}", (ea - eb).norm());
}

#[test]
fn automatic_pairs_find_what_each_camera_sees() {
    for d in [5.0, 10.0, 15.0] {
        let scene = prototype(SceneOptions::new(Layout::B, d));
        let auto = predict(&scene.net, &scene.truth(), &PredictSettings::default()).unwrap();
        let pairs: Vec<_> = auto
            .observations()
            .iter()
            .map(|o| (scene.net.node(o.camera).unwrap().name.clone(), o.tag_id))
            .collect();
        let sz = auto
            .sigma_along(scene.stick_marker, &origin(), &Vector3::z())
            .unwrap();
        let (largest, dir) = auto
            .largest_uncertainty(scene.stick_marker, &origin())
            .unwrap();
        eprintln!(
            "d={d}: auto pairs {pairs:?}; σ_z {:.2} cm, largest {:.2} cm along {:.2?}",
            sz * 100.0,
            largest * 100.0,
            dir.as_slice()
        );
        for tag in 0..4 {
            assert!(pairs.contains(&("bench".into(), tag)));
        }
        assert!(pairs.contains(&("stick".into(), 10)));
        // The stick marker is only ever seen facing the cab: nothing from behind.
        assert!(largest >= sz);
    }
}

/// Two fixed cameras ("near" at the origin, "side" `side_x` m to the east, both 2.05 m up)
/// looking at a small tag `distance` m north, turned `yaw_deg` from facing "near".
fn two_views(size: f64, distance: f64, yaw_deg: f64, side_x: f64) -> Scene {
    let centre = Point3::new(0.0, distance, 2.0);
    let near_eye = Point3::new(0.0, 0.0, 2.05);
    let side_eye = Point3::new(side_x, 0.0, 2.05);
    let t_world_marker = turned(&facing(centre, near_eye).unwrap(), yaw_deg * DEG, 0.0);
    let mut net = Network::new();
    let near = net.add_camera("near", paper_camera()).unwrap();
    let side = net.add_camera("side", paper_camera()).unwrap();
    let t_near = look_at(near_eye, centre).unwrap();
    let t_side = look_at(side_eye, centre).unwrap();
    net.add_constraint(net.world(), near, t_near, None).unwrap();
    net.add_constraint(net.world(), side, t_side, None).unwrap();
    let marker = net
        .add_marker("small", MarkerBoard::single(TagFamily::Tag36h11, 5, size))
        .unwrap();
    Scene {
        net,
        cab: near,
        bench: near,
        stick_camera: side,
        third: None,
        benchmark: marker,
        stick_marker: marker,
        stick: None,
        world_pose: vec![(near, t_near), (side, t_side), (marker, t_world_marker)],
        pairs: vec![(near, marker), (side, marker)],
    }
}

/// Per draw in which the near view's best IPPE solution is the mirror one (3° worse than the
/// alternative): (seed, near-alone solution, two-camera solution).
fn wrong_best_draws(
    scene: &Scene,
    draws: u64,
) -> Vec<(u64, digsight_network::Solution, digsight_network::Solution)> {
    let (near, side, marker) = (scene.cab, scene.stick_camera, scene.stick_marker);
    let settings = SolveSettings::default();
    let t_true_near = scene.world_pose(near).inverse() * scene.world_pose(marker);
    let mut out = Vec::new();
    for seed in 0..draws {
        let mut noise = Gaussian::new(seed);
        let d_near = scene.detections(near, marker, SIGMA, &mut noise);
        let d_side = scene.detections(side, marker, SIGMA, &mut noise);
        let pose = digsight_network::estimate_marker_pose(
            &paper_camera(),
            scene.net.marker(marker).unwrap(),
            &d_near,
            &settings.marker_pose,
        )
        .unwrap();
        let Some(alt) = &pose.alternative else {
            continue;
        };
        if pose_error(&t_true_near, &pose.best.t_camera_marker).0
            < pose_error(&t_true_near, &alt.t_camera_marker).0 + 3.0 * DEG
        {
            continue;
        }
        let alone = solve(
            &scene.net,
            &Frame::from_detections(&scene.net, near, &d_near).unwrap(),
            &settings,
        )
        .unwrap();
        let mut frame = Frame::from_detections(&scene.net, near, &d_near).unwrap();
        frame.add_detections(&scene.net, side, &d_side).unwrap();
        out.push((seed, alone, solve(&scene.net, &frame, &settings).unwrap()));
    }
    out
}

fn near_edge(
    sol: &digsight_network::Solution,
    near: digsight_network::NodeId,
) -> &digsight_network::InitEdge {
    sol.initialisation()
        .edges()
        .iter()
        .find(|e| {
            matches!(&e.source, digsight_network::EdgeSource::Observation { camera, .. } if *camera == near)
        })
        .unwrap()
}

#[test]
fn an_ambiguous_view_is_resolved_by_a_second_camera() {
    // A 0.15 m tag 8 m from "near", turned 6° from face-on: its two IPPE poses fit its corners
    // about equally well. "side" sees it from 37° aside, 10 m away: a strong loop.
    let scene = two_views(0.15, 8.0, 6.0, 6.0);
    let (near, marker) = (scene.cab, scene.stick_marker);
    let truth = scene.world_pose(marker);
    let bound = chi_square_quantile(6.0, 0.9973);
    let draws = wrong_best_draws(&scene, 300);
    let mut same_minimum = 0;
    for (seed, alone, sol) in &draws {
        // The near camera alone cannot tell: its estimate is the mirror pose, and it says so.
        let alone_err = pose_error(&truth, &alone.pose(marker).unwrap()).0;
        assert!(
            alone_err > 5.0 * DEG,
            "seed {seed}: alone {} deg",
            alone_err / DEG
        );
        assert_eq!(alone.unresolved_ambiguities().len(), 1, "seed {seed}");
        assert!(near_edge(alone, near).flip_margin < digsight_network::AMBIGUITY_MARGIN);
        // With the side camera the estimate is the true one, and reported resolved.
        let edge = near_edge(sol, near);
        assert!(edge.in_tree && edge.ambiguous, "seed {seed}");
        assert_eq!(sol.initialisation().combinations_tried(), 2, "seed {seed}");
        let delta = digsight_network::local_left(&truth, &sol.pose(marker).unwrap());
        let nees =
            (delta.transpose() * sol.covariance(marker).unwrap().try_inverse().unwrap() * delta)[0];
        assert!(nees < bound, "seed {seed}: NEES {nees}");
        assert!(sol.unresolved_ambiguities().is_empty(), "seed {seed}");
        same_minimum += usize::from(edge.flip_margin == f64::INFINITY);
    }
    eprintln!(
        "strong loop: {} of 300 draws had the mirror as the near view's best; all ended in the \
         true basin, {same_minimum} with both starts reaching the same minimum",
        draws.len()
    );
    assert!(draws.len() >= 20, "only {} ambiguous draws", draws.len());
}

#[test]
fn a_weak_loop_chooses_the_better_mirror_solution_and_reports_the_doubt() {
    // The second camera only 1 m beside the first, a 0.3 m tag at 12 m turned 5°: the views
    // nearly share their line of sight, so both see a similar mirror ambiguity. Here the LM from
    // the near view's (wrong) best can stay in the mirror minimum, and the converged costs of
    // the two starts decide — by a small margin, which the solution reports.
    let scene = two_views(0.3, 12.0, 5.0, 1.0);
    let (near, marker) = (scene.cab, scene.stick_marker);
    let truth = scene.world_pose(marker);
    let draws = wrong_best_draws(&scene, 300);
    let (mut flipped, mut unresolved) = (0, 0);
    let (mut err_alone, mut err_flipped) = (0.0, 0.0);
    for (seed, alone, sol) in &draws {
        let edge = near_edge(sol, near);
        unresolved += usize::from(!sol.unresolved_ambiguities().is_empty());
        if edge.flipped {
            // A flip is only chosen between distinct minima, and it improves on the near
            // view's own answer.
            assert!(edge.flip_margin.is_finite(), "seed {seed}");
            let e = pose_error(&truth, &sol.pose(marker).unwrap()).0;
            let a = pose_error(&truth, &alone.pose(marker).unwrap()).0;
            assert!(e < a, "seed {seed}: {} vs {} deg", e / DEG, a / DEG);
            flipped += 1;
            err_flipped += e;
            err_alone += a;
        }
    }
    eprintln!(
        "weak loop: {} wrong-best draws; {flipped} chose the alternative (mean rotation error \
         {:.1}° vs {:.1}° for the near view alone), {unresolved} reported unresolved",
        draws.len(),
        err_flipped / flipped.max(1) as f64 / DEG,
        err_alone / flipped.max(1) as f64 / DEG
    );
    assert!(flipped >= 3, "{flipped} flips");
    assert!(unresolved >= flipped);
}

#[test]
fn errors_are_typed_and_name_the_thing() {
    let scene = prototype(SceneOptions::new(Layout::A, 10.0));
    let frame = scene.frame(SIGMA, &mut Gaussian::new(1));
    let bad = |f: fn(&mut SolveSettings)| {
        let mut s = SolveSettings::default();
        f(&mut s);
        solve(&scene.net, &frame, &s).unwrap_err()
    };
    assert!(matches!(
        bad(|s| s.sigma_u_px = 0.0),
        SolveError::InvalidSetting {
            name: "sigma_u_px",
            ..
        }
    ));
    assert!(matches!(
        bad(|s| s.gate_probability = 1.0),
        SolveError::InvalidSetting {
            name: "gate_probability",
            ..
        }
    ));
    assert!(matches!(
        bad(|s| s.loss = digsight_network::Loss::Huber { k: -1.0 }),
        SolveError::InvalidSetting { name: "loss.k", .. }
    ));
    // A frame built against another network.
    let other = prototype(SceneOptions::new(Layout::A, 10.0));
    assert!(matches!(
        solve(&other.net, &frame, &SolveSettings::default()),
        Err(SolveError::Observation(ObservationError::Network(_)))
    ));

    let settings = |pairs| PredictSettings {
        sigma_u_px: SIGMA,
        pairs,
        ..PredictSettings::default()
    };
    assert_eq!(
        predict(
            &scene.net,
            &scene.truth(),
            &settings(Pairs::Listed(vec![(scene.benchmark, scene.bench)]))
        )
        .unwrap_err(),
        PredictError::NotACamera {
            name: "benchmark".into()
        }
    );
    assert_eq!(
        predict(
            &scene.net,
            &scene.truth(),
            &settings(Pairs::Listed(vec![(scene.bench, scene.cab)]))
        )
        .unwrap_err(),
        PredictError::NotAMarker { name: "cab".into() }
    );
    let only_world: Vec<_> = vec![(scene.benchmark, scene.world_pose(scene.benchmark))];
    assert_eq!(
        predict(
            &scene.net,
            &only_world,
            &settings(Pairs::Listed(scene.pairs.clone()))
        )
        .unwrap_err(),
        PredictError::NoTruth {
            node: "bench".into()
        }
    );
    let mut inconsistent = scene.truth();
    inconsistent.push((scene.bench, Isometry3::translation(0.0, 0.0, 9.0)));
    assert!(matches!(
        predict(&scene.net, &inconsistent, &PredictSettings::default()).unwrap_err(),
        PredictError::InconsistentTruth { ref node, .. } if node == "bench"
    ));
    let mut nan = scene.truth();
    nan[0].1.translation.vector.x = f64::NAN;
    assert_eq!(
        predict(&scene.net, &nan, &PredictSettings::default()).unwrap_err(),
        PredictError::NonFinitePose { node: "cab".into() }
    );
    // The cab turned round: the benchmark is behind the bench camera.
    let turned_round = vec![(
        scene.cab,
        scene.world_pose(scene.cab) * Isometry3::rotation(Vector3::z() * std::f64::consts::PI),
    )];
    assert_eq!(
        predict(
            &scene.net,
            &turned_round,
            &settings(Pairs::Listed(vec![(scene.bench, scene.benchmark)]))
        )
        .unwrap_err(),
        PredictError::BehindCamera {
            camera: "bench".into(),
            marker: "benchmark".into(),
            tag: 0
        }
    );
    assert_eq!(
        predict(
            &scene.net,
            &scene.truth(),
            &PredictSettings {
                sigma_u_px: f64::NAN,
                pairs: Pairs::Auto,
                ..PredictSettings::default()
            }
        )
        .unwrap_err()
        .to_string(),
        "sigma_u_px = NaN must be positive and finite"
    );
}

#[test]
fn unobserved_groups_are_reported_not_errors() {
    let scene = prototype(SceneOptions::new(Layout::B, 10.0));
    let mut noise = Gaussian::new(3);
    // Only the stick camera's view: the cab is not connected to the world, and so neither is
    // the stick marker.
    let d = scene.detections(scene.stick_camera, scene.stick_marker, SIGMA, &mut noise);
    let frame = Frame::from_detections(&scene.net, scene.stick_camera, &d).unwrap();
    let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
    assert!(sol.pose(scene.cab).is_none() && sol.pose(scene.stick_marker).is_none());
    assert!(sol.unobserved().contains(&scene.cab));
    assert!(sol.unobserved().contains(&scene.stick_marker));
    assert_eq!(sol.observations()[0].status, ObservationStatus::Unused);
    // Nothing linked them to the world: no rejection is to blame.
    assert!(sol.cut_off_by(scene.cab).is_empty() && sol.cut_off_by(scene.stick_marker).is_empty());
    // The benchmark is in the world's group: exact.
    assert_eq!(sol.covariance(scene.benchmark), Some(Matrix6::zeros()));
    assert_eq!(sol.rms_px(), 0.0);
}

#[test]
fn groups_the_gate_cut_off_name_the_rejections_that_did_it_and_only_those() {
    // Layout A: the cab's only link to the world is the single benchmark tag. Its corner 2 is
    // 5 px off (no pose of a flat tag fits that), so the gate rejects it: the cab, and the stick
    // marker seen from it, are cut off by that rejection.
    let scene = prototype(SceneOptions::new(Layout::A, 10.0));
    let mut noise = Gaussian::new(21);
    let mut bench = scene.detections(scene.bench, scene.benchmark, SIGMA, &mut noise);
    bench[0].corners[2].x += 5.0;
    let mut frame = Frame::from_detections(&scene.net, scene.bench, &bench).unwrap();
    let stick = scene.detections(scene.stick_camera, scene.stick_marker, SIGMA, &mut noise);
    frame
        .add_detections(&scene.net, scene.stick_camera, &stick)
        .unwrap();
    let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
    assert_eq!(sol.rejected().len(), 1, "{:?}", sol.observations());
    let r = &sol.rejected()[0];
    assert_eq!(
        (r.camera, r.marker, r.tag_id),
        (scene.bench, scene.benchmark, 0)
    );
    let why = r.describe(&scene.net, sol.gate_chi2());
    eprintln!("cut off by {why}");
    assert!(
        why.starts_with("camera bench: tag36h11 id 0 (marker benchmark) at χ² ")
            && why.ends_with("> 26.1"),
        "{why}"
    );
    for node in [scene.cab, scene.stick_marker, scene.stick_camera] {
        assert!(sol.pose(node).is_none());
        assert_eq!(sol.cut_off_by(node), vec![r]);
    }
    // The world's own group is not cut off.
    assert!(sol.cut_off_by(scene.benchmark).is_empty());

    // Layout B: one of the four benchmark tags rejected did not matter (the other three link
    // the cab); the stick marker's only view, 20 px off at one corner, cut the stick marker off.
    let scene = prototype(SceneOptions::new(Layout::B, 10.0));
    let mut noise = Gaussian::new(22);
    let mut bench = scene.detections(scene.bench, scene.benchmark, SIGMA, &mut noise);
    for c in bench[1].corners.iter_mut() {
        c.x += 20.0;
    }
    let mut frame = Frame::from_detections(&scene.net, scene.bench, &bench).unwrap();
    let mut stick = scene.detections(scene.stick_camera, scene.stick_marker, SIGMA, &mut noise);
    stick[0].corners[0].y += 20.0;
    frame
        .add_detections(&scene.net, scene.stick_camera, &stick)
        .unwrap();
    let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
    let mut rejected: Vec<_> = sol
        .rejected()
        .iter()
        .map(|r| (r.camera, r.tag_id))
        .collect();
    rejected.sort();
    assert_eq!(rejected, [(scene.bench, 1), (scene.stick_camera, 10)]);
    assert!(sol.pose(scene.cab).is_some() && sol.cut_off_by(scene.cab).is_empty());
    let by = sol.cut_off_by(scene.stick_marker);
    assert_eq!(by.len(), 1);
    assert_eq!((by[0].camera, by[0].tag_id), (scene.stick_camera, 10));
}
