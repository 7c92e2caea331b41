//! A printable AprilTag grid board's layout, read from TOML (`digsight board --layout FILE`).
//!
//! ```toml
//! family = "tag36h11"   # any AprilTag family the C library knows (see `digsight detect --help`)
//! rows = 3              # tags down
//! cols = 5              # tags across
//! tag_size = 0.040      # m: edge of each tag's black square (AprilTag's convention)
//! gap = 0.010           # m: between neighbouring tags' black squares
//! first_id = 0          # ids are first_id, first_id + 1, … row-major from the top-left
//! margin = 0.015        # m: white border around the tags' bitmaps, at least one tag cell
//! label = "optional text printed in the top margin of the SVG"
//! ```
//!
//! The layout is `digsight_vision::MarkerBoard::grid`'s: centre spacing = `tag_size + gap`, ids
//! row-major from the top-left as a camera in front of the board sees it. One tag cell is
//! `tag_size / family.width_at_border()`; each tag's bitmap is `family.total_width()` cells, the
//! black square centred in it. `gap` must leave room for the whole bitmaps (quiet zone or outer
//! data ring): at least `total_width − width_at_border` cells (2 cells for tag36h11), so that
//! neighbouring bitmaps never overlap. `margin` is measured from the outer bitmaps' edge to the
//! paper's edge. All fields but `label` are required and unknown fields are refused.

use std::path::{Path, PathBuf};

use anyhow::Context;
use digsight_vision::{MarkerBoard, TagFamily};
use serde::Deserialize;

/// The file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLayout {
    family: String,
    rows: u32,
    cols: u32,
    tag_size: f64,
    gap: f64,
    first_id: u32,
    margin: f64,
    #[serde(default)]
    label: Option<String>,
}

/// A checked board layout.
#[derive(Debug, Clone)]
pub struct BoardLayout {
    pub path: PathBuf,
    pub board: MarkerBoard,
    pub first_id: u32,
    /// White border around the bitmaps, metres.
    pub margin: f64,
    pub label: Option<String>,
}

impl BoardLayout {
    /// Reads, parses and checks a board layout file; every error names the file and the field.
    pub fn load(path: &Path) -> anyhow::Result<BoardLayout> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read board layout {}", path.display()))?;
        BoardLayout::parse(path, &text)
    }

    /// [`BoardLayout::load`] of a file's text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<BoardLayout> {
        let file = path.display();
        let raw: RawLayout =
            toml::from_str(text).with_context(|| format!("{file}: not a valid board layout"))?;
        let fail = |field: &str, msg: String| anyhow::anyhow!("{file}: field `{field}`: {msg}");

        let family: TagFamily = raw
            .family
            .parse()
            .map_err(|e: digsight_vision::family::UnknownFamily| fail("family", e.to_string()))?;
        if raw.rows == 0 || raw.rows > 1000 {
            return Err(fail("rows", format!("{} must be 1 to 1000", raw.rows)));
        }
        if raw.cols == 0 || raw.cols > 1000 {
            return Err(fail("cols", format!("{} must be 1 to 1000", raw.cols)));
        }
        if !(raw.tag_size.is_finite() && raw.tag_size > 0.0 && raw.tag_size <= 10.0) {
            return Err(fail(
                "tag_size",
                format!("{} m must be positive and at most 10 m", raw.tag_size),
            ));
        }
        let cell = raw.tag_size / family.width_at_border() as f64;
        let min_gap = cell * (family.total_width() - family.width_at_border()) as f64;
        if !(raw.gap.is_finite() && raw.gap >= min_gap * (1.0 - 1e-9) && raw.gap <= 10.0) {
            return Err(fail(
                "gap",
                format!(
                    "{} m must be at least {} m ({} cells of {} m, so that neighbouring {family} \
                     bitmaps do not overlap) and at most 10 m",
                    raw.gap,
                    min_gap,
                    family.total_width() - family.width_at_border(),
                    cell
                ),
            ));
        }
        if !(raw.margin.is_finite() && raw.margin >= cell * (1.0 - 1e-9) && raw.margin <= 10.0) {
            return Err(fail(
                "margin",
                format!(
                    "{} m must be at least one tag cell ({cell} m) and at most 10 m",
                    raw.margin
                ),
            ));
        }
        let ncodes = family.code_count();
        let count = raw.rows as u64 * raw.cols as u64;
        if raw.first_id as u64 + count > ncodes as u64 {
            return Err(fail(
                "first_id",
                format!(
                    "ids {}..={} of a {}x{} board are beyond {family}'s {ncodes} codes (0..={})",
                    raw.first_id,
                    raw.first_id as u64 + count - 1,
                    raw.rows,
                    raw.cols,
                    ncodes - 1
                ),
            ));
        }
        if let Some(label) = &raw.label
            && label.chars().any(char::is_control)
        {
            return Err(fail("label", "must be one line of text".into()));
        }
        let board = MarkerBoard::grid(
            family,
            raw.rows,
            raw.cols,
            raw.tag_size,
            raw.gap,
            raw.first_id,
        );
        board.validate().with_context(|| format!("{file}: board"))?;
        Ok(BoardLayout {
            path: path.to_owned(),
            board,
            first_id: raw.first_id,
            margin: raw.margin,
            label: raw.label.filter(|l| !l.trim().is_empty()),
        })
    }

    /// Edge of one tag cell, metres.
    pub fn cell(&self) -> f64 {
        self.board.tag_size / self.board.family.width_at_border() as f64
    }

    /// The paper's size, metres: (width, height).
    pub fn paper_size(&self) -> (f64, f64) {
        let (hw, hh) = self.board.half_extent();
        (2.0 * (hw + self.margin), 2.0 * (hh + self.margin))
    }

    /// The last tag id.
    pub fn last_id(&self) -> u32 {
        self.first_id + self.board.rows * self.board.cols - 1
    }
}
