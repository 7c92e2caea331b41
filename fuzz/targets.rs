// The fuzz targets: one function per kind of file digsight reads, each taking a file's bytes.
// Shared by the short run in the test command (tests/fuzz_inputs.rs) and the cargo-fuzz project
// (fuzz/fuzz_targets/*.rs); see fuzz/README.md.
//
// A target returns normally for any input: true for a file the product accepts, false for one
// it refuses with a clear error. It panics on what the product must never do with bad input:
// panic itself, or refuse the file with an error that is empty or does not name the file. Hangs
// are caught by the callers (a time limit per input).
//
// Each target goes as far as the product goes with a file it accepted (a site file is resolved
// and its network laid out, a design is queried, a stick calibration is turned into the bucket
// model, a session's inputs are replayed through an estimator), so that bad numbers that parse
// cannot crash what comes after either.
//
// The crate root that includes this file declares the app's modules (`crate::site`, …).

use std::cell::RefCell;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use digsight_guidance::design::{Design, LoadOptions, inspect_text};
use digsight_guidance::fix::Fix;
use digsight_guidance::utilities::pipe_network::parse_pipe_network_file;
use digsight_guidance::utilities::{BucketGeometry, BucketPoint, UtilityMap};
use digsight_vision::image_io::decode_gray;
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion};

use crate::board_layout::BoardLayout;
use crate::calibration_files::{ClusterFile, StickFile, parse_intrinsics};
use crate::estimation::Estimator;
use crate::frames::parse_sensors;
use crate::guidance_pipeline::{Guidance, bucket_model_of};
use crate::layout::Layout;
use crate::potentiometer::parse_line;
use crate::recorder::records::{EventRecord, FrameRecord};
use crate::recorder::session::SessionMeta;
use crate::recorder::writer::JsonlReader;
use crate::site::SiteConfig;
use crate::survey::Survey;

/// One fuzz target.
pub struct Target {
    pub name: &'static str,
    /// What it reads, for the README and failure messages.
    pub reads: &'static str,
    /// Runs one input; true when the file was accepted (got past its parser).
    pub run: fn(&[u8]) -> bool,
    /// The token dictionary of its format: `fuzz/dict/<dict>.dict` (libFuzzer's format).
    pub dict: &'static str,
    /// Whether the LandXML samples in `../shared/landxml/` seed it too (read in place, never
    /// copied into the repository).
    pub shared_landxml: bool,
}

pub const TARGETS: &[Target] = &[
    Target {
        name: "site",
        reads: "site configuration (TOML), resolved with its calibration files, laid out as the \
                network, its guidance loaded",
        run: site,
        dict: "toml",
        shared_landxml: false,
    },
    Target {
        name: "board_layout",
        reads: "calibration board layout (TOML)",
        run: board_layout,
        dict: "toml",
        shared_landxml: false,
    },
    Target {
        name: "survey",
        reads: "total-station survey for the stick calibration (TOML)",
        run: survey,
        dict: "toml",
        shared_landxml: false,
    },
    Target {
        name: "intrinsics",
        reads: "intrinsics file: digsight JSON, Kalibr camchain, OpenCV or ROS YAML",
        run: intrinsics,
        dict: "json",
        shared_landxml: false,
    },
    Target {
        name: "cluster",
        reads: "cluster calibration file (JSON)",
        run: cluster,
        dict: "json",
        shared_landxml: false,
    },
    Target {
        name: "stick",
        reads: "stick calibration file (JSON), turned into the bucket model and evaluated",
        run: stick,
        dict: "json",
        shared_landxml: false,
    },
    Target {
        name: "design",
        reads: "design file: LandXML alignment/profile/cross-sections/TIN or JSON trench, \
                loaded, inspected and queried",
        run: design,
        dict: "xml",
        shared_landxml: true,
    },
    Target {
        name: "utilities",
        reads: "utility map: LandXML pipe networks or GeoJSON, with clearances computed",
        run: utilities,
        dict: "xml",
        shared_landxml: true,
    },
    Target {
        name: "session_meta",
        reads: "a recorded session's session.json",
        run: session_meta,
        dict: "json",
        shared_landxml: false,
    },
    Target {
        name: "session_logs",
        reads: "a session's JSON-lines logs (inputs.jsonl, fixes.jsonl, events.jsonl) through \
                the tolerant reader",
        run: session_logs,
        dict: "json",
        shared_landxml: false,
    },
    Target {
        name: "replay",
        reads: "a session's inputs.jsonl replayed through the estimator of config/sim-site.toml",
        run: replay,
        dict: "json",
        shared_landxml: false,
    },
    Target {
        name: "sensors",
        reads: "a frame folder's sensors.jsonl",
        run: sensors,
        dict: "json",
        shared_landxml: false,
    },
    Target {
        name: "image",
        reads: "a frame folder's camera image (PNG, JPEG, PGM/PPM), decoded to grey",
        run: image,
        dict: "image",
        shared_landxml: false,
    },
    Target {
        name: "potentiometer",
        reads: "potentiometer lines (UDP datagrams or a serial device)",
        run: potentiometer,
        dict: "lines",
        shared_landxml: false,
    },
];

