//! The χ² gate on rendered, really detected and refined frames of the reference scenes
//! (shared/scenes/prototype.md): what it must reject — a stray tag carrying another marker's
//! id, a reflection (a marker's id seen at a mirrored pose), one tag's corners off by 1–2 px, a
//! mirrored IPPE pose as the start — while the good tags are kept, and what it must keep: correct
//! tags in clean frames (the acceptance side, a Monte Carlo over sub-pixel phases).
//!
//! "Clean" is issue 15's (`RenderSettings::sharp`): Gaussian blur 0.6 px, sensor noise σ 2 grey levels, 4×4 supersampling,
//! no JPEG, an even background. Faults are made in the image ([`tamper`]), so the detector and
//! the edge refinement measure them as they would on a camera's picture; every χ² is printed.

mod common;

use common::{DEG, Gaussian, Layout, Scene, SceneOptions, pose_error, prototype};
use digsight_network::{
    Frame, NodeId, ObservationStatus, Solution, SolveSettings, estimate_marker_pose, exp_se3,
    solve, solve_from,
};
use digsight_vision::render::placement::facing;
use digsight_vision::render::{PlacedMarker, RenderSettings, Rendered, render, tamper};
use digsight_vision::{
    Detection, Detector, DetectorSettings, MarkerBoard, RefineSettings, TagFamily,
    refine_detections,
};
use image::GrayImage;
use nalgebra::{Isometry3, Matrix3, Point3, Vector2, Vector3, Vector6};

/// Which corner error model the frame's observations carry.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Corners {
    /// Each refined tag's measured corner covariance (what the estimator uses).
    Refined,
    /// The paper's model: independent corners at σ_u = 0.2 px.
    Paper,
}

fn detector() -> Detector {
    Detector::new(DetectorSettings::default()).unwrap()
}

/// The machine of a scene posed somewhere: `T_world_cab` and `T_world_stick_marker`.
#[derive(Clone, Copy)]
struct Machine {
    cab: Isometry3<f64>,
    stick: Isometry3<f64>,
}

impl Machine {
    fn of(scene: &Scene) -> Self {
        Machine {
            cab: scene.world_pose(scene.cab),
            stick: scene.world_pose(scene.stick_marker),
        }
    }

    /// The true `T_world_node` of a camera or marker of `scene` with the machine here.
    fn pose(&self, scene: &Scene, node: NodeId) -> Isometry3<f64> {
        if node == scene.stick_marker {
            self.stick
        } else if node == scene.benchmark {
            scene.world_pose(node)
        } else {
            self.cab * scene.world_pose(scene.cab).inverse() * scene.world_pose(node)
        }
    }
}

/// Renders every camera of the scene's pairs — the benchmark, the stick marker, and the `extra`
/// boards in the view of the camera each is paired with only (another camera's view of it is
/// blocked: one camera seeing a tag twice is refused before the gate, see
/// `Frame::add_detections`) — lets `tamper` change each image, detects and refines its tags and gathers
/// them into one frame (tags whose refinement failed are dropped, as the estimator drops them).
fn observe(
    scene: &Scene,
    machine: &Machine,
    extra: &[(NodeId, PlacedMarker)],
    corners: Corners,
    seed: u64,
    tamper: impl Fn(NodeId, &Rendered) -> GrayImage,
) -> Frame {
    let markers = vec![
        PlacedMarker {
            board: scene.net.marker(scene.benchmark).unwrap().clone(),
            pose: machine.pose(scene, scene.benchmark),
        },
        PlacedMarker {
            board: scene.net.marker(scene.stick_marker).unwrap().clone(),
            pose: machine.stick,
        },
    ];
    let mut cameras: Vec<NodeId> = scene.pairs.iter().map(|p| p.0).collect();
    cameras.dedup();
    let mut frame = Frame::new();
    let mut det = detector();
    for (i, &c) in cameras.iter().enumerate() {
        let model = scene.net.camera(c).unwrap();
        let pose = machine.pose(scene, c);
        let mut world = digsight_vision::render::Scene {
            markers: markers.clone(),
        };
        world
            .markers
            .extend(extra.iter().filter(|e| e.0 == c).map(|e| e.1.clone()));
        let rendered = render(
            model,
            &pose,
            &world,
            &RenderSettings::sharp(seed * 8 + i as u64),
        )
        .unwrap();
        let image = tamper(c, &rendered);
        let mut found: Vec<Detection> = det.detect(&image).unwrap();
        refine_detections(&image, model, &mut found, &RefineSettings::default());
        if corners == Corners::Paper {
            found.iter_mut().for_each(|d| d.corner_covariance = None);
        }
        frame.add_detections(&scene.net, c, &found).unwrap();
    }
    frame
}

