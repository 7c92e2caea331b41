//! The reference scenes of `shared/scenes/prototype.md` as networks, with their true poses and
//! synthetic detections (true corners plus seeded Gaussian pixel noise: the rendering and the
//! real detector are the vision crate's tests). Shared by the integration tests and the bench.

#![allow(dead_code)]

use digsight_network::{Frame, Network, NodeId};
use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::{CameraModel, Detection, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

pub const DEG: f64 = std::f64::consts::PI / 180.0;

/// The paper's 1280×960 camera, f = 1731 px, no distortion.
pub fn paper_camera() -> CameraModel {
    CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5)
}

/// Standard normal samples by Box–Muller from a seeded generator.
pub struct Gaussian {
    rng: StdRng,
}

impl Gaussian {
    pub fn new(seed: u64) -> Self {
        Gaussian {
            rng: StdRng::seed_from_u64(seed),
        }
    }

    pub fn sample(&mut self) -> f64 {
        let u1 = 1.0 - self.rng.random::<f64>();
        let u2 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    pub fn vector2(&mut self) -> Vector2<f64> {
        Vector2::new(self.sample(), self.sample())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// The paper's prototype: one 0.46 m benchmark tag at (−2.4, 7.6, 1.0).
    A,
    /// A 2×2 benchmark board of 0.46 m tags, 0.10 m gaps, at (−1.5, 4.75, 1.0).
    B,
}

#[derive(Debug, Clone, Copy)]
pub struct SceneOptions {
    pub layout: Layout,
    /// The stick marker's distance north of the cab, m.
    pub distance: f64,
    /// The benchmark's survey covariance (None: exact).
    pub benchmark_covariance: Option<Matrix6<f64>>,
    /// A third cab camera at (−0.5, 0, 2.5), also looking at the stick marker.
    pub third_camera: bool,
    /// Mount the stick marker on a "stick" body by an exact constraint instead of leaving it a
    /// node of its own.
    pub stick_body: bool,
    /// Where the scene's local origin is in the world (project) frame: UTM-like coordinates
    /// are 10⁵–10⁶ m from theirs.
    pub origin: Vector3<f64>,
}

impl SceneOptions {
    pub fn new(layout: Layout, distance: f64) -> Self {
        SceneOptions {
            layout,
            distance,
            benchmark_covariance: None,
            third_camera: false,
            stick_body: false,
            origin: Vector3::zeros(),
        }
    }
}

pub struct Scene {
    pub net: Network,
    pub cab: NodeId,
    pub bench: NodeId,
    pub stick_camera: NodeId,
    pub third: Option<NodeId>,
    pub benchmark: NodeId,
    pub stick_marker: NodeId,
    pub stick: Option<NodeId>,
    /// True `T_world_node` of every node.
    pub world_pose: Vec<(NodeId, Isometry3<f64>)>,
    /// (camera, marker) pairs that see each other.
    pub pairs: Vec<(NodeId, NodeId)>,
}

pub const CAB: [f64; 3] = [0.0, 0.0, 2.5];
pub const BENCH_EYE: [f64; 3] = [0.0, 0.0, 2.5];
pub const STICK_EYE: [f64; 3] = [0.3, 0.0, 2.5];
pub const THIRD_EYE: [f64; 3] = [-0.5, 0.0, 2.5];

fn point(p: [f64; 3]) -> Point3<f64> {
    Point3::new(p[0], p[1], p[2])
}

/// The prototype scene: cab cluster (`bench` at (0, 0, 2.5), `stick` at (0.3, 0, 2.5), rigidly
/// joined through a "cab" body at (0, 0, 2.5) by exact constraints), the benchmark (exact in the
/// world unless a covariance is given) and the stick marker (id 10, 0.46 m, at (0.5, d, 1.0)).
/// Cameras by look-at, markers facing their camera, as prototype.md builds them.
pub fn prototype(options: SceneOptions) -> Scene {
    let mut net = Network::new();
    let shift = Translation3::from(options.origin);
    let t_world_cab = shift
        * Isometry3::from_parts(
            Translation3::new(CAB[0], CAB[1], CAB[2]),
            UnitQuaternion::identity(),
        );
    let (bench_centre, board) = match options.layout {
        Layout::A => (
            point([-2.4, 7.6, 1.0]),
            MarkerBoard::single(TagFamily::Tag36h11, 0, 0.46),
        ),
        Layout::B => (
            point([-1.5, 4.75, 1.0]),
            MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 0),
        ),
    };
    let stick_centre = Point3::new(0.5, options.distance, 1.0);
    let t_world_bench =
        shift * look_at(point(BENCH_EYE), bench_centre).expect("horizontal-ish view");
    let t_world_stick_cam = shift * look_at(point(STICK_EYE), stick_centre).expect("view");
    let t_world_benchmark = shift * facing(bench_centre, point(BENCH_EYE)).expect("facing");
    let t_world_stick_marker = shift * facing(stick_centre, point(STICK_EYE)).expect("facing");

    let cab = net.add_body("cab").unwrap();
    let bench = net.add_camera("bench", paper_camera()).unwrap();
    let stick_camera = net.add_camera("stick", paper_camera()).unwrap();
    net.add_constraint(cab, bench, t_world_cab.inverse() * t_world_bench, None)
        .unwrap();
    net.add_constraint(
        cab,
        stick_camera,
        t_world_cab.inverse() * t_world_stick_cam,
        None,
    )
    .unwrap();
    let mut world_pose = vec![
        (cab, t_world_cab),
        (bench, t_world_bench),
        (stick_camera, t_world_stick_cam),
    ];
    let mut pairs = Vec::new();
    let third = options.third_camera.then(|| {
        let t = shift * look_at(point(THIRD_EYE), stick_centre).expect("view");
        let id = net.add_camera("third", paper_camera()).unwrap();
        net.add_constraint(cab, id, t_world_cab.inverse() * t, None)
            .unwrap();
        world_pose.push((id, t));
        id
    });
    let benchmark = net.add_marker("benchmark", board).unwrap();
    net.add_constraint(
        net.world(),
        benchmark,
        t_world_benchmark,
        options.benchmark_covariance,
    )
    .unwrap();
    world_pose.push((benchmark, t_world_benchmark));
    let stick_marker = net
        .add_marker(
            "stick marker",
            MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
        )
        .unwrap();
    world_pose.push((stick_marker, t_world_stick_marker));
    let stick = options.stick_body.then(|| {
        // The stick's frame 0.7 m below and 0.2 m behind the marker, turned: any rigid offset.
        let t_stick_marker = Isometry3::from_parts(
            Translation3::new(0.2, -0.1, 0.7),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.9),
        );
        let id = net.add_body("excavator stick").unwrap();
        net.add_constraint(id, stick_marker, t_stick_marker, None)
            .unwrap();
        world_pose.push((id, t_world_stick_marker * t_stick_marker.inverse()));
        id
    });
    pairs.push((bench, benchmark));
    pairs.push((stick_camera, stick_marker));
    if let Some(t) = third {
        pairs.push((t, stick_marker));
    }
    Scene {
        net,
        cab,
        bench,
        stick_camera,
        third,
        benchmark,
        stick_marker,
        stick,
        world_pose,
        pairs,
    }
}

