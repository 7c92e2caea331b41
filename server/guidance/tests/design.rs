//! Design profiles (issue 5): the samples in `design_profiles/` against hand-computed values,
//! the real LandXML exports in `shared/landxml/`, and malformed input refused with its place.
//!
//! Frame: X east, Y north, Z up (m). Offsets + left of increasing station. Δ = z − z_design.

use std::path::{Path, PathBuf};

use digsight_guidance::design::{
    Design, DesignError, DesignKind, GradeBand, LoadOptions, inspect, inspect_text,
};
use digsight_guidance::landxml::FOOT_M;
use nalgebra::Point3;

const MM: f64 = 1e-3;

fn sample(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../design_profiles")
        .join(name)
}

fn shared(name: &str) -> PathBuf {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/landxml"
    ))
    .join(name)
}

fn close(actual: Option<f64>, expected: f64, tol: f64, what: &str) {
    let a = actual.unwrap_or_else(|| panic!("{what}: no value, expected {expected}"));
    assert!((a - expected).abs() <= tol, "{what}: {a} vs {expected}");
}

// ---------------------------------------------------------------------------------------
// (a) straight-trench.json: centreline (0.5, 3) → (0.5, 20), heading north, 17 m, stations
// 0…17. Bottom −1.00 at 0 falling 1 % to −1.17 at 17. Bottom 0.8 m, sides 0.5, depth 1.5:
// plan half-width 0.4 + 0.5·1.5 = 1.15 m each side. Heading north, so left (+ offset) is
// west (−x): offset = 0.5 − x, station = y − 3.
// ---------------------------------------------------------------------------------------

#[test]
fn straight_trench_hand_values() {
    let d = Design::load(&sample("straight-trench.json")).expect("loads");
    assert_eq!(d.tolerance().above, 0.03);
    assert_eq!(d.station_range(), Some((0.0, 17.0)));

    // Teeth at (0.3, 10.0, −1.05): station 7, offset +0.2 (left, on the bottom);
    // bottom −1 − 0.01·7 = −1.07; Δ = −1.05 − (−1.07) = +0.02 → on grade (≤ 0.03).
    let q = d.query(Point3::new(0.3, 10.0, -1.05));
    close(q.station, 7.0, MM, "station");
    close(q.offset, 0.2, MM, "offset");
    close(q.design_elevation, -1.07, MM, "bottom");
    close(q.design_grade, -0.01, 1e-9, "grade");
    close(q.cut_fill, 0.02, MM, "Δ");
    assert_eq!(q.band, Some(GradeBand::OnGrade));
    assert!(q.inside);

    // (1.2, 14.0, 0.0): station 11, offset −0.7 (right): 0.3 m beyond the bottom edge on a
    // 0.5 side → +0.6 above the bottom −1.11: −0.51; cross slope dz/do = −1/0.5 = −2.
    // Δ = 0.51 → CUT.
    let q = d.query(Point3::new(1.2, 14.0, 0.0));
    close(q.station, 11.0, MM, "station");
    close(q.offset, -0.7, MM, "offset");
    close(q.design_elevation, -0.51, MM, "right slope");
    close(q.design_cross_slope, -2.0, 1e-9, "cross slope");
    assert_eq!(q.band, Some(GradeBand::Cut));

    // (−0.1, 5.0, −1.2): station 2, offset +0.6 left: −1.02 + 0.2/0.5 = −0.62; Δ = −0.58 → FILL.
    let q = d.query(Point3::new(-0.1, 5.0, -1.2));
    close(q.design_elevation, -0.62, MM, "left slope");
    assert_eq!(q.band, Some(GradeBand::Fill));

    // 1.2 m left is beyond the 1.15 m plan half-width: outside, still answered.
    assert!(!d.query(Point3::new(-0.7, 10.0, 0.0)).inside);
    // 0.02 m before the start is within the end tolerance; 1 m before is off the design.
    let q = d.query(Point3::new(0.5, 2.98, -1.0));
    close(q.station, -0.02, MM, "station before start");
    assert!(!q.inside);
    assert_eq!(d.query(Point3::new(0.5, 2.0, -1.0)).station, None);

    let line = d.centreline();
    assert_eq!(line.len(), 18, "every 1 m over 17 m, both ends");
    let edges = d.edges();
    assert_eq!(edges.len(), 4);
    // Top left edge at station 0: x = 0.5 − 1.15, z = −1 + 1.5.
    let top_left = &edges[2].points[0];
    assert!((top_left[0] + 0.65).abs() < MM && (top_left[2] - 0.5).abs() < MM);
    println!(
        "straight trench: length {:.3} m, {} centreline samples, {} profile samples",
        d.alignment().unwrap().length(),
        line.len(),
        d.profile_samples().len()
    );
}

