//! `digsight predict`, run as the real binary: the built-in studies' numbers against
//! shared/scenes/prototype.md and the paper, the files --out writes, a site's planned layout
//! (config/prototype-b.toml), and the errors a user can make.

mod common;

use common::*;

use std::path::{Path, PathBuf};

fn config() -> PathBuf {
    prototype_b_config()
}

/// Runs a command that must succeed; returns its standard output.
fn ok(args: &[&str]) -> String {
    let out = digsight(args);
    assert!(
        out.status.success(),
        "digsight {args:?} failed:\n{}",
        stderr(&out)
    );
    stdout(&out)
}

/// A CSV whose cells hold no commas (the studies' tables): header and rows.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text
        .lines()
        .map(|l| l.split(',').map(String::from).collect::<Vec<_>>());
    let header = lines.next().expect("a header line");
    let rows: Vec<Vec<String>> = lines.collect();
    for row in &rows {
        assert_eq!(row.len(), header.len(), "{}: {row:?}", path.display());
    }
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name:?} in {header:?}"))
}

fn number(cell: &str) -> f64 {
    cell.parse()
        .unwrap_or_else(|_| panic!("{cell:?} is not a number"))
}

/// The prototype study's σz (cm) per distance for one variant column.
fn sigma_z(dir: &Path, variant: &str) -> Vec<(f64, f64)> {
    let (header, rows) = read_csv(&dir.join("prototype_sigma_z.csv"));
    let d = column(&header, "d (m)");
    let v = column(&header, &format!("{variant} σz (cm)"));
    rows.iter()
        .map(|r| (number(&r[d]), number(&r[v])))
        .collect()
}

/// Checks that a document is well-formed XML as far as its elements go (every start tag closed,
/// in order) with an `<svg>` root, and returns how many `<text>` elements it holds.
fn check_svg(path: &Path) -> usize {
    let doc = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut stack: Vec<String> = Vec::new();
    let mut roots = Vec::new();
    let mut texts = 0;
    let mut rest = doc.as_str();
    while let Some(start) = rest.find('<') {
        let outside = &rest[..start];
        if stack.is_empty() {
            assert!(
                outside.trim().is_empty(),
                "{}: text outside the root: {outside:?}",
                path.display()
            );
        }
        rest = &rest[start..];
        if let Some(after) = rest.strip_prefix("<?") {
            rest = &after[after.find("?>").expect("closed declaration") + 2..];
            continue;
        }
        if let Some(after) = rest.strip_prefix("<!--") {
            rest = &after[after.find("-->").expect("closed comment") + 3..];
            continue;
        }
        // The tag's end: the first '>' outside quotes.
        let mut quote = None;
        let end = rest
            .char_indices()
            .find(|&(_, c)| match quote {
                Some(q) if c == q => {
                    quote = None;
                    false
                }
                Some(_) => false,
                None if c == '"' || c == '\'' => {
                    quote = Some(c);
                    false
                }
                None => c == '>',
            })
            .map(|(i, _)| i)
            .unwrap_or_else(|| panic!("{}: unclosed tag", path.display()));
        let tag = &rest[1..end];
        rest = &rest[end + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack.pop().unwrap_or_else(|| panic!("stray </{name}>"));
            assert_eq!(open, name.trim(), "{}: mismatched tags", path.display());
            continue;
        }
        let name: String = tag
            .chars()
            .take_while(|c| !c.is_whitespace() && *c != '/')
            .collect();
        if stack.is_empty() {
            roots.push(name.clone());
        }
        if name == "text" {
            texts += 1;
        }
        if !tag.ends_with('/') {
            stack.push(name);
        }
    }
    assert!(stack.is_empty(), "{}: unclosed {stack:?}", path.display());
    assert_eq!(
        roots,
        ["svg"],
        "{}: the root must be one <svg>",
        path.display()
    );
    texts
}