/// The repository's root (the crate root defines `REPO_ROOT`).
pub fn repo() -> PathBuf {
    PathBuf::from(crate::REPO_ROOT)
}

/// The target of this name.
pub fn target(name: &str) -> &'static Target {
    TARGETS
        .iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("no fuzz target {name:?}"))
}

/// A refusal must say something and name the file it refuses.
#[track_caller]
fn assert_clear(message: &str, file: &str) {
    assert!(!message.trim().is_empty(), "an empty error message");
    assert!(
        message.contains(file),
        "the error does not name the file {file}: {message}"
    );
}

/// An anyhow error with its chain, as the binary prints it.
#[track_caller]
fn assert_clear_anyhow(e: &anyhow::Error, file: &str) {
    assert_clear(&format!("{e:#}"), file);
}

/// A library error with its sources.
#[track_caller]
fn assert_clear_error(e: &dyn std::error::Error, file: &str) {
    let mut message = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        message.push_str(": ");
        message.push_str(&s.to_string());
        source = s.source();
    }
    assert_clear(&message, file);
}

/// The text of a file the product reads with `read_to_string`: a file that is not UTF-8 is
/// refused there, by the standard library, with the file's name.
fn utf8(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

/// A site file, as if it were `config/fuzz-site.toml`: the calibration files it names are
/// read relative to `config/`, where the sample site files' calibration files are.
pub fn site(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    let path = repo().join("config").join("fuzz-site.toml");
    let file = "fuzz-site.toml";
    let site = match SiteConfig::parse(&path, text) {
        Ok(site) => site,
        Err(e) => return refused(&e, file),
    };
    // What `Estimator::new` does with it, but the AprilTag detectors.
    let layout = match Layout::build(&site) {
        Ok(layout) => layout,
        Err(e) => return refused(&e, file),
    };
    let pin_body = site
        .bucket
        .as_ref()
        .and_then(|b| layout.network.find(&b.body).ok());
    match Guidance::new(&site, pin_body) {
        Ok(_) => true,
        Err(e) => refused(&e, file),
    }
}

/// Checks an anyhow refusal (see [`assert_clear_anyhow`]); false: not accepted.
#[track_caller]
fn refused(e: &anyhow::Error, file: &str) -> bool {
    assert_clear_anyhow(e, file);
    false
}

pub fn board_layout(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    match BoardLayout::parse(Path::new("fuzz/board.toml"), text) {
        Ok(layout) => {
            let (w, h) = layout.paper_size();
            assert!(w.is_finite() && h.is_finite(), "paper size {w} × {h}");
            let _ = (layout.cell(), layout.last_id());
            true
        }
        Err(e) => refused(&e, "fuzz/board.toml"),
    }
}

pub fn survey(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    match Survey::parse(Path::new("fuzz/survey.toml"), text) {
        Ok(_) => true,
        Err(e) => refused(&e, "fuzz/survey.toml"),
    }
}

pub fn intrinsics(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    let path = Path::new("fuzz/intrinsics.yaml");
    let mut accepted = false;
    for camera in [None, Some("cam1"), Some("bench")] {
        match parse_intrinsics(path, text, camera) {
            Ok(file) => {
                file.model
                    .validate()
                    .expect("a loaded intrinsics file has a valid model");
                let _ = file.covariance_warning();
                accepted = true;
            }
            Err(e) => assert_clear_anyhow(&e, "fuzz/intrinsics.yaml"),
        }
    }
    accepted
}

pub fn cluster(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    match ClusterFile::parse(Path::new("fuzz/cluster.json"), text) {
        Ok(_) => true,
        Err(e) => refused(&e, "fuzz/cluster.json"),
    }
}

pub fn stick(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    let path = Path::new("fuzz/stick.json");
    let stick = match StickFile::parse(path, text) {
        Ok(stick) => stick,
        Err(e) => return refused(&e, "fuzz/stick.json"),
    };
    // What the guidance makes of it, evaluated across and beyond the calibrated readings.
    let model = match bucket_model_of(path, &stick, 0.02) {
        Ok(model) => model,
        Err(e) => return refused(&e, "fuzz/stick.json"),
    };
    let (lo, hi) = model.angle.reading_range();
    let pin = Isometry3::from_parts(
        Translation3::new(0.5, 8.0, 1.0),
        UnitQuaternion::from_euler_angles(0.1, -0.7, 1.5),
    );
    let covariance = Matrix6::from_diagonal_element(1e-6);
    for reading in [
        lo,
        hi,
        0.5 * (lo + hi),
        lo - 1.0,
        hi + 1.0,
        0.0,
        1e300,
        -1e300,
    ] {
        let _ = model.kinematics(&pin, &covariance, reading, 0.001);
    }
    true
}

/// The bucket the design and utility targets are queried with: around the sample designs.
fn bucket_at(p: Point3<f64>) -> BucketGeometry {
    let covariance = Matrix3::from_diagonal_element(1e-4);
    BucketGeometry::teeth([
        BucketPoint::new(p + nalgebra::Vector3::new(-0.3, 0.0, 0.0), covariance),
        BucketPoint::new(p, covariance),
        BucketPoint::new(p + nalgebra::Vector3::new(0.3, 0.0, 0.0), covariance),
    ])
}

pub fn design(data: &[u8]) -> bool {
    let file = "fuzz/design.xml";
    let design = match Design::from_bytes(file, data, &LoadOptions::default()) {
        Ok(design) => design,
        Err(e) => {
            assert_clear_error(&e, file);
            return false;
        }
    };
    // What `digsight design inspect` and the views and the guidance do with it.
    let text = String::from_utf8_lossy(data);
    if let Err(e) = inspect_text(file, &text) {
        assert_clear_error(&e, file);
    }
    let centreline = design.centreline();
    let _ = (
        design.profile_samples(),
        design.edges(),
        design.station_range(),
    );
    let mut points = vec![Point3::new(0.5, 10.0, -1.0), Point3::origin()];
    points.extend(
        centreline
            .iter()
            .step_by(centreline.len() / 4 + 1)
            .map(|c| Point3::new(c.x + 0.2, c.y - 0.1, c.z.unwrap_or(0.0) + 0.05)),
    );
    if let Some(surface) = design.surface() {
        let e = surface.extents();
        points.push(Point3::new(
            0.5 * (e.min_x + e.max_x),
            0.5 * (e.min_y + e.max_y),
            e.max_z,
        ));
    }
    for p in points {
        let _ = design.query(p);
        let _ = design.band(p.z);
    }
    true
}

pub fn utilities(data: &[u8]) -> bool {
    let mut accepted = false;
    // Both extensions: the content decides, the extension only when it cannot.
    for file in ["fuzz/utilities.xml", "fuzz/utilities.geojson"] {
        match UtilityMap::parse(file, data) {
            Ok(map) => {
                for p in [Point3::new(0.5, 10.0, -1.0), Point3::new(10.0, 0.0, -1.5)] {
                    let _ = map.clearances(&bucket_at(p), 3.0);
                    let _ = map.nearest(&bucket_at(p), 3.0, 3);
                }
                let _ = map.polylines();
                accepted = true;
            }
            Err(e) => assert_clear_error(&e, file),
        }
    }
    // What `digsight design inspect` shows of a pipe-network file.
    let text = String::from_utf8_lossy(data);
    if text.trim_start().starts_with('<')
        && let Err(e) = parse_pipe_network_file("fuzz/pipes.xml", &text)
    {
        assert_clear_error(&e, "fuzz/pipes.xml");
    }
    accepted
}

pub fn session_meta(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    match SessionMeta::parse(Path::new("fuzz-session/session.json"), text) {
        Ok(_) => true,
        Err(e) => refused(&e, "fuzz-session/session.json"),
    }
}

/// A JSON-lines file through the tolerant reader: it never fails, every line is a record, a
/// skipped line or the torn last line, and what it reports names the file and the line.
fn jsonl<T: serde::de::DeserializeOwned>(data: &[u8], name: &str) -> Vec<T> {
    let path = Path::new("fuzz-session").join(name);
    let (records, issues) = JsonlReader::<T, _>::from_reader(Cursor::new(data)).read_all();
    let lines = data.split(|&b| b == b'\n').count();
    assert!(
        records.len() + issues.skipped.len() + usize::from(issues.torn.is_some()) <= lines,
        "more records and issues than lines"
    );
    for line in issues.describe(&path) {
        assert_clear(&line, name);
    }
    records
}

/// Accepted: some line is a record.
pub fn session_logs(data: &[u8]) -> bool {
    let inputs = jsonl::<FrameRecord>(data, "inputs.jsonl");
    for record in &inputs {
        let _ = record.detections();
    }
    let fixes = jsonl::<Fix>(data, "fixes.jsonl");
    let events = jsonl::<EventRecord>(data, "events.jsonl");
    let values = jsonl::<serde_json::Value>(data, "fixes.jsonl");
    !(inputs.is_empty() && fixes.is_empty() && events.is_empty() && values.is_empty())
}

/// The site the replay target's estimator is built from, read once.
fn replay_site() -> &'static SiteConfig {
    static SITE: OnceLock<SiteConfig> = OnceLock::new();
    SITE.get_or_init(|| {
        SiteConfig::load(&repo().join("config").join("sim-site.toml"))
            .expect("config/sim-site.toml loads")
    })
}