// ---------------------------------------------------------------------------------------
// (b) curved-trench.xml. Line (0.5, 3) → (0.5, 10) north, 7 m (sta 0–7). Clockwise arc,
// centre (60.5, 10), R 60, sweep 0.1 rad = 6 m (sta 7–13): the point at sweep φ is
// (60.5 − 60 cos φ, 10 + 60 sin φ); end (0.799750083, 15.990004999), heading 0.1 rad east of
// north. Line of 5 m on (sin 0.1, cos 0.1) = (0.099833417, 0.995004165) (sta 13–18) to
// (1.298917167, 20.965025825).
// A right turn: the centre is on the right, so nearer the centre is − offset.
// ---------------------------------------------------------------------------------------

#[test]
fn curved_alignment_hand_values() {
    let d = Design::load(&sample("curved-trench.xml")).expect("loads");
    let a = d.alignment().expect("alignment");
    close(Some(a.length()), 18.0, 1e-6, "length");
    let cases = [
        // On the first line: (0.7, 8): station 8 − 3 = 5, 0.2 m east = right: −0.2.
        ((0.7, 8.0), 5.0, -0.2),
        // On the arc at φ = 0.05 (station 7 + 60·0.05 = 10), radius 59.7:
        // (60.5 − 59.7 cos 0.05, 10 + 59.7 sin 0.05) = (0.874609454, 12.983756405): −0.3.
        ((0.874609454, 12.983756405), 10.0, -0.3),
        // Same φ, radius 60.4: (0.175484272, 13.018741824): +0.4 (left, outside the bend).
        ((0.175484272, 13.018741824), 10.0, 0.4),
        // Last line, 2 m past its start (station 15), 0.25 m left along the left normal
        // (−cos 0.1, sin 0.1): (0.750665875, 18.004971684).
        ((0.750665875, 18.004971684), 15.0, 0.25),
    ];
    for ((x, y), station, offset) in cases {
        let q = d.query(Point3::new(x, y, 0.0));
        close(q.station, station, MM, &format!("station at ({x}, {y})"));
        close(q.offset, offset, MM, &format!("offset at ({x}, {y})"));
    }
    // point_at on the arc, φ = 0.05: (60.5 − 60 cos 0.05, 10 + 60 sin 0.05)
    // = (60.5 − 59.925015624, 10 + 2.998750156) = (0.574984376, 12.998750156);
    // heading π/2 − 0.05.
    let (p, h) = a.point_at(10.0).unwrap();
    assert!(
        (p.x - 0.574984376).abs() < 1e-6 && (p.y - 12.998750156).abs() < 1e-6,
        "{p}"
    );
    assert!((h - (std::f64::consts::FRAC_PI_2 - 0.05)).abs() < 1e-9);
    println!(
        "curved trench: length {:.6} m, stations {:?}",
        a.length(),
        d.station_range()
    );
}

// Profile: PVI (0, −1.00), ParaCurve L 10 at (9, −1.09), PVI (18, −1.27): g1 = −0.01,
// g2 = −0.02. BVC 4 (z −1.04), EVC 14; on the curve x = s − 4,
// z = −1.04 − 0.01 x − 0.0005 x² (the (g2 − g1)/(2L) = −0.01/20 term).
//   s 2: −1.02 (tangent) · s 6: −1.04 − 0.02 − 0.002 = −1.062 · s 9: −1.04 − 0.05 − 0.0125
//   = −1.1025 (grade −0.015) · s 12: −1.04 − 0.08 − 0.032 = −1.152 · s 14: −1.19 · s 16: −1.23.
#[test]
fn curved_profile_parabola_hand_values() {
    let d = Design::load(&sample("curved-trench.xml")).unwrap();
    let p = d.profile().expect("profile");
    for (s, z) in [
        (2.0, -1.02),
        (4.0, -1.04),
        (6.0, -1.062),
        (9.0, -1.1025),
        (12.0, -1.152),
        (14.0, -1.19),
        (16.0, -1.23),
    ] {
        close(p.elevation(s), z, MM, &format!("profile at {s}"));
    }
    close(p.grade(9.0), -0.015, 1e-9, "grade at the PVI");
    assert_eq!(p.elevation(18.5), None, "beyond the last PVI");
}

