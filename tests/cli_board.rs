//! `digsight board` as a user runs it: the real binary renders a board that the real AprilTag
//! detector reads back at the printed scale, an SVG in millimetres, and clean refusals.

mod common;

use common::*;

use std::path::Path;

use digsight_vision::{Detector, DetectorSettings};

/// 2×4 tag36h11, ids 10..=17; at 300 dpi a cell is 2.54 mm = 30 px, the tag 240 px, the gap
/// 60 px, the margin 150 px: paper 127 × 76.2 mm = 1500 × 900 px.
const LAYOUT: &str = r#"
family = "tag36h11"
rows = 2
cols = 4
tag_size = 0.02032
gap = 0.00508
first_id = 10
margin = 0.0127
label = "test <board> & co"
"#;

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_owned()
}

/// The pHYs chunk's (x px/unit, y px/unit, unit) from a PNG file.
fn phys(png: &[u8]) -> Option<(u32, u32, u8)> {
    let mut at = 8;
    while at + 12 <= png.len() {
        let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
        if &png[at + 4..at + 8] == b"pHYs" {
            let d = &png[at + 8..at + 8 + len];
            return Some((
                u32::from_be_bytes(d[0..4].try_into().unwrap()),
                u32::from_be_bytes(d[4..8].try_into().unwrap()),
                d[8],
            ));
        }
        at += 12 + len;
    }
    None
}

fn attr<'a>(tag: &'a str, name: &str) -> &'a str {
    let key = format!(" {name}=\"");
    let start = tag.find(&key).unwrap_or_else(|| panic!("{name} in {tag}")) + key.len();
    &tag[start..start + tag[start..].find('"').unwrap()]
}

