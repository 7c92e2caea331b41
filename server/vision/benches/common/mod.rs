//! The benches' scene: the paper's camera (1280×960, f = 1731 px) and one 0.46 m tag36h11 tag.

use digsight_vision::render::placement::{facing, look_at};
use digsight_vision::render::{PlacedMarker, Scene};
use digsight_vision::{CameraModel, Distortion, MarkerBoard, TagFamily};
use nalgebra::{Isometry3, Point3};

/// The tag `distance` m ahead (along the world's y), facing a camera 2.5 m up.
pub fn scene_at(distance: f64) -> (CameraModel, Isometry3<f64>, Scene) {
    let camera = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
    let eye = Point3::new(0.0, 0.0, 2.5);
    let centre = Point3::new(0.05 * distance, distance, 1.0);
    let scene = Scene {
        markers: vec![PlacedMarker {
            board: MarkerBoard::single(TagFamily::Tag36h11, 10, 0.46),
            pose: facing(centre, eye).expect("a tag facing the camera"),
        }],
    };
    (
        camera,
        look_at(eye, centre).expect("a view of the tag"),
        scene,
    )
}

/// `camera` through a lens with the barrel and tangential distortion of a wide webcam
/// (k1 −0.25, k2 0.08, p1 4e-4, p2 −3e-4).
pub fn distorted(camera: &CameraModel) -> CameraModel {
    let mut lens = *camera;
    lens.distortion = Distortion {
        k1: -0.25,
        k2: 0.08,
        p1: 4e-4,
        p2: -3e-4,
        k3: 0.0,
    };
    lens
}