// Cross-sections at 0, 6, 12, 18 (bottoms −1.0, −1.062, −1.152, −1.27 from the profile):
// bottom ±0.4, left side to +1.15 (0.5 run per rise), right to −1.9 (1.0), 1.5 m up.
// Between sections the elevation is linear in station at equal offset.
#[test]
fn curved_cross_sections_hand_values() {
    let d = Design::load(&sample("curved-trench.xml")).unwrap();
    let DesignKind::Corridor(c) = &d.kind else {
        panic!("a corridor")
    };
    assert_eq!(c.sections.as_ref().map(|s| s.sections().len()), Some(4));
    // Station 5, offset −0.2 (bottom): −1.0 + (5/6)(−0.062) = −1.0516667.
    let q = d.query(Point3::new(0.7, 8.0, -1.0));
    close(q.design_elevation, -1.0516667, MM, "bottom at 5");
    // Station 10, offset −0.3 (bottom): −1.062 + (4/6)(−0.09) = −1.122.
    let q = d.query(Point3::new(0.874609454, 12.983756405, -1.122));
    close(q.design_elevation, -1.122, MM, "bottom at 10");
    assert_eq!(q.band, Some(GradeBand::OnGrade));
    // Station 10, offset +0.4: the left bottom edge, −1.122.
    let q = d.query(Point3::new(0.175484272, 13.018741824, 0.0));
    close(q.design_elevation, -1.122, MM, "left bottom edge at 10");
    // Station 15, offset +0.25 (bottom): −1.152 + (3/6)(−0.118) = −1.211.
    let q = d.query(Point3::new(0.750665875, 18.004971684, 0.0));
    close(q.design_elevation, -1.211, MM, "bottom at 15");
    // Station 5 at offset +0.8 (left slope, 0.4 beyond, run 0.5 → +0.8) and −1.0 (right,
    // 0.6 beyond, run 1 → +0.6): on the first line, offset = 0.5 − x.
    let q = d.query(Point3::new(-0.3, 8.0, 0.0));
    close(q.design_elevation, -1.0516667 + 0.8, MM, "left slope at 5");
    close(q.design_cross_slope, 2.0, 1e-6, "left cross slope");
    let q = d.query(Point3::new(1.5, 8.0, 0.0));
    close(q.design_elevation, -1.0516667 + 0.6, MM, "right slope at 5");
    close(q.design_cross_slope, -1.0, 1e-6, "right cross slope");
    // Beyond the sections' offsets (2 m right): no design, outside.
    let q = d.query(Point3::new(2.5, 8.0, 0.0));
    assert!(q.design_elevation.is_none() && !q.inside);
}

// tin-surface.xml: plane z = 0.5 + 0.02 x − 0.01 y on a 5 × 5 grid (x −1.5…2.5 step 1,
// y 2…18 step 4), the node (0.5, 10) raised 0.1. Each cell is split along its (i, j)–(i+1, j+1)
// diagonal.
#[test]
fn tin_sample_hand_values() {
    let d = Design::load(&sample("tin-surface.xml")).unwrap();
    let s = d.surface().expect("surface");
    assert_eq!((s.point_count(), s.face_count()), (25, 32));
    // (0.5, 4): away from the mound, on the plane: 0.5 + 0.01 − 0.04 = 0.47.
    let q = d.query(Point3::new(0.5, 4.0, 0.5));
    close(q.design_elevation, 0.47, MM, "plane");
    assert_eq!(q.station, None);
    close(q.cut_fill, 0.03, MM, "Δ");
    // (1.0, 11.0) in the cell x 0.5–1.5, y 10–14: u = 0.5, v = 0.25 (u ≥ v: the lower
    // triangle (0.5,10) (1.5,10) (1.5,14)), weights 1 − u = 0.5 on the raised node:
    // plane 0.5 + 0.02 − 0.11 = 0.41, + 0.5·0.1 = 0.46.
    close(
        d.query(Point3::new(1.0, 11.0, 0.0)).design_elevation,
        0.46,
        MM,
        "mound",
    );
    assert!(
        !d.query(Point3::new(3.0, 10.0, 0.0)).inside,
        "east of the surface"
    );
    let e = s.extents();
    assert_eq!((e.min_x, e.max_x, e.min_y, e.max_y), (-1.5, 2.5, 2.0, 18.0));
}