#[test]
fn png_is_read_back_by_the_detector_at_the_printed_scale() {
    let dir = tempfile::tempdir().unwrap();
    let layout = write(dir.path(), "board.toml", LAYOUT);
    let png = dir.path().join("board.png");
    let svg = dir.path().join("board.svg");
    let out = digsight(&[
        "board",
        "--layout",
        &layout,
        "--png",
        png.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    println!("{text}");
    assert!(text.contains("paper 127.000 x 76.200 mm"), "{text}");
    assert!(text.contains("ids 10..=17"), "{text}");
    assert!(
        text.contains("cells are whole pixels at 300 dpi: true scale"),
        "{text}"
    );

    let dpi = 300.0;
    let bytes = std::fs::read(&png).unwrap();
    // 300 dpi = 11811.02 px/m, unit metre.
    assert_eq!(phys(&bytes), Some((11811, 11811, 1)));
    let gray = image::load_from_memory(&bytes).unwrap();
    assert_eq!(gray.color(), image::ColorType::L8);
    let gray = gray.into_luma8();
    let px = |mm: f64| mm * dpi / 25.4;
    assert_eq!(gray.dimensions(), (1500, 900));
    assert_eq!(
        (gray.width() as f64, gray.height() as f64),
        (px(127.0).round(), px(76.2).round())
    );

    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let mut found = detector.detect(&gray).unwrap();
    found.sort_by_key(|d| d.id);
    let ids: Vec<u32> = found.iter().map(|d| d.id).collect();
    assert_eq!(ids, (10..=17).collect::<Vec<_>>());
    let tag_px = px(20.32);
    let pitch_px = px(20.32 + 5.08);
    let mut worst_edge: f64 = 0.0;
    for d in &found {
        assert_eq!(d.hamming, 0, "id {}", d.id);
        for i in 0..4 {
            let e = (d.corners[(i + 1) % 4] - d.corners[i]).norm();
            worst_edge = worst_edge.max((e - tag_px).abs());
            assert!(
                (e - tag_px).abs() < 1.0,
                "id {} edge {i}: {e} px vs {tag_px}",
                d.id
            );
        }
        // Row-major from the top-left: id 10 + 4 r + c at the expected centre.
        let k = d.id - 10;
        let (r, c) = ((k / 4) as f64, (k % 4) as f64);
        // Bitmap of 10 cells (300 px), black square centred in it; our pixel centres convention.
        let expect_x = 150.0 + c * pitch_px + 150.0 - 0.5;
        let expect_y = 150.0 + r * pitch_px + 150.0 - 0.5;
        assert!(
            (d.center.x - expect_x).abs() < 1.0 && (d.center.y - expect_y).abs() < 1.0,
            "id {} at {:?}, expected ({expect_x}, {expect_y})",
            d.id,
            d.center
        );
    }
    // Neighbours' corner spacing: the pitch.
    let mut worst_pitch: f64 = 0.0;
    for d in &found {
        if (d.id - 10) % 4 < 3 {
            let n = found.iter().find(|n| n.id == d.id + 1).unwrap();
            for i in 0..4 {
                let dx = n.corners[i].x - d.corners[i].x;
                worst_pitch = worst_pitch.max((dx - pitch_px).abs());
                assert!((dx - pitch_px).abs() < 1.0, "{dx} vs {pitch_px}");
            }
        }
    }
    println!("worst edge error {worst_edge:.3} px, worst pitch error {worst_pitch:.3} px");

    let svg = std::fs::read_to_string(&svg).unwrap();
    assert!(svg.starts_with("<?xml"));
    assert!(svg.trim_end().ends_with("</svg>"));
    let root = &svg[svg.find("<svg").unwrap()..];
    let root = &root[..root.find('>').unwrap()];
    let mm = |v: &str| v.strip_suffix("mm").unwrap().parse::<f64>().unwrap();
    assert!((mm(attr(root, "width")) - 127.0).abs() < 1e-3);
    assert!((mm(attr(root, "height")) - 76.2).abs() < 1e-3);
    assert_eq!(attr(root, "viewBox"), "0 0 127.0000 76.2000");
    // Balanced enough to be XML: every rect closed, the label escaped.
    assert_eq!(
        svg.matches("<rect").count(),
        svg.matches("/>").count(),
        "{svg}"
    );
    assert!(svg.contains("test &lt;board&gt; &amp; co"));
    assert!(svg.contains(">100 mm</text>"));
}

#[test]
fn non_integer_cells_are_rounded_and_the_printed_size_stated() {
    let dir = tempfile::tempdir().unwrap();
    let layout = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/calibration-board.toml");
    let png = dir.path().join("b.png");
    let out = digsight(&[
        "board",
        "--layout",
        layout.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
        "--dpi",
        "150",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    println!("{text}");
    // 5 mm cells at 150 dpi = 29.53 px → 30 px: the tag prints at 8 × 30 / 150 in = 40.64 mm.
    assert!(text.contains("cell 30 px"), "{text}");
    assert!(text.contains("the tag is 40.640 mm (+1.60 %)"), "{text}");
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(phys(&bytes), Some((5906, 5906, 1)));
    let gray = image::load_from_memory(&bytes).unwrap().into_luma8();
    // 2 × 89 px margin + 4 × (240 + 59) px pitch + 300 px bitmap; 2 × 89 + 2 × 299 + 300.
    assert_eq!(
        gray.dimensions(),
        (178 + 4 * 299 + 300, 178 + 2 * 299 + 300)
    );
    let mut detector = Detector::new(DetectorSettings::default()).unwrap();
    let found = detector.detect(&gray).unwrap();
    let mut ids: Vec<u32> = found.iter().map(|d| d.id).collect();
    ids.sort();
    assert_eq!(ids, (0..15).collect::<Vec<_>>());
}

/// Runs `board` on a layout with one line changed; returns stderr, checking nothing was written.
fn refused(change: (&str, &str)) -> String {
    let dir = tempfile::tempdir().unwrap();
    let text = LAYOUT.replace(change.0, change.1);
    assert_ne!(text, LAYOUT);
    let layout = write(dir.path(), "bad-board.toml", &text);
    let png = dir.path().join("out.png");
    let svg = dir.path().join("out.svg");
    let out = digsight(&[
        "board",
        "--layout",
        &layout,
        "--png",
        png.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(files, vec!["bad-board.toml"], "nothing but the layout");
    let err = stderr(&out);
    assert!(err.contains("bad-board.toml"), "names the file: {err}");
    err
}

#[test]
fn bad_layouts_name_the_file_and_field_and_write_nothing() {
    let err = refused(("\"tag36h11\"", "\"tag99h1\""));
    assert!(err.contains("`family`") && err.contains("tag99h1"), "{err}");

    // tag36h11 has 587 codes: 580..=587 is one too many.
    let err = refused(("first_id = 10", "first_id = 580"));
    assert!(err.contains("`first_id`") && err.contains("587"), "{err}");

    let err = refused(("rows = 2\n", ""));
    assert!(
        err.contains("missing field") && err.contains("rows"),
        "{err}"
    );

    let err = refused(("margin", "colour = \"red\"\nmargin"));
    assert!(
        err.contains("unknown field") && err.contains("colour"),
        "{err}"
    );

    let err = refused(("tag_size = 0.02032", "tag_size = -0.02"));
    assert!(err.contains("`tag_size`"), "{err}");

    // Less than 2 cells (5.08 mm) between black squares: the quiet zones would overlap.
    let err = refused(("gap = 0.00508", "gap = 0.004"));
    assert!(err.contains("`gap`"), "{err}");

    let err = refused(("margin = 0.0127", "margin = 0.001"));
    assert!(err.contains("`margin`"), "{err}");
}
