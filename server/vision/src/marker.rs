//! Markers: a flat board of one or more tags of one family in a known layout.
//!
//! Marker frame (AprilTag's, and `shared/scenes/prototype.md`'s): origin at the board's centre,
//! x to the right and y down as a camera in front of the board sees it, z into the board. Tags are
//! laid row-major from the top-left (id order); centre spacing = tag size + gap. Tag size is the
//! edge of the black square (AprilTag's convention).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::family::TagFamily;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerBoard {
    pub family: TagFamily,
    /// Edge of each tag's black square, metres.
    pub tag_size: f64,
    #[serde(default = "one")]
    pub rows: u32,
    #[serde(default = "one")]
    pub cols: u32,
    /// Space between neighbouring tags' black squares, metres.
    #[serde(default)]
    pub gap: f64,
    /// Tag ids, row-major from the top-left; `rows * cols` of them.
    pub ids: Vec<u32>,
}

fn one() -> u32 {
    1
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MarkerError {
    #[error("tag size {0} m must be positive and finite")]
    TagSize(f64),
    #[error("gap {0} m must be non-negative and finite")]
    Gap(f64),
    #[error("a {rows}x{cols} board needs {} ids, got {got}", rows * cols)]
    IdCount { rows: u32, cols: u32, got: usize },
    #[error("tag id {id} appears twice on the board")]
    DuplicateId { id: u32 },
    #[error("tag id {id} is outside {family}'s {ncodes} codes")]
    IdOutOfRange {
        id: u32,
        family: TagFamily,
        ncodes: u32,
    },
}

/// One tag's place on a board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardTag {
    pub id: u32,
    /// The tag centre in the marker frame.
    pub centre: Point3<f64>,
}

impl MarkerBoard {
    /// A single tag.
    pub fn single(family: TagFamily, id: u32, tag_size: f64) -> Self {
        MarkerBoard {
            family,
            tag_size,
            rows: 1,
            cols: 1,
            gap: 0.0,
            ids: vec![id],
        }
    }

    /// A `rows`×`cols` grid with consecutive ids from `first_id`.
    pub fn grid(
        family: TagFamily,
        rows: u32,
        cols: u32,
        tag_size: f64,
        gap: f64,
        first_id: u32,
    ) -> Self {
        MarkerBoard {
            family,
            tag_size,
            rows,
            cols,
            gap,
            ids: (first_id..first_id + rows * cols).collect(),
        }
    }

    pub fn validate(&self) -> Result<(), MarkerError> {
        if !(self.tag_size.is_finite() && self.tag_size > 0.0) {
            return Err(MarkerError::TagSize(self.tag_size));
        }
        if !(self.gap.is_finite() && self.gap >= 0.0) {
            return Err(MarkerError::Gap(self.gap));
        }
        if self.ids.len() != (self.rows * self.cols) as usize {
            return Err(MarkerError::IdCount {
                rows: self.rows,
                cols: self.cols,
                got: self.ids.len(),
            });
        }
        let ncodes = self.family.code_count();
        for (i, &id) in self.ids.iter().enumerate() {
            if self.ids[..i].contains(&id) {
                return Err(MarkerError::DuplicateId { id });
            }
            if id >= ncodes {
                return Err(MarkerError::IdOutOfRange {
                    id,
                    family: self.family,
                    ncodes,
                });
            }
        }
        Ok(())
    }

    /// Centre-to-centre spacing of neighbouring tags.
    pub fn pitch(&self) -> f64 {
        self.tag_size + self.gap
    }