/// A session's inputs replayed as `digsight session replay` and `--source session` do. The
/// estimator (its AprilTag detectors take a while to build) is built once per thread and kept,
/// as in one long replay: its guidance keeps state from frame to frame, so a failure may need
/// the inputs before it. Accepted: some frame was estimated.
pub fn replay(data: &[u8]) -> bool {
    thread_local! {
        static ESTIMATOR: RefCell<Option<Estimator>> = const { RefCell::new(None) };
    }
    let records = jsonl::<FrameRecord>(data, "inputs.jsonl");
    ESTIMATOR.with_borrow_mut(|estimator| {
        let estimator = estimator.get_or_insert_with(|| {
            Estimator::new(replay_site().clone()).expect("the sim site's estimator")
        });
        let mut accepted = false;
        for record in records {
            match estimator.estimate_detections(
                record.frame,
                &record.detections(),
                record.reading,
                record.time,
            ) {
                Ok(_) => accepted = true,
                Err(e) => assert!(!format!("{e:#}").trim().is_empty(), "an empty error"),
            }
        }
        accepted
    })
}

pub fn sensors(data: &[u8]) -> bool {
    let Some(text) = utf8(data) else {
        return false;
    };
    match parse_sensors(Path::new("fuzz-frames/sensors.jsonl"), text) {
        Ok(_) => true,
        Err(e) => {
            let message = format!("{e:#}");
            assert_clear(&message, "fuzz-frames/sensors.jsonl");
            assert!(message.contains(" line "), "no line number: {message}");
            false
        }
    }
}

pub fn image(data: &[u8]) -> bool {
    let file = "fuzz/000001.png";
    match decode_gray(Path::new(file), data) {
        Ok(image) => {
            let (w, h) = image.dimensions();
            assert_eq!(image.as_raw().len() as u64, u64::from(w) * u64::from(h));
            true
        }
        Err(e) => {
            assert_clear_error(&e, file);
            false
        }
    }
}

/// Accepted: some line is a reading.
pub fn potentiometer(data: &[u8]) -> bool {
    // As the UDP and serial inputs take their bytes.
    let text = String::from_utf8_lossy(data);
    let mut accepted = false;
    for line in text.lines() {
        match parse_line(line, 1.8e9) {
            Ok(Some((time, reading))) => {
                assert!(
                    time.is_finite() && reading.is_finite(),
                    "{line:?} gave ({time}, {reading})"
                );
                accepted = true;
            }
            Ok(None) => {}
            Err(e) => assert!(!e.trim().is_empty(), "an empty error for {line:?}"),
        }
    }
    accepted
}