#[test]
fn inspect_samples() {
    for name in [
        "straight-trench.json",
        "curved-trench.xml",
        "tin-surface.xml",
    ] {
        let i = inspect(&sample(name)).expect("inspects");
        assert!(i.warnings.is_empty(), "{name}: {:?}", i.warnings);
        println!("{i}");
    }
}

// ---------------------------------------------------------------------------------------
// Real exports (see shared/landxml/SOURCES.md).
// ---------------------------------------------------------------------------------------

#[test]
fn civil3d_imperial_alignment() {
    let path = shared("civil3d2023_imperial_alignment_profile.xml");
    let i = inspect(&path).expect("inspects");
    println!("{i}");
    assert_eq!(i.alignments.len(), 1);
    let a = &i.alignments[0];
    assert_eq!(a.name, "Main Road");
    let length = 2455.497573251083 * FOOT_M;
    close(a.length_m, length, 1e-9, "length attribute in m");
    close(a.computed_length_m, length, MM, "geometry length");
    assert_eq!(a.elements.get("Line"), Some(&5));
    assert_eq!(a.elements.get("Curve"), Some(&3));
    let p = a.profile.as_ref().expect("profile");
    assert_eq!(p.pvi_count, 3);
    assert_eq!(p.vertical_curves.len(), 4);
    for c in &p.vertical_curves {
        assert_eq!(c.kind, "ParaCurve");
        close(c.length_m, 150.0 * FOOT_M, 1e-9, "curve length");
    }
    assert_eq!(p.status, "ok");
    for element in ["ProfSurf", "Feature"] {
        assert!(
            i.warnings.iter().any(|w| w.element == element),
            "{element} warned"
        );
    }
    let d = Design::load(&path).expect("loads");
    close(
        d.profile().and_then(|p| p.elevation(0.0)),
        349.55483486561 * FOOT_M,
        1e-9,
        "z0",
    );
}

#[test]
fn novatron_inframodel_alignment() {
    let path = shared("novatron_3dwin_inframodel_metric_alignment_circcurve_profile.xml");
    let i = inspect(&path).expect("inspects");
    println!("{i}");
    let a = &i.alignments[0];
    close(a.length_m, 1266.246238, 1e-9, "length");
    close(a.computed_length_m, 1266.246238, 0.01, "geometry length");
    assert_eq!(
        (a.elements.get("Line"), a.elements.get("Curve")),
        (Some(&8), Some(&7))
    );
    let p = a.profile.as_ref().unwrap();
    assert_eq!(p.pvi_count, 4);
    assert_eq!(
        p.vertical_curves
            .iter()
            .filter(|c| c.kind == "CircCurve")
            .count(),
        9
    );
    assert_eq!(p.status, "ok");
    let cs = i.coordinate_system.as_ref().expect("coordinate system");
    assert_eq!(
        (cs.name.as_deref(), cs.epsg.as_deref()),
        (Some("GK21"), Some("3875"))
    );
    let d = Design::load(&path).expect("loads");
    let al = d.alignment().unwrap();
    // The first Line's end (E 21530272.408535, N 6782630.601476) is at station 77.312302.
    let (pt, _) = al.point_at(77.312302).unwrap();
    assert!((pt.x - 21530272.408535).abs() < 0.01 && (pt.y - 6782630.601476).abs() < 0.01);
    // The same point 1 m to the right of it projects back to station 77.312, offset −1.
    let so = al
        .station_offset(pt + nalgebra::Vector2::new(0.9, -0.43).normalize())
        .unwrap();
    assert!((so.station - 77.312302).abs() < 0.02, "{so:?}");
    // At the PVI with a CircCurve of R 1500, the parabola's middle ordinate: check it is
    // between the tangents (a sag: R > 0, the curve lies above the PVI).
    let z = d.profile().unwrap().elevation(77.651516).unwrap();
    assert!(z > 16.564087 && z < 16.564087 + 0.5, "{z}");
}