    pub fn tags(&self) -> impl Iterator<Item = BoardTag> + '_ {
        let pitch = self.pitch();
        let (rows, cols) = (self.rows as f64, self.cols as f64);
        self.ids.iter().enumerate().map(move |(k, &id)| {
            let r = (k as u32 / self.cols) as f64;
            let c = (k as u32 % self.cols) as f64;
            BoardTag {
                id,
                centre: Point3::new(
                    (c - (cols - 1.0) / 2.0) * pitch,
                    (r - (rows - 1.0) / 2.0) * pitch,
                    0.0,
                ),
            }
        })
    }

    /// The tag with this id, if it is on the board.
    pub fn tag(&self, id: u32) -> Option<BoardTag> {
        self.tags().find(|t| t.id == id)
    }

    /// The four corners of a tag's black square in the marker frame, in AprilTag's detection
    /// order: bottom-left, bottom-right, top-right, top-left as the camera sees the tag, which is
    /// counter-clockwise in the image.
    pub fn tag_corners(&self, tag: &BoardTag) -> [Point3<f64>; 4] {
        let h = self.tag_size / 2.0;
        let c = tag.centre;
        [
            Point3::new(c.x - h, c.y + h, 0.0),
            Point3::new(c.x + h, c.y + h, 0.0),
            Point3::new(c.x + h, c.y - h, 0.0),
            Point3::new(c.x - h, c.y - h, 0.0),
        ]
    }

    /// Corners of a tag by id.
    pub fn corners_of(&self, id: u32) -> Option<[Point3<f64>; 4]> {
        self.tag(id).map(|t| self.tag_corners(&t))
    }

    /// Half-extent of the board's tags including their full bitmaps (the quiet zone around the
    /// black square for families whose bitmap has one), metres: (half-width, half-height).
    pub fn half_extent(&self) -> (f64, f64) {
        let cell = self.tag_size / self.family.width_at_border() as f64;
        let bitmap = cell * self.family.total_width() as f64;
        let pitch = self.pitch();
        (
            ((self.cols - 1) as f64 * pitch + bitmap) / 2.0,
            ((self.rows - 1) as f64 * pitch + bitmap) / 2.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_row_major_from_the_top_left() {
        let b = MarkerBoard::grid(TagFamily::Tag36h11, 2, 2, 0.46, 0.10, 0);
        b.validate().unwrap();
        let t: Vec<_> = b.tags().collect();
        assert_eq!(t[0].id, 0);
        assert!((t[0].centre - Point3::new(-0.28, -0.28, 0.0)).norm() < 1e-12);
        assert!((t[1].centre - Point3::new(0.28, -0.28, 0.0)).norm() < 1e-12);
        assert!((t[2].centre - Point3::new(-0.28, 0.28, 0.0)).norm() < 1e-12);
        assert!((t[3].centre - Point3::new(0.28, 0.28, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn corners_start_bottom_left_and_turn_counter_clockwise_on_screen() {
        let b = MarkerBoard::single(TagFamily::Tag36h11, 3, 0.2);
        let c = b.corners_of(3).unwrap();
        // y is down: bottom-left has the larger y.
        assert_eq!((c[0].x, c[0].y), (-0.1, 0.1));
        assert_eq!((c[2].x, c[2].y), (0.1, -0.1));
        // Signed area with y down: negative in (x, y) maths orientation means CCW on screen.
        let area: f64 = (0..4)
            .map(|i| {
                let (a, b) = (c[i], c[(i + 1) % 4]);
                a.x * b.y - b.x * a.y
            })
            .sum();
        assert!(area < 0.0);
    }

    #[test]
    fn bad_boards_are_refused() {
        let mut b = MarkerBoard::grid(TagFamily::Tag36h11, 1, 2, 0.2, 0.05, 0);
        b.ids = vec![4, 4];
        assert_eq!(b.validate(), Err(MarkerError::DuplicateId { id: 4 }));
        b.ids = vec![4];
        assert!(matches!(b.validate(), Err(MarkerError::IdCount { .. })));
        b.ids = vec![0, 9999];
        assert!(matches!(
            b.validate(),
            Err(MarkerError::IdOutOfRange { .. })
        ));
        b.ids = vec![0, 1];
        b.tag_size = -1.0;
        assert!(matches!(b.validate(), Err(MarkerError::TagSize(_))));
    }
}
