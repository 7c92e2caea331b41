//! Placing cameras and markers the way `shared/scenes/prototype.md` describes them.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// T_world_camera for a camera at `position` looking at `target`, with its x axis horizontal:
/// z = unit(target − position), x = unit(z × up), y = z × x. None if it looks straight up or down.
pub fn look_at(position: Point3<f64>, target: Point3<f64>) -> Option<Isometry3<f64>> {
    let z = (target - position).try_normalize(1e-12)?;
    let x = z.cross(&Vector3::z()).try_normalize(1e-9)?;
    let y = z.cross(&x);
    Some(pose_from_axes(position, x, y, z))
}

/// T_world_marker for an upright board centred at `centre` that faces a camera at `camera`: z
/// horizontal from the camera towards the board (into it), y straight down, x = y × z (to the
/// right as the camera sees it). None if the camera is straight above or below the centre.
pub fn facing(centre: Point3<f64>, camera: Point3<f64>) -> Option<Isometry3<f64>> {
    let mut towards = centre - camera;
    towards.z = 0.0;
    let z = towards.try_normalize(1e-12)?;
    let y = -Vector3::z();
    let x = y.cross(&z);
    Some(pose_from_axes(centre, x, y, z))
}

/// Turns a marker about its own vertical axis (yaw, positive turns its right edge away from the
/// camera) and then tilts its top away from the camera (pitch), keeping its centre.
pub fn turned(marker: &Isometry3<f64>, yaw: f64, pitch: f64) -> Isometry3<f64> {
    // In the marker frame y is down, x right and z away from the camera: yaw about −y, pitch
    // about −x.
    let local = UnitQuaternion::from_axis_angle(&-Vector3::y_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&-Vector3::x_axis(), pitch);
    Isometry3::from_parts(marker.translation, marker.rotation * local)
}

fn pose_from_axes(
    origin: Point3<f64>,
    x: Vector3<f64>,
    y: Vector3<f64>,
    z: Vector3<f64>,
) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(origin.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_looks_along_z_with_y_down() {
        let t = look_at(Point3::new(0.0, 0.0, 2.5), Point3::new(0.0, 10.0, 2.5)).unwrap();
        let r = t.rotation.to_rotation_matrix();
        assert!((r * Vector3::z() - Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::y() + Vector3::z()).norm() < 1e-12);
        assert!((r * Vector3::x() - Vector3::x()).norm() < 1e-12);
        assert!(look_at(Point3::origin(), Point3::new(0.0, 0.0, 5.0)).is_none());
    }

    #[test]
    fn facing_marker_is_upright_and_turned_into_the_view() {
        let m = facing(Point3::new(0.5, 10.0, 1.0), Point3::new(0.3, 0.0, 2.5)).unwrap();
        let r = m.rotation.to_rotation_matrix();
        let z = r * Vector3::z();
        assert!(z.z.abs() < 1e-12 && z.y > 0.99);
        assert!((r * Vector3::y() + Vector3::z()).norm() < 1e-12);
        // Its right (x) is the camera's right: east when looking north.
        assert!((r * Vector3::x()).x > 0.99);
    }

    #[test]
    fn positive_pitch_tilts_the_top_away() {
        let m = facing(Point3::new(0.0, 10.0, 1.0), Point3::new(0.0, 0.0, 1.0)).unwrap();
        let t = turned(&m, 0.0, 0.3);
        // The top edge (marker y = −h) moves further north.
        let top = t * Point3::new(0.0, -0.2, 0.0);
        assert!(top.y > 10.0 && top.z > 1.0);
        let y = turned(&m, 0.3, 0.0);
        assert!((y * Point3::new(0.2, 0.0, 0.0)).y > 10.0);
    }
}