#[test]
fn civil3d_tin_surfaces() {
    let path = shared("civil3d2023_metric_tin_surfaces.xml");
    let i = inspect(&path).expect("inspects");
    println!("{i}");
    let counts: Vec<(String, usize, usize)> = i
        .surfaces
        .iter()
        .map(|s| (s.name.clone(), s.points, s.faces))
        .collect();
    assert_eq!(
        counts,
        [
            ("A".into(), 29, 45),
            ("B".into(), 92, 138),
            ("C".into(), 143, 243)
        ]
    );
    let a = &i.surfaces[0];
    let e = a.extents.expect("extents");
    assert!(
        (e.min_z - 1.85).abs() < 1e-6 && (e.max_z - 2.75).abs() < 1e-6,
        "{e:?}"
    );
    // The design is the first surface; a vertex of A (P id 13) returns its own elevation.
    let d = Design::load(&path).unwrap();
    let z = d
        .query(Point3::new(148_101.695_461_36, 6_399_037.705_265_97, 0.0))
        .design_elevation;
    close(z, 2.75, MM, "vertex 13");
    let b = Design::load_with(
        &path,
        &LoadOptions {
            surface: Some("B".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(b.surface().unwrap().point_count(), 92);
}

#[test]
fn aplitop_spirals_are_reported_not_dropped() {
    let path = shared("aplitop_mdt8_metric_alignment_spiral_profile.xml");
    let i = inspect(&path).expect("inspection succeeds");
    println!("{i}");
    let a = &i.alignments[0];
    assert_eq!(a.elements.get("Spiral"), Some(&7));
    assert!(
        a.status.contains("Spiral: not supported yet") && a.status.contains("Horizontal"),
        "{}",
        a.status
    );
    let spirals: Vec<_> = i
        .warnings
        .iter()
        .filter(|w| w.element == "Spiral")
        .collect();
    assert_eq!(spirals.len(), 7);
    assert!(
        spirals
            .iter()
            .all(|w| w.line > 0 && w.message.contains("Horizontal"))
    );
    assert!(
        i.warnings.iter().any(|w| w.element == "Project"),
        "second Project"
    );
    // Loading it as a design fails by name and line.
    let e = Design::load(&path).unwrap_err();
    assert!(matches!(e, DesignError::Unsupported(_)));
    let msg = e.to_string();
    assert!(
        msg.contains(":24:") && msg.contains("Spiral") && msg.contains("Horizontal"),
        "{msg}"
    );
    println!("aplitop: {msg}");
}

#[test]
fn novapoint_pipe_network_counts() {
    let i = inspect(&shared("novapoint_inframodel_metric_storm_pipenetwork.xml")).unwrap();
    println!("{i}");
    assert_eq!(i.pipe_networks.len(), 1);
    assert_eq!(
        (i.pipe_networks[0].structures, i.pipe_networks[0].pipes),
        (7, 6)
    );
    assert!(i.warnings.iter().any(|w| w.element == "FeatureDictionary"));
    assert!(matches!(
        Design::load(&shared("novapoint_inframodel_metric_storm_pipenetwork.xml")),
        Err(DesignError::NoDesign { .. })
    ));
}

// ---------------------------------------------------------------------------------------
// Malformed input: file and line in the message, nothing loaded.
// ---------------------------------------------------------------------------------------

const HEAD: &str = r#"<?xml version="1.0"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2">
<Units><Metric linearUnit="meter"/></Units>
"#;

fn alignment_xml(line_start: &str, radius: &str) -> String {
    format!(
        r#"{HEAD}<Alignments><Alignment name="A" staStart="0">
<CoordGeom>
<Line><Start>{line_start}</Start><End>10 0</End></Line>
<Curve rot="cw" radius="{radius}"><Start>10 0</Start><Center>10 60</Center><End>15.990004999 0.299750083</End></Curve>
</CoordGeom>
<Profile><ProfAlign><PVI>0 0</PVI><PVI>16 0</PVI></ProfAlign></Profile>
</Alignment></Alignments></LandXML>"#
    )
}

fn load_err(text: &str) -> String {
    let e = Design::from_text("bad.xml", text, &LoadOptions::default()).unwrap_err();
    let i = inspect_text("bad.xml", text);
    assert!(i.is_err(), "inspection refuses it too");
    e.to_string()
}

#[test]
fn schema_violations_name_file_and_line() {
    assert!(
        Design::from_text(
            "ok.xml",
            &alignment_xml("0 0", "60"),
            &LoadOptions::default()
        )
        .is_ok()
    );
    let e = load_err(&alignment_xml("0 0 0 0", "60"));
    assert!(
        e.starts_with("bad.xml:6: <Start>") && e.contains("found 4"),
        "{e}"
    );
    let e = load_err(&alignment_xml("0 0", "50"));
    assert!(
        e.starts_with("bad.xml:7: <Curve>") && e.contains("radius"),
        "{e}"
    );
    let e = load_err(&format!("{}</LandXML>", HEAD.replace("meter", "furlong")));
    assert!(
        e.starts_with("bad.xml:3: <Metric>") && e.contains("furlong"),
        "{e}"
    );
    let tin = format!(
        "{HEAD}<Surfaces><Surface name=\"S\"><Definition surfType=\"TIN\"><Pnts>\n<P id=\"7\">0 0 0</P><P id=\"8\">0 1 0</P><P id=\"9\">1 0 0</P>\n</Pnts><Faces>\n<F>7 8 9</F>\n<F>7 8 10</F>\n</Faces></Definition></Surface></Surfaces></LandXML>"
    );
    let e = load_err(&tin);
    assert!(e.starts_with("bad.xml:8: <F>") && e.contains("10"), "{e}");
    // A crest (+1 % then −1 %) needs a negative radius: −1000 × −0.02 = 20 m = its length.
    let circ = |r: &str| {
        alignment_xml("0 0", "60").replace(
            "<PVI>0 0</PVI><PVI>16 0</PVI>",
            &format!("<PVI>0 0</PVI>\n<CircCurve length=\"2\" radius=\"{r}\">8 0.08</CircCurve>\n<PVI>16 0</PVI>"),
        )
    };
    let ok = Design::from_text("ok.xml", &circ("-100"), &LoadOptions::default()).unwrap();
    // On the curve's middle: 0.08 − (g1 − g2)·L/8 = 0.08 − 0.02·2/8 = 0.075.
    close(
        ok.profile().unwrap().elevation(8.0),
        0.075,
        1e-9,
        "crest middle",
    );
    let e = load_err(&circ("100"));
    assert!(
        e.starts_with("bad.xml:10: <CircCurve>") && e.contains("wrong sign"),
        "{e}"
    );
    let e = load_err(&circ("-300"));
    assert!(e.contains("disagrees with radius"), "{e}");
    println!("refused: {e}");
}

const TRENCH: &str = r#"{
  "kind": "trench", "format_version": 1, "name": "t",
  "alignment": [[0, 0], [0, 10]],
  "profile": [{"station": 0, "elevation": -1}, {"station": 10, "elevation": -1.1}],
  "bottom_width": 0.8,
  "side_slopes": {"left": 0.5, "right": 0.5},
  "tolerance": {"above": 0.03, "below": 0.03}
}"#;

#[test]
fn bad_trench_json_names_the_field() {
    let load = |t: &str| Design::from_text("t.json", t, &LoadOptions::default());
    assert!(load(TRENCH).is_ok());
    let e = load(&TRENCH.replace("[[0, 0], [0, 10]]", "[[0, 0]]"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("t.json: field `alignment`") && e.contains("at least 2"),
        "{e}"
    );
    let e = load(&TRENCH.replace("0.8", "-0.8"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("t.json: field `bottom_width`"), "{e}");
    let e = load(&TRENCH.replace("\"name\"", "\"title\""))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("t.json:2:") && e.contains("title"), "{e}");
    let e = load(&TRENCH.replace("\"bottom_width\": 0.8,", ""))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bottom_width"), "{e}");
    println!("refused: {e}");
}

// Round trip on a real chain of 8 lines and 7 arcs (R 150–500 m): a point built at (s, o)
// from point_at and the left normal projects back to (s, o). Offsets up to ±5 m are far
// below every radius, so the nearest projection is unique.
#[test]
fn novatron_station_offset_round_trip() {
    let path = shared("novatron_3dwin_inframodel_metric_alignment_circcurve_profile.xml");
    let d = Design::load(&path).unwrap();
    let a = d.alignment().unwrap();
    let (mut n, mut worst) = (0, 0.0f64);
    let mut s = a.sta_start;
    while s <= a.sta_end() {
        for o in [-5.0, -1.3, 0.0, 0.7, 5.0] {
            let (p, h) = a.point_at(s).unwrap();
            let q = p + nalgebra::Vector2::new(-h.sin(), h.cos()) * o;
            let so = a.station_offset(q).unwrap();
            worst = worst.max((so.station - s).abs()).max((so.offset - o).abs());
            n += 1;
        }
        s += 3.7;
    }
    assert!(worst < 1e-6, "worst {worst}");
    let t = std::time::Instant::now();
    let mut inside = 0;
    for k in 0..100_000 {
        let (p, h) = a.point_at(a.length() * (k as f64 / 100_000.0)).unwrap();
        let q = p + nalgebra::Vector2::new(-h.sin(), h.cos()) * 0.3;
        let z = d.query(Point3::new(q.x, q.y, 17.0)).design_elevation;
        inside += usize::from(z.is_some());
    }
    let per = t.elapsed().as_secs_f64() / 100_000.0;
    assert_eq!(inside, 100_000);
    println!(
        "novatron: {n} round trips, worst {worst:.2e} m; query {:.2} µs",
        per * 1e6
    );
}

#[test]
fn alignment_by_name_and_json_report() {
    let path = sample("curved-trench.xml");
    let named = LoadOptions {
        alignment: Some("Curved trench".into()),
        ..Default::default()
    };
    assert!(Design::load_with(&path, &named).is_ok());
    let wrong = LoadOptions {
        alignment: Some("Main Road".into()),
        ..Default::default()
    };
    let e = Design::load_with(&path, &wrong).unwrap_err().to_string();
    assert!(
        e.contains("Main Road") && e.contains("Curved trench"),
        "{e}"
    );
    let json = serde_json::to_value(inspect(&path).unwrap()).unwrap();
    assert_eq!(json["alignments"][0]["profile"]["pvi_count"], 2);
    assert_eq!(json["alignments"][0]["cross_sections"]["count"], 4);
}

// Sections written as CrossSectPnt (one "offset elevation" each, LandXML offsets negative
// left) and the `station` spelling of the attribute. A straight alignment north along x = 0.
#[test]
fn cross_sections_as_cross_sect_pnt() {
    let text = format!(
        r#"{HEAD}<Alignments><Alignment name="A"><CoordGeom>
<Line><Start>0 0</Start><End>10 0</End></Line></CoordGeom>
<Profile><ProfAlign><PVI>0 0</PVI><PVI>10 0</PVI></ProfAlign></Profile>
<CrossSects>
<CrossSect station="0"><DesignCrossSectSurf><CrossSectPnt>-2 1</CrossSectPnt><CrossSectPnt>0 0</CrossSectPnt><CrossSectPnt>2 0.5</CrossSectPnt></DesignCrossSectSurf></CrossSect>
<CrossSect sta="10"><DesignCrossSectSurf><CrossSectPnt>-2 2</CrossSectPnt><CrossSectPnt>0 1</CrossSectPnt><CrossSectPnt>2 1.5</CrossSectPnt></DesignCrossSectSurf></CrossSect>
</CrossSects></Alignment></Alignments></LandXML>"#
    );
    let d = Design::from_text("cs.xml", &text, &LoadOptions::default()).unwrap();
    // Station 5; x = −1 is 1 m west = left (+1) = LandXML −1: halfway up the "−2" side:
    // at sta 0: 0.5, at sta 10: 1.5 → 1.0. x = +1 (right, LandXML +1): 0.25 and 1.25 → 0.75.
    close(
        d.query(Point3::new(-1.0, 5.0, 0.0)).design_elevation,
        1.0,
        1e-9,
        "left",
    );
    close(
        d.query(Point3::new(1.0, 5.0, 0.0)).design_elevation,
        0.75,
        1e-9,
        "right",
    );
    let i = inspect_text("cs.xml", &text).unwrap();
    assert!(i.warnings.is_empty(), "{:?}", i.warnings);
}
