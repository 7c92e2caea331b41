//! `digsight design inspect` on the samples, on real exports from design software
//! (../shared/landxml, see its SOURCES.md) and on broken files.

mod common;

use common::*;

use std::path::{Path, PathBuf};

fn sample(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../design_profiles")
        .join(name)
}

fn shared(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/landxml")
        .join(name)
}

fn inspect_json(path: &Path) -> serde_json::Value {
    let run = digsight(&["design", "inspect", path.to_str().unwrap(), "--json"]);
    assert!(run.status.success(), "{}", stderr(&run));
    serde_json::from_str(&stdout(&run)).unwrap()
}

#[test]
fn the_samples_report_their_geometry() {
    let run = digsight(&[
        "design",
        "inspect",
        sample("curved-trench.xml").to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let out = stdout(&run);
    println!("{out}");
    for expected in [
        "Curved trench",
        "length 18.000 m",
        "1 Curve, 2 Line",
        "ParaCurve",
        "cross-sections: 4",
    ] {
        assert!(out.contains(expected), "{expected:?} not in\n{out}");
    }
    let trench = digsight(&[
        "design",
        "inspect",
        sample("straight-trench.json").to_str().unwrap(),
    ]);
    assert!(
        stdout(&trench).contains("length 17.000 m"),
        "{}",
        stdout(&trench)
    );

    let utilities = inspect_json(&sample("utilities.geojson"));
    let list = utilities["utilities"].as_array().unwrap();
    assert_eq!(list.len(), 3);
    assert!(
        list.iter()
            .any(|u| u["kind"] == "gas" && u["diameter_m"] == 0.2)
    );
}

#[test]
fn real_exports_load_with_their_counts_and_unsupported_elements_named() {
    // Civil 3D, imperial: 2455.50 ft.
    let civil = digsight(&[
        "design",
        "inspect",
        shared("civil3d2023_imperial_alignment_profile.xml")
            .to_str()
            .unwrap(),
    ]);
    let out = stdout(&civil);
    assert!(civil.status.success(), "{}", stderr(&civil));
    assert!(
        out.contains("748.4") && out.contains("3 PVI") && out.contains("4 ParaCurve"),
        "{out}"
    );
    assert!(
        out.contains("ProfSurf"),
        "an unused element is named: {out}"
    );

    // Aplitop: 7 spirals, refused by name and line, yet inspected.
    let aplitop = digsight(&[
        "design",
        "inspect",
        shared("aplitop_mdt8_metric_alignment_spiral_profile.xml")
            .to_str()
            .unwrap(),
    ]);
    let out = stdout(&aplitop);
    assert!(aplitop.status.success(), "{}", stderr(&aplitop));
    assert_eq!(out.matches("Spiral: not supported yet").count(), 8, "{out}");
    assert!(out.contains("line 24"));

    // Novapoint storm network: 7 structures and 6 pipes, read as utilities too.
    let pipes = inspect_json(&shared("novapoint_inframodel_metric_storm_pipenetwork.xml"));
    assert_eq!(pipes["utilities"].as_array().unwrap().len(), 6);
    let text = serde_json::to_string(&pipes["design"]).unwrap();
    assert!(text.contains("Hulevesiviemäri"), "{text}");

    // The TIN export: three surfaces.
    let tin = digsight(&[
        "design",
        "inspect",
        shared("civil3d2023_metric_tin_surfaces.xml")
            .to_str()
            .unwrap(),
    ]);
    let out = stdout(&tin);
    assert!(tin.status.success(), "{}", stderr(&tin));
    for counts in ["29", "92", "143", "45", "138", "243"] {
        assert!(out.contains(counts), "{counts} not in\n{out}");
    }
}

#[test]
fn broken_files_name_the_file_and_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.xml");
    std::fs::write(
        &bad,
        "<LandXML>\n<Units><Metric linearUnit=\"meter\"/></Units>\n<Alignments>\n\
         <Alignment name=\"A\" length=\"10\" staStart=\"0\">\n<CoordGeom>\n\
         <Line><Start>0 0 0 0</Start><End>10 0</End></Line>\n</CoordGeom>\n</Alignment>\n\
         </Alignments>\n</LandXML>\n",
    )
    .unwrap();
    let run = digsight(&["design", "inspect", bad.to_str().unwrap()]);
    assert!(!run.status.success());
    let e = stderr(&run);
    assert!(e.contains("bad.xml:6") && e.contains("Start"), "{e}");
    assert!(stdout(&run).is_empty(), "nothing half-reported");

    let units = dir.path().join("units.xml");
    std::fs::write(
        &units,
        "<LandXML><Units><Metric linearUnit=\"furlong\"/></Units></LandXML>",
    )
    .unwrap();
    let run = digsight(&["design", "inspect", units.to_str().unwrap()]);
    assert!(!run.status.success());
    assert!(stderr(&run).contains("furlong"), "{}", stderr(&run));

    let missing = dir.path().join("nothing.xml");
    let run = digsight(&["design", "inspect", missing.to_str().unwrap()]);
    assert!(!run.status.success());
    assert!(stderr(&run).contains("nothing.xml"));
}
