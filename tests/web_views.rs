//! The web views in a real browser: Debian's headless Chromium, driven by Playwright's core
//! library from Node (`tests/web/*.mjs`, installed by `.ci/install-deps`), against the real
//! binary serving a frame folder of the simulated excavator at 10 Hz with the site's 250 ms stale
//! limit and a gas main placed near the bucket's path. Each script prints its checks and exits
//! non-zero if any failed (console errors and page errors included); screenshots go to
//! `target/web-screenshots/`.

mod common;

use common::server::*;
use common::*;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

/// Frames of the frame folder: 4 s at 10 Hz (the dig cycle's reach and the start of the lower).
const FRAMES: u64 = 40;

/// One browser test at a time: the machine has two cores, and the timings mean something only
/// when the estimator is not starved.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

struct Rendered {
    frames: PathBuf,
    /// The same frames played twice over (numbered on, hard links): 8 s of stream, time enough
    /// for a browser to start before the folder ends, without rendering twice.
    twice: PathBuf,
    /// The gas main's height and northing (it runs east–west).
    pipe: (f64, f64),
}

/// The frame folder (rendered once per run) and where the gas main goes.
fn rendered() -> &'static Rendered {
    static RENDERED: OnceLock<Rendered> = OnceLock::new();
    RENDERED.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("web-views");
        let frames = dir.join("frames");
        let _ = std::fs::remove_dir_all(&frames);
        std::fs::create_dir_all(&dir).unwrap();
        let started = Instant::now();
        render_sim(&repo("config/sim-site.toml"), FRAMES, "10", &frames);
        println!(
            "rendered {FRAMES} frames in {:.1} s",
            started.elapsed().as_secs_f64()
        );
        let truth: Vec<[[f64; 3]; 3]> = std::fs::read_to_string(frames.join("truth.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                serde_json::from_value(v["teeth"].clone()).unwrap()
            })
            .collect();
        let pipe = place_pipe(&truth);
        let twice = dir.join("frames-twice");
        let _ = std::fs::remove_dir_all(&twice);
        let mut sensors = String::new();
        for round in 0..2 {
            for n in 0..FRAMES {
                let to = n + round * FRAMES;
                for camera in ["bench", "stick"] {
                    std::fs::create_dir_all(twice.join(camera)).unwrap();
                    std::fs::hard_link(
                        frames.join(camera).join(format!("{n:06}.pgm")),
                        twice.join(camera).join(format!("{to:06}.pgm")),
                    )
                    .unwrap();
                }
            }
            for line in std::fs::read_to_string(frames.join("sensors.jsonl"))
                .unwrap()
                .lines()
            {
                let mut v: serde_json::Value = serde_json::from_str(line).unwrap();
                v["frame"] = (v["frame"].as_u64().unwrap() + round * FRAMES).into();
                sensors.push_str(&format!("{v}\n"));
            }
        }
        std::fs::write(twice.join("sensors.jsonl"), sensors).unwrap();
        Rendered {
            frames,
            twice,
            pipe,
        }
    })
}

/// An east–west gas main (0.2 m, 0.3 m required clearance: caution below 1.3 m, stop below
/// 0.3 m) at the bucket's last northing, high enough that the first frames are clear and the
/// bucket comes within the caution band, never the stop level. From the simulator's truth.
fn place_pipe(truth: &[[[f64; 3]; 3]]) -> (f64, f64) {
    let last = truth.last().unwrap()[1];
    let distance = |teeth: &[[f64; 3]; 3], z: f64, y: f64| {
        teeth
            .iter()
            .map(|p| (p[1] - y).hypot(p[2] - z))
            .fold(f64::INFINITY, f64::min)
    };
    for step in 0..30 {
        let (z, y) = (last[2] + 0.6 + 0.05 * step as f64, last[1]);
        let nearest = truth
            .iter()
            .map(|t| distance(t, z, y))
            .fold(f64::INFINITY, f64::min);
        let first = distance(&truth[0], z, y);
        // surface distance = axis distance − 0.1 m; clearance a few cm less (the 3σ buffer)
        if (0.65..1.1).contains(&nearest) && first > 1.75 {
            println!(
                "gas main at y {y:.2} m, z {z:.2} m: the teeth come within {nearest:.2} m of its \
                 axis, {first:.2} m at the first frame"
            );
            return (z, y);
        }
    }
    panic!("no place for the test's gas main along this path: {truth:?}");
}

/// A copy of config/sim-site.toml with absolute paths, the 250 ms stale limit and only the
/// test's gas main as utilities.
fn site(dir: &Path) -> PathBuf {
    let (z, y) = rendered().pipe;
    let utilities = dir.join("utilities.geojson");
    std::fs::write(
        &utilities,
        format!(
            r#"{{"type": "FeatureCollection", "features": [{{"type": "Feature",
  "properties": {{"name": "Test gas main", "type": "gas", "diameter_m": 0.2, "required_clearance_m": 0.3}},
  "geometry": {{"type": "LineString", "coordinates": [[-6.0, {y}, {z}], [8.0, {y}, {z}]]}}}}]}}"#
        ),
    )
    .unwrap();
    // The utilities line first: sim_site_copy makes the design_profiles paths absolute.
    let site = sim_site_copy(dir, |text| {
        text.replace(
            &format!(
                "utilities = [\"{}/utilities.geojson\"]",
                repo("design_profiles").display()
            ),
            &format!("utilities = [{utilities:?}]"),
        )
    });
    let text = std::fs::read_to_string(&site).unwrap();
    assert!(text.contains("max_fix_age_ms = 250") && text.contains(&format!("{utilities:?}")));
    site
}