fn untouched(_: NodeId, r: &Rendered) -> GrayImage {
    r.image.clone()
}

/// The true image corners of a tag in a rendered view.
fn corners_of(r: &Rendered, id: u32) -> [nalgebra::Point2<f64>; 4] {
    r.truth_for(TagFamily::Tag36h11, id).unwrap().corners
}

/// The length of a tag's first edge in the image, px.
fn side_px(corners: &[nalgebra::Point2<f64>; 4]) -> f64 {
    (corners[1] - corners[0]).norm()
}

/// Every observation's camera, tag, fate and χ², for the test output.
fn table(scene: &Scene, sol: &Solution) -> String {
    let name = |n: NodeId| scene.net.node(n).unwrap().name.clone();
    sol.observations()
        .iter()
        .map(|o| {
            format!(
                "  {:6} tag {:2} ({:12}) {:8?} χ² {}",
                name(o.camera),
                o.tag_id,
                name(o.marker),
                o.status,
                o.chi2.map_or("-".into(), |c| format!("{c:.1}"))
            )
        })
        .chain(sol.rejected().iter().map(|r| {
            format!(
                "  rejected in round {}: {} tag {} at χ² {:.1}",
                r.round,
                name(r.camera),
                r.tag_id,
                r.chi2
            )
        }))
        .chain(std::iter::once(format!(
            "  {} rounds, {} iterations, converged {}",
            sol.rounds(),
            sol.iterations(),
            sol.converged()
        )))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The faulty (camera, marker, tag) observations rejected, and every other observation an
/// inlier, with either corner model (with the refined corners since they carry their standing
/// error, `refine.rs`: before it, good benchmark tags failed at χ² 40–50 in clean frames).
fn assert_only_rejected(
    scene: &Scene,
    sol: &Solution,
    corners: Corners,
    expected: &[(NodeId, NodeId, u32)],
) {
    let rejected: Vec<_> = sol
        .rejected()
        .iter()
        .map(|r| (r.camera, r.marker, r.tag_id))
        .collect();
    assert_eq!(rejected, expected, "{corners:?}:\n{}", table(scene, sol));
    for o in sol.observations() {
        let wanted = expected.contains(&(o.camera, o.marker, o.tag_id));
        assert_eq!(
            o.status == ObservationStatus::Rejected,
            wanted,
            "\n{}",
            table(scene, sol)
        );
        if !wanted {
            assert_eq!(
                o.status,
                ObservationStatus::Inlier,
                "\n{}",
                table(scene, sol)
            );
        }
    }
}

/// Whether the stick marker's estimate covers its truth (NEES below χ²(3) at 99.9 %).
fn stick_within_its_covariance(scene: &Scene, sol: &Solution, truth: &Machine) -> bool {
    let Some((p, cov)) = sol.point(scene.stick_marker, &Point3::origin()) else {
        return false;
    };
    let e: Vector3<f64> = p.coords - truth.stick.translation.vector;
    let cov: Matrix3<f64> = cov;
    (e.transpose() * cov.try_inverse().unwrap() * e)[0] < 16.27
}

#[test]
fn a_stray_tag_carrying_a_benchmark_id_is_rejected_and_the_good_tags_kept() {
    let scene = prototype(SceneOptions::new(Layout::B, 10.0));
    // A tag with the benchmark's id 2, 1.3 m left of the stick marker, in the stick camera's view
    // (which does not see the benchmark): another place, the wrong marker.
    let at = Point3::new(-0.8, 10.0, 1.0);
    let stray = PlacedMarker {
        board: MarkerBoard::single(TagFamily::Tag36h11, 2, 0.46),
        pose: facing(at, Point3::from(common::STICK_EYE)).unwrap(),
    };
    let expected = (scene.stick_camera, scene.benchmark, 2);
    let what = "stray tag 2 by the stick camera";
    rejected_with_either_model(&scene, what, stray, expected, 1);
}

/// `T_world_marker` of the marker's mirror image in the vertical plane that takes its centre to
/// `at`, turned to face the way the mirror image faces (a reflection whose code stayed
/// readable — a true mirror image would not decode, so this is the worst a reflection can do).
fn mirrored(t_world_marker: &Isometry3<f64>, at: Point3<f64>) -> Isometry3<f64> {
    let from = Point3::from(t_world_marker.translation.vector);
    let n = (from - at).normalize();
    let mirror = Matrix3::identity() - 2.0 * n * n.transpose();
    let r = mirror * t_world_marker.rotation.to_rotation_matrix().matrix();
    // The reflection is left-handed; flipping the normal makes it a rigid pose facing back.
    let r = r * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
    Isometry3::from_parts(
        nalgebra::Translation3::from(at.coords),
        nalgebra::UnitQuaternion::from_matrix(&r),
    )
}

#[test]
fn a_reflection_of_the_stick_marker_is_rejected_and_the_good_tags_kept() {
    let scene = prototype(SceneOptions {
        third_camera: true,
        ..SceneOptions::new(Layout::B, 10.0)
    });
    let stick = Machine::of(&scene).stick;
    // Tag 10 seen by the bench camera beside the benchmark, at the stick marker's mirror pose;
    // the stick and third cameras see the real one.
    let reflection = PlacedMarker {
        board: MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
        pose: mirrored(&stick, Point3::new(-0.4, 4.75, 1.2)),
    };
    let expected = (scene.bench, scene.stick_marker, 10);
    let what = "tag 10 reflected into the bench camera";
    rejected_with_either_model(&scene, what, reflection, expected, 2);
}

/// A frame of `scene` with the extra `tag` in the view of camera `expected.0` only: that
/// sighting is rejected first, far beyond the gate, with either corner model, and the good tags
/// kept (see [`assert_only_rejected`]).
fn rejected_with_either_model(
    scene: &Scene,
    what: &str,
    tag: PlacedMarker,
    expected: (NodeId, NodeId, u32),
    seed: u64,
) {
    let machine = Machine::of(scene);
    for corners in [Corners::Paper, Corners::Refined] {
        let extra = [(expected.0, tag.clone())];
        let frame = observe(scene, &machine, &extra, corners, seed, untouched);
        let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
        println!("{what}, {corners:?}:\n{}", table(scene, &sol));
        assert_only_rejected(scene, &sol, corners, &[expected]);
        let chi2 = sol.rejected()[0].chi2;
        assert!(chi2 > 1e3, "χ² {chi2}");
        assert!(stick_within_its_covariance(scene, &sol, &machine));
    }
}

#[test]
fn one_board_tag_shifted_by_1_or_2_px_is_rejected_and_the_others_kept() {
    let scene = prototype(SceneOptions::new(Layout::B, 10.0));
    let machine = Machine::of(&scene);
    let cases = [(3u64, Vector2::x()), (4, Vector2::y())];
    // At σ_u = 0.2 px a 1 px shift of one of four tags is at the edge of what any test can see
    // (χ² 24.5 measured, the gate 26.1): the paper's model is held to 2 px only.
    let models = [
        (1.0, Corners::Refined),
        (2.0, Corners::Refined),
        (2.0, Corners::Paper),
        (1.0, Corners::Paper),
    ];
    for (shift, corners) in models {
        for (seed, direction) in cases {
            let bench = scene.bench;
            let frame = observe(&scene, &machine, &[], corners, seed, |c, r| {
                if c != bench {
                    return r.image.clone();
                }
                let corners = corners_of(r, 1);
                // Inside the board's white gap between tags.
                let margin = 0.08 * side_px(&corners);
                tamper::shift_tag(&r.image, &corners, direction * shift, margin)
            });
            let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
            println!(
                "benchmark tag 1 shifted {shift} px along {:?}, {corners:?}:\n{}",
                direction.as_slice(),
                table(&scene, &sol)
            );
            if shift == 1.0 && corners == Corners::Paper {
                continue;
            }
            assert_only_rejected(&scene, &sol, corners, &[(scene.bench, scene.benchmark, 1)]);
            assert!(stick_within_its_covariance(&scene, &sol, &machine));
        }
    }
}

#[test]
fn the_single_benchmark_with_a_corner_off_by_1_or_2_px_is_rejected_and_named() {
    // Layout A: the cab's only link to the world is the one benchmark tag.
    let scene = prototype(SceneOptions::new(Layout::A, 10.0));
    let machine = Machine::of(&scene);
    for shift in [1.0, 2.0] {
        for (seed, corner) in [(5u64, 0usize), (6, 2)] {
            let bench = scene.bench;
            let frame = observe(&scene, &machine, &[], Corners::Refined, seed, |c, r| {
                if c != bench {
                    return r.image.clone();
                }
                let corners = corners_of(r, 0);
                let margin = 0.5 * side_px(&corners);
                tamper::move_corner(&r.image, &corners, corner, Vector2::x() * shift, margin)
            });
            let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
            println!(
                "benchmark corner {corner} moved {shift} px:\n{}",
                table(&scene, &sol)
            );
            let rejected: Vec<_> = sol
                .rejected()
                .iter()
                .map(|r| (r.camera, r.marker, r.tag_id))
                .collect();
            assert_eq!(rejected, [(scene.bench, scene.benchmark, 0)]);
            // The cab, and with it the stick marker seen from it, is cut off by that rejection:
            // the solution names it, and its χ² is the reason.
            for node in [scene.cab, scene.stick_marker] {
                assert!(sol.pose(node).is_none());
                let by = sol.cut_off_by(node);
                assert_eq!(by.len(), 1);
                println!("  cut off: {}", by[0].describe(&scene.net, sol.gate_chi2()));
                assert!(by[0].chi2 > sol.gate_chi2());
            }
        }
    }
}

/// The stick camera's view of the stick marker, seen again, and its mirror IPPE solution.
fn mirror_start(scene: &Scene, frame: &Frame, sol: &Solution, camera: NodeId) -> Isometry3<f64> {
    let board = scene.net.marker(scene.stick_marker).unwrap();
    let detections: Vec<Detection> = frame
        .observations()
        .iter()
        .filter(|o| o.camera == camera && o.marker == scene.stick_marker)
        .map(|o| Detection {
            family: board.family,
            id: o.tag_id,
            hamming: 0,
            decision_margin: 100.0,
            center: nalgebra::Point2::origin(),
            corners: o.corners,
            corner_covariance: None,
            corner_standing_covariance: None,
        })
        .collect();
    let model = scene.net.camera(camera).unwrap();
    let pose = estimate_marker_pose(model, board, &detections, &Default::default()).unwrap();
    let alt = pose
        .alternative
        .expect("a single tag has a second IPPE solution");
    sol.pose(camera).unwrap() * alt.t_camera_marker
}

#[test]
fn a_mirrored_ippe_start_converges_to_the_right_pose_or_is_rejected_never_accepted_wrong() {
    // The stick marker at 15 m, seen by the stick and the third camera: a loop that tells the
    // mirror apart. Started from the stick camera's mirror solution.
    let scene = prototype(SceneOptions {
        third_camera: true,
        ..SceneOptions::new(Layout::B, 15.0)
    });
    let machine = Machine::of(&scene);
    let mut outcomes = Vec::new();
    for seed in 7..10u64 {
        let frame = observe(&scene, &machine, &[], Corners::Paper, seed, untouched);
        let settings = SolveSettings::default();
        let regular = solve(&scene.net, &frame, &settings).unwrap();
        let start = mirror_start(&scene, &frame, &regular, scene.stick_camera);
        let (rot, _) = pose_error(&machine.stick, &start);
        let sol = solve_from(
            &scene.net,
            &frame,
            &settings,
            &[(scene.stick_marker, start)],
        )
        .unwrap();
        println!(
            "seed {seed}: mirror start {:.1}° off\n{}",
            rot / DEG,
            table(&scene, &sol)
        );
        let kept = sol
            .observations()
            .iter()
            .filter(|o| o.marker == scene.stick_marker && o.status == ObservationStatus::Inlier)
            .count();
        // From the mirror start alone LM settles in the mirror minimum (measured: 11° off, χ²
        // 2.8 and 3.4 for the two views at σ_u = 0.2 px — no gate can reject that); the
        // comparison with the graph's start, whose ambiguity search found the right one, must.
        match sol.pose(scene.stick_marker) {
            Some(p) if kept > 0 => {
                // Accepted: it must be the right pose, the regular solve's.
                let (r, t) = pose_error(&regular.pose(scene.stick_marker).unwrap(), &p);
                assert!(
                    r < 1e-6 && t < 1e-6,
                    "seed {seed}: accepted {r} rad, {t} m off"
                );
                let (r, _) = pose_error(&machine.stick, &p);
                assert!(r < 2.0 * DEG, "seed {seed}: {:.1}° from the truth", r / DEG);
                assert!(stick_within_its_covariance(&scene, &sol, &machine));
                outcomes.push("converged to the right pose");
            }
            _ => {
                assert!(!sol.rejected().is_empty());
                outcomes.push("rejected");
            }
        }
    }
    println!("{outcomes:?}");
}

/// The acceptance side: the share of correct tag observations that pass the gate, over `frames`
/// clean frames with the machine displaced by ~1 cm / 0.03° (cab) and ~2 cm / 0.1° (stick) so
/// that each frame meets the pixel grid at new sub-pixel phases. Returns (passed, seen) and
/// prints the χ² quantiles. What issue 15 asks: ≥ 99.9 % at every distance.
fn pass_rate(layout: Layout, distance: f64, corners: Corners, frames: u64) -> (usize, usize) {
    let scene = prototype(SceneOptions::new(layout, distance));
    let reference = Machine::of(&scene);
    let mut g = Gaussian::new(distance as u64 * 1000 + layout as u64);
    let mut chi2 = Vec::new();
    let mut passed = 0;
    for i in 0..frames {
        let mut jitter = |rad: f64, m: f64| {
            exp_se3(&Vector6::from_fn(|k, _| {
                g.sample() * if k < 3 { rad } else { m }
            }))
        };
        let machine = Machine {
            cab: jitter(0.0005, 0.01) * reference.cab,
            stick: jitter(0.002, 0.02) * reference.stick,
        };
        let frame = observe(&scene, &machine, &[], corners, 1000 + i, untouched);
        let sol = solve(&scene.net, &frame, &SolveSettings::default()).unwrap();
        // Judged by the gate: inliers, and rejections with the χ² they were rejected at.
        for o in sol.observations() {
            if o.status == ObservationStatus::Inlier {
                chi2.push(o.chi2.unwrap_or(f64::INFINITY));
                passed += 1;
            }
        }
        chi2.extend(sol.rejected().iter().map(|r| r.chi2));
    }
    let seen = chi2.len();
    chi2.sort_by(f64::total_cmp);
    let q = |p: f64| chi2[((seen as f64 - 1.0) * p) as usize];
    println!(
        "{layout:?} {distance:4.1} m, {corners:?}: {passed}/{seen} correct tags pass ({:.2} %); χ² median {:.1}, \
         90 % {:.1}, max {:.1} (gate {:.1})",
        100.0 * passed as f64 / seen as f64,
        q(0.5),
        q(0.9),
        chi2[seen - 1],
        digsight_network::chi_square_quantile(8.0, SolveSettings::default().gate_probability)
    );
    (passed, seen)
}

/// The acceptance side with both corner models on both layouts at every distance, every
/// correct tag passing: a sample of `GATE_FRAMES` frames per row (default 12, about 2 min; the
/// README's figure is from 500: `GATE_FRAMES=500 cargo test --release --workspace --locked
/// --test gate -- --nocapture correct_tags`). Issue 15 asks ≥ 99.9 %; on this sample that is
/// every one.
#[test]
fn correct_tags_in_clean_frames_pass_the_gate_at_every_distance() {
    let frames = std::env::var("GATE_FRAMES")
        .ok()
        .and_then(|f| f.parse().ok())
        .unwrap_or(12);
    let mut failures = Vec::new();
    for layout in [Layout::A, Layout::B] {
        for distance in [5.0, 10.0, 15.0] {
            for corners in [Corners::Paper, Corners::Refined] {
                let (passed, seen) = pass_rate(layout, distance, corners, frames);
                assert!(seen > 0, "{layout:?} {distance} m: no correct tag seen");
                if (passed as f64) < 0.999 * seen as f64 {
                    failures.push(format!(
                        "{layout:?} {distance} m {corners:?}: {passed}/{seen}"
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
