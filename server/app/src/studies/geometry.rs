//! Small geometric questions the studies ask: is a board in a camera's view, and how far apart
//! are two directions.

use digsight_vision::{CameraModel, MarkerBoard};
use nalgebra::{Isometry3, Vector3};

/// Whether every tag of the board is seen by the camera at `T_camera_marker`: in front of it,
/// facing it (the camera on the printed side, as [`digsight_network::prediction`] requires for
/// its automatic pairs) and with all four corners inside the image. Detectability (pixels per
/// tag, blur) is not modelled, as in the prediction itself.
pub fn board_in_view(model: &CameraModel, t_c_m: &Isometry3<f64>, board: &MarkerBoard) -> bool {
    let normal = t_c_m.rotation * Vector3::z();
    board.tags().all(|tag| {
        let centre = t_c_m * tag.centre;
        centre.coords.dot(&normal) > 0.0
            && board.tag_corners(&tag).iter().all(|p| {
                model
                    .project(&(t_c_m * p))
                    .is_ok_and(|u| model.contains(&u))
            })
    })
}

/// The angle between two lines (directions of either sign), degrees in [0, 90]; None if either
/// is zero. An eigenvector's sign is arbitrary, so this is how it compares with a line of sight.
pub fn angle_between_lines_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> Option<f64> {
    let (a, b) = (a.try_normalize(0.0)?, b.try_normalize(0.0)?);
    Some(a.dot(&b).abs().min(1.0).acos().to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;
    use digsight_vision::TagFamily;
    use digsight_vision::render::placement::{facing, look_at};
    use nalgebra::Point3;

    #[test]
    fn lines_of_either_sign_are_the_same_line() {
        let a = Vector3::new(1.0, 0.0, 0.0);
        assert!(angle_between_lines_deg(&a, &-a).unwrap() < 1e-9);
        let b = Vector3::new(1.0, 1.0, 0.0);
        assert!((angle_between_lines_deg(&a, &b).unwrap() - 45.0).abs() < 1e-9);
        assert_eq!(angle_between_lines_deg(&a, &Vector3::zeros()), None);
    }

    #[test]
    fn a_tag_ahead_is_in_view_and_one_behind_or_turned_away_is_not() {
        let model = CameraModel::pinhole(1280, 960, 1731.0, 1731.0, 639.5, 479.5);
        let board = MarkerBoard::single(TagFamily::Tag36h11, 0, 0.46);
        let eye = Point3::new(0.0, 0.0, 0.0);
        let cam = look_at(eye, Point3::new(0.0, 10.0, 0.0)).unwrap();
        let ahead = facing(Point3::new(0.0, 10.0, 0.0), eye).unwrap();
        assert!(board_in_view(&model, &(cam.inverse() * ahead), &board));
        let turned_away = facing(Point3::new(0.0, 10.0, 0.0), Point3::new(0.0, 20.0, 0.0)).unwrap();
        assert!(!board_in_view(
            &model,
            &(cam.inverse() * turned_away),
            &board
        ));
        let aside = facing(Point3::new(8.0, 10.0, 0.0), eye).unwrap();
        assert!(!board_in_view(&model, &(cam.inverse() * aside), &board));
    }
}