#[test]
fn prototype_layout_b_matches_the_scene_and_the_loop_camera_helps() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&[
        "predict",
        "--study",
        "prototype",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(out.contains("Layout B at σ_u = 0.2 px"), "{out}");

    let b = sigma_z(dir.path(), "B");
    assert_eq!(
        b.iter().map(|p| p.0).collect::<Vec<_>>(),
        (2..=20).map(f64::from).collect::<Vec<_>>()
    );
    let at = |curve: &[(f64, f64)], d: f64| curve.iter().find(|p| p.0 == d).unwrap().1;
    // prototype.md: ≈ 0.9 cm at 10 m for layout B at 0.2 px.
    let b10 = at(&b, 10.0);
    assert!((b10 - 0.9).abs() <= 0.2 * 0.9, "layout B at 10 m: {b10} cm");
    // Its 0.2 and 1.8 cm at 5 and 15 m, more loosely.
    assert!((0.15..0.3).contains(&at(&b, 5.0)), "{b:?}");
    assert!((1.5..2.1).contains(&at(&b, 15.0)), "{b:?}");

    // A third cab camera seeing the stick marker closes a loop: strictly better at every d.
    let b_loop = sigma_z(dir.path(), "B+loop");
    for ((d, with), (_, without)) in b_loop.iter().zip(&b) {
        assert!(with < without, "B+loop at {d} m: {with} ≥ {without}");
    }
    let (a, a_loop) = (sigma_z(dir.path(), "A"), sigma_z(dir.path(), "A+loop"));
    for ((d, with), (_, without)) in a_loop.iter().zip(&a) {
        assert!(with <= without, "A+loop at {d} m: {with} > {without}");
    }
    // The paper's layout is several times worse at 10 m than layout B, and the larger, the
    // multi-tag and the second benchmark all improve on it.
    assert!(at(&a, 10.0) > 2.0 * b10, "{a:?}");
    for better in ["A 0.8m", "A 2x2", "A+2nd"] {
        let v = sigma_z(dir.path(), better);
        assert!(at(&v, 15.0) < at(&a, 15.0), "{better}: {v:?}");
    }
}

#[test]
fn prototype_sigma_scales_with_sigma_u() {
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    for (dir, sigma) in [(&d1, "0.2"), (&d2, "0.4")] {
        ok(&[
            "predict",
            "--study",
            "prototype",
            "--sigma-u",
            sigma,
            "--out",
            dir.path().to_str().unwrap(),
        ]);
    }
    let (s1, s2) = (sigma_z(d1.path(), "B"), sigma_z(d2.path(), "B"));
    for ((d, a), (_, b)) in s1.iter().zip(&s2) {
        assert!((b / a - 2.0).abs() < 0.01, "at {d} m: {a} → {b}");
    }
}

#[test]
fn single_camera_study_finds_the_line_of_sight_and_a_quadratic_distance_law() {
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&[
        "predict",
        "--study",
        "single-camera",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let (header, rows) = read_csv(&dir.path().join("single_camera_poses.csv"));
    assert!(rows.len() >= 20, "{} poses", rows.len());
    let angle = column(&header, "angle to line of sight (deg)");
    for row in &rows {
        let a = number(&row[angle]);
        assert!(a < 3.0, "pose {}: {a}° from the line of sight", row[0]);
    }
    // The printed exponents: σ1 ≈ 2 (finding 2), the others ≈ 1.
    let line = out
        .lines()
        .find(|l| l.starts_with("distance exponents"))
        .unwrap_or_else(|| panic!("no exponents in\n{out}"));
    let values: Vec<f64> = line
        .split("σ")
        .skip(1)
        .map(|part| {
            let v = part[1..].trim().trim_end_matches(',');
            number(v)
        })
        .collect();
    assert_eq!(values.len(), 3, "{line}");
    assert!((values[0] - 2.0).abs() < 0.1, "{line}");
    assert!(
        (values[1] - 1.0).abs() < 0.1 && (values[2] - 1.0).abs() < 0.1,
        "{line}"
    );
    // The verdict is printed, and says finding 3 does not hold for a camera at a given distance.
    assert!(
        out.contains("Verdict on the paper's three findings"),
        "{out}"
    );
    assert!(out.contains("1. Largest position uncertainty along the line of sight: AGREES"));
    assert!(out.contains("2. Largest ≈ quadratic in distance: AGREES"));
    assert!(out.contains("3. Largest ≈ linear in focal length: DISAGREES"));

    // At a fixed distance every σ falls as the focal length grows (≈ 1/f).
    let (header, rows) = read_csv(&dir.path().join("single_camera_focal.csv"));
    let s1 = column(&header, "σ1 largest (mm)");
    let first = number(&rows[0][s1]);
    let last = number(&rows[rows.len() - 1][s1]);
    assert!(
        last < first / 5.0,
        "σ1 {first} mm at 400 px, {last} mm at 3000 px"
    );
}

#[test]
fn out_writes_valid_svg_plots_and_csv_tables() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().to_str().unwrap();
    let single = ok(&["predict", "--study", "single-camera", "--out", path]);
    ok(&["predict", "--study", "prototype", "--out", path]);
    for svg in [
        "single_camera_distance.svg",
        "single_camera_focal.svg",
        "prototype_sigma_z.svg",
    ] {
        let texts = check_svg(&dir.path().join(svg));
        // Title, axis names, tick labels and the legend are text.
        assert!(texts >= 10, "{svg}: {texts} <text> elements");
    }
    let expect = [
        ("single_camera_poses.csv", 24, 10),
        ("single_camera_distance.csv", 19, 4),
        ("single_camera_focal.csv", 14, 8),
        ("prototype_sigma_z.csv", 19, 9),
        ("prototype_cab_rotation.csv", 8, 4),
    ];
    for (csv, rows, columns) in expect {
        let (header, body) = read_csv(&dir.path().join(csv));
        assert_eq!((body.len(), header.len()), (rows, columns), "{csv}");
        for row in &body {
            for cell in &row[1..] {
                number(cell);
            }
        }
    }
    let (_, distance) = read_csv(&dir.path().join("single_camera_distance.csv"));
    assert_eq!(distance[0][0], "2");
    assert_eq!(distance[18][0], "20");
    assert!(single.contains("wrote "), "{single}");
}