impl Scene {
    pub fn world_pose(&self, node: NodeId) -> Isometry3<f64> {
        self.world_pose
            .iter()
            .find(|(n, _)| *n == node)
            .map(|(_, t)| *t)
            .expect("every node has a true pose")
    }

    /// True poses of every node (the prediction needs one per group; more must agree).
    pub fn truth(&self) -> Vec<(NodeId, Isometry3<f64>)> {
        self.world_pose.clone()
    }

    /// A camera's detections of a marker's tags, true corners plus N(0, σ²) per coordinate.
    pub fn detections(
        &self,
        camera: NodeId,
        marker: NodeId,
        sigma: f64,
        noise: &mut Gaussian,
    ) -> Vec<Detection> {
        let model = self.net.camera(camera).expect("a camera");
        let board = self.net.marker(marker).expect("a marker");
        let t_c_m = self.world_pose(camera).inverse() * self.world_pose(marker);
        board
            .tags()
            .map(|tag| Detection {
                family: board.family,
                id: tag.id,
                hamming: 0,
                decision_margin: 100.0,
                center: model.project(&(t_c_m * tag.centre)).expect("in front"),
                corners: board.tag_corners(&tag).map(|c| {
                    let u = model.project(&(t_c_m * c)).expect("in front");
                    assert!(model.contains(&u), "corner outside the image: {u}");
                    u + noise.vector2() * sigma
                }),
                corner_covariance: None,
                corner_standing_covariance: None,
            })
            .collect()
    }

    /// Every pair's detections in one frame.
    pub fn frame(&self, sigma: f64, noise: &mut Gaussian) -> Frame {
        let mut frame = Frame::new();
        for &(c, m) in &self.pairs {
            let d = self.detections(c, m, sigma, noise);
            frame.add_detections(&self.net, c, &d).unwrap();
        }
        frame
    }
}

/// The left error `log(T_est · T_true⁻¹)` split into (rotation rad, position m) norms.
pub fn pose_error(truth: &Isometry3<f64>, estimate: &Isometry3<f64>) -> (f64, f64) {
    let d = digsight_network::local_left(truth, estimate);
    (
        Vector3::new(d[0], d[1], d[2]).norm(),
        (estimate.translation.vector - truth.translation.vector).norm(),
    )
}