/// The server on the frame folder at 10 Hz: looped, or the doubled folder played once.
fn serve(dir: &Path, looped: bool) -> Server {
    serve_with(dir, looped, &[])
}

/// [`serve`] with more arguments (tokens, say).
fn serve_with(dir: &Path, looped: bool, more: &[String]) -> Server {
    let site = site(dir);
    let r = rendered();
    let folder = if looped { &r.frames } else { &r.twice };
    let source = format!("frames:{}", folder.display());
    let mut args: Vec<&str> = vec![
        "--config",
        site.to_str().unwrap(),
        "--source",
        &source,
        "--rate",
        "10",
    ];
    if looped {
        args.push("--loop");
    }
    args.extend(more.iter().map(String::as_str));
    start(&args)
}

fn screenshots() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("the target folder")
        .join("web-screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `node tests/web/SCRIPT BASE SHOTS`, prints what it said, and fails unless it passed.
fn browser_test(script: &str, server: &Server) {
    browser_test_with(script, server, &[]);
}

/// [`browser_test`] with environment variables for the script.
fn browser_test_with(script: &str, server: &Server, env: &[(&str, &str)]) {
    assert!(
        repo("tests/web/node_modules/playwright-core").is_dir(),
        "tests/web/node_modules is missing: run .ci/install-deps (npm ci in tests/web)"
    );
    assert!(
        Path::new("/usr/bin/chromium").exists(),
        "/usr/bin/chromium is missing: run .ci/install-deps"
    );
    let started = Instant::now();
    let out = Command::new("node")
        .arg(repo(&format!("tests/web/{script}")))
        .arg(format!("http://{}", server.addr))
        .arg(screenshots())
        .envs(env.iter().copied())
        .output()
        .expect("node runs");
    println!(
        "--- {script} ({:.1} s) ---\n{}{}",
        started.elapsed().as_secs_f64(),
        stdout(&out),
        stderr(&out)
    );
    assert!(out.status.success(), "{script} failed");
}

#[test]
fn the_operator_view_shows_the_fix_sounds_the_alarm_and_never_a_stale_number() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let server = serve(dir.path(), true);
    browser_test("operator.mjs", &server);
}

#[test]
fn the_supervisor_view_draws_the_alignment_and_the_machine() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let server = serve(dir.path(), true);
    browser_test("supervisor.mjs", &server);
}

#[test]
fn when_fixes_stop_no_guidance_follows_and_the_review_scrubs_the_recording() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let server = serve(dir.path(), false);
    browser_test("stale.mjs", &server);
    // The folder has played out: the session holds its Fixes, now reviewed.
    browser_test("review.mjs", &server);
}

#[test]
fn a_browser_logs_in_with_the_viewer_token_and_its_stream_runs_on_the_cookie() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let server = serve_with(dir.path(), true, &token_args(dir.path()));
    browser_test_with(
        "login.mjs",
        &server,
        &[("DIGSIGHT_TEST_VIEWER_TOKEN", VIEWER_TOKEN)],
    );
}

#[test]
fn a_foreign_page_cannot_rebind_to_the_server_nor_open_its_stream() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let server = serve(dir.path(), true);
    browser_test("foreign.mjs", &server);
}

#[test]
fn the_operators_tablet_gets_guidance_while_viewers_hold_every_place() {
    use futures_util::StreamExt;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut more = token_args(dir.path());
    more.extend(["--max-stream-clients".into(), "2".into()]);
    let server = serve_with(dir.path(), true, &more);
    let addr = server.addr;
    let viewer = |path: &str| {
        let mut request = format!("ws://{addr}{path}").into_client_request().unwrap();
        let bearer = format!("Bearer {VIEWER_TOKEN}").parse().unwrap();
        request.headers_mut().insert("Authorization", bearer);
        tokio_tungstenite::connect_async(request)
    };
    // Two viewers that read everything take both places, and hold them for the whole test.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let _viewers: Vec<_> = (0..2)
        .map(|_| {
            let (mut ws, _) = runtime.block_on(viewer("/api/stream")).expect("a place");
            runtime.spawn(async move { while let Some(Ok(_)) = ws.next().await {} })
        })
        .collect();
    match runtime.block_on(viewer("/api/stream")) {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status().as_u16(), 503, "a third viewer is refused")
        }
        other => panic!("a third viewer: {:?}", other.map(|_| ())),
    }
    browser_test_with(
        "lockout.mjs",
        &server,
        &[("DIGSIGHT_TEST_OPERATOR_TOKEN", OPERATOR_TOKEN)],
    );
}