#[test]
fn a_site_prediction_reports_every_body_and_point() {
    let config = config();
    let dir = tempfile::tempdir().unwrap();
    let out = ok(&[
        "predict",
        "--config",
        config.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let dipper = out
        .lines()
        .find(|l| l.trim_start().starts_with("body dipper"))
        .unwrap_or_else(|| panic!("no dipper row in\n{out}"));
    // body dipper | x y z | σx σy σz | largest | direction (3) | angle
    let cells: Vec<&str> = dipper.split_whitespace().collect();
    let sz = number(cells[7]);
    let largest = number(cells[8]);
    assert!((5.0..15.0).contains(&sz), "dipper σz {sz} mm: {dipper}");
    assert!(largest > sz, "{dipper}");
    // Its largest uncertainty lies near the stick camera's line of sight.
    let angle = dipper
        .split("stick ")
        .nth(1)
        .and_then(|s| s.split('°').next())
        .map(number)
        .unwrap_or_else(|| panic!("no angle to the stick camera: {dipper}"));
    assert!(angle < 10.0, "{dipper}");
    assert!(out.contains("body cab"), "{out}");
    assert!(out.contains("point stick-marker-centre"), "{out}");
    assert!(out.contains("stick sees stick-marker"), "{out}");

    let csv = std::fs::read_to_string(dir.path().join("site_prediction.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 3, "{csv}");
    assert!(rows[1].starts_with("body dipper,"), "{csv}");
}

/// The dipper row's σz (mm) in a site prediction's printout.
fn dipper_sigma_z(out: &str) -> f64 {
    let dipper = out
        .lines()
        .find(|l| l.trim_start().starts_with("body dipper"))
        .unwrap_or_else(|| panic!("no dipper row in\n{out}"));
    number(dipper.split_whitespace().nth(7).expect("a σz cell"))
}

#[test]
fn the_paper_layout_a_site_is_several_times_worse_than_layout_b() {
    let a = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/prototype-a.toml");
    let a = dipper_sigma_z(&ok(&["predict", "--config", a.to_str().unwrap()]));
    let b = dipper_sigma_z(&ok(&["predict", "--config", config().to_str().unwrap()]));
    assert!(a > 2.0 * b, "dipper σz: A {a} mm, B {b} mm");
}

#[test]
fn a_body_out_of_every_view_is_reported_unobserved() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(config()).unwrap().replace(
        "planned = { translation = [0.5, 10.0, 1.0], facing = [0.3, 0.0, 2.5] }",
        "planned = { translation = [0.5, -10.0, 1.0], facing = [0.3, 0.0, 2.5] }",
    );
    let path = dir.path().join("behind.toml");
    std::fs::write(&path, text).unwrap();
    let out = ok(&["predict", "--config", path.to_str().unwrap()]);
    assert!(
        out.contains("body dipper: unobserved at this pose"),
        "{out}"
    );
}

#[test]
fn a_body_without_a_planned_pose_is_named_with_its_file() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(config()).unwrap();
    let line = "planned = { translation = [0.5, 10.0, 1.0], facing = [0.3, 0.0, 2.5] }\n";
    assert!(text.contains(line), "config/prototype-b.toml changed");
    let path = dir.path().join("unplanned.toml");
    std::fs::write(&path, text.replace(line, "")).unwrap();
    let out = digsight(&["predict", "--config", path.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains(path.to_str().unwrap()), "{err}");
    assert!(
        err.contains("\"dipper\"") && err.contains("planned"),
        "{err}"
    );
}

#[test]
fn a_non_positive_sigma_u_is_refused() {
    let cases: [&[&str]; 3] = [
        &["predict", "--study", "prototype", "--sigma-u", "0"],
        &["predict", "--study", "single-camera", "--sigma-u=-0.5"],
        &["predict", "--study", "prototype", "--sigma-u", "NaN"],
    ];
    for args in cases {
        let out = digsight(args);
        assert!(!out.status.success(), "{args:?} was accepted");
        let err = stderr(&out);
        assert!(err.contains("--sigma-u must be a positive number"), "{err}");
        assert!(stdout(&out).is_empty(), "{args:?} printed a table");
    }
    let config = config();
    let out = digsight(&[
        "predict",
        "--config",
        config.to_str().unwrap(),
        "--sigma-u",
        "0",
    ]);
    assert!(!out.status.success());
}

#[test]
fn predict_without_a_subject_says_what_to_give() {
    let out = digsight(&["predict"]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("--config") && err.contains("--study"), "{err}");
}
