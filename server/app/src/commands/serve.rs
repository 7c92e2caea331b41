//! `digsight serve` (and `digsight` with no arguments): loads the site, starts the live pipeline
//! on its own threads and the HTTP server on a tokio runtime.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use digsight_guidance::design::Design;
use digsight_guidance::utilities::UtilityMap;

use crate::cli::ServeArgs;
use crate::layout::Layout;
use crate::pipeline::{self, Source};
use crate::potentiometer::PotentiometerInput;
use crate::recorder::session::{CONFIG_DIR, INPUTS_FILE, SessionMeta};
use crate::recorder::writer::JsonlReader;
use crate::recorder::{Recorder, RecorderSettings, SessionStore, validate_id};
use crate::server::design::{ActiveDesign, drawing};
use crate::server::{self, AppState};
use crate::sim::SimSource;
use crate::site::SiteConfig;
use crate::visualiser::{Scene, Visualiser, VisualiserSettings};

/// The sample site `cargo run --release` serves, found from the working directory (the
/// checkout) or else beside the sources the binary was built from.
pub fn default_config() -> PathBuf {
    let here = PathBuf::from("config/sim-site.toml");
    if here.exists() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim-site.toml")
}

fn default_web() -> PathBuf {
    let here = PathBuf::from("web");
    if here.is_dir() {
        return here;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../web")
}

pub fn run(args: &ServeArgs) -> anyhow::Result<()> {
    let replay = args
        .source
        .strip_prefix("replay:")
        .map(|session| replayed_session(session, &args.sessions))
        .transpose()?;
    // A replay runs with the configuration it was recorded with, unless told otherwise.
    let config = match (&args.config, &replay) {
        (Some(config), _) => config.clone(),
        (None, Some((dir, meta))) => dir.join(CONFIG_DIR).join(&meta.site_file),
        (None, None) => default_config(),
    };
    let site = SiteConfig::load(&config)?;
    for w in &site.resolved.warnings {
        eprintln!("warning: {w}");
    }
    let cameras: Vec<String> = site.cameras.iter().map(|c| c.name.clone()).collect();
    let rate = args.rate.unwrap_or(site.server.sim_rate_hz);
    if !(rate.is_finite() && rate > 0.0 && rate <= 1000.0) {
        bail!("--rate {rate}: expected frames per second in (0, 1000]");
    }
    let source = match args.source.as_str() {
        "sim" => Source::Sim {
            source: Box::new(
                SimSource::new(&site, site.server.sim_seed, rate)
                    .with_context(|| format!("{}: the simulator", config.display()))?,
            ),
            rate_hz: rate,
        },
        s if s.starts_with("frames:") => Source::folder(
            Path::new(&s["frames:".len()..]),
            &cameras,
            rate,
            args.repeat,
        )?,
        "v4l" => Source::V4l(Box::new(crate::v4l_source::V4lSource::from_site(&site)?)),
        s if s.starts_with("replay:") => {
            let (dir, meta) = replay.clone().expect("parsed above");
            replay_source(dir, &meta, &cameras, &config, args.replay_speed)?
        }
        s => bail!("--source {s:?}: expected sim, frames:DIR, v4l or replay:SESSION"),
    };
    let (design, loaded_design) = active_design(&site)?;
    let utility_map = utilities_of(&site)?;
    let utilities = serde_json::to_value(utility_map.polylines())?;
    let max_fix_age = Duration::from_secs_f64(site.server.max_fix_age_ms / 1e3);
    if !(args.pairing_tolerance.is_finite() && args.pairing_tolerance > 0.0) {
        bail!("--pairing-tolerance must be a positive number of seconds");
    }
    let potentiometer = args
        .potentiometer
        .as_deref()
        .map(|spec| PotentiometerInput::open(spec, args.pairing_tolerance))
        .transpose()?;
    let (recorder, sessions) = if args.no_record {
        (None, None)
    } else {
        let recorder = Recorder::start(
            &args.sessions,
            &site,
            &source.describe(),
            RecorderSettings {
                budget_bytes: args.sessions_budget_bytes,
                ..RecorderSettings::default()
            },
        )
        .with_context(|| format!("--sessions {}: cannot record", args.sessions.display()))?;
        (Some(recorder), Some(SessionStore::new(&args.sessions)))
    };
    let visualiser = start_visualiser(
        &site,
        args.rerun.as_ref().or(site.rerun.connect.as_ref()),
        recorder.as_ref().map(Recorder::dir),
        loaded_design,
        &utility_map,
    )?;
    let (published, running) = pipeline::start(site, source, potentiometer, recorder, visualiser)?;
    let state = AppState {
        published,
        max_fix_age,
        design: Arc::new(std::sync::RwLock::new(design)),
        utilities: Arc::new(utilities),
        started: Instant::now(),
        sessions,
        stream_clients: Arc::default(),
        stream_slots: Arc::new(tokio::sync::Semaphore::new(
            args.max_stream_clients as usize,
        )),
        operator_slots: Arc::new(tokio::sync::Semaphore::new(server::OPERATOR_STREAM_SLOTS)),
        connections: Arc::default(),
    };
    let listening = server::Listening {
        bind: args.bind,
        web: args.web.clone().unwrap_or_else(default_web),
        access: access(args)?,
        tls: args.tls_cert.clone().zip(args.tls_key.clone()),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let served = runtime.block_on(server::serve(state, listening));
    running.stop();
    served
}

/// The tokens, from their files or the environment; and the rule that a server reachable from
/// other machines never serves without a viewer token.
fn access(args: &ServeArgs) -> anyhow::Result<server::Access> {
    let operator = token(
        args.operator_token_file.as_deref(),
        "DIGSIGHT_OPERATOR_TOKEN",
    )?;
    let viewer = token(args.viewer_token_file.as_deref(), "DIGSIGHT_VIEWER_TOKEN")?;
    if let (Some(o), Some(v)) = (&operator, &viewer)
        && o.same_as(v)
    {
        bail!(
            "the operator and viewer tokens are the same: a viewer could then act as the operator"
        );
    }
    if !args.bind.ip().is_loopback() && viewer.is_none() {
        bail!(
            "--bind {}: this address is reachable from other machines, so a viewer token is \
             needed (--viewer-token-file or DIGSIGHT_VIEWER_TOKEN; README, \"Access\")",
            args.bind
        );
    }
    if !args.bind.ip().is_loopback() && args.tls_cert.is_none() {
        eprintln!(
            "warning: --bind {} without --tls-cert: tokens and guidance cross the network unencrypted",
            args.bind
        );
    }
    if operator.is_none() {
        eprintln!(
            "digsight: no operator token: operator actions (design switch, session delete) are refused"
        );
    }
    Ok(server::Access::new(
        operator,
        viewer,
        server::ServerNames::new(&args.server_names),
    ))
}

fn token(file: Option<&Path>, variable: &str) -> anyhow::Result<Option<server::Token>> {
    let token = match (file, std::env::var(variable)) {
        (Some(path), _) => server::Token::from_file(path),
        (None, Ok(text)) => server::Token::new(&text, variable),
        (None, Err(_)) => return Ok(None),
    };
    token.map(Some).map_err(anyhow::Error::msg)
}

/// The Rerun visualiser, if there is anywhere to send it: a viewer, or the session's
/// `recording.rrd`.
fn start_visualiser(
    site: &SiteConfig,
    connect: Option<&String>,
    session: Option<&Path>,
    design: Option<Design>,
    utilities: &UtilityMap,
) -> anyhow::Result<Option<Visualiser>> {
    let rrd = session
        .filter(|_| site.rerun.record)
        .map(|dir| dir.join(crate::recorder::RRD_FILE));
    if connect.is_none() && rrd.is_none() {
        return Ok(None);
    }
    let layout = Layout::build(site)?;
    let stick = site
        .bucket
        .as_ref()
        .and_then(|b| layout.network.find(&b.body).ok());
    let scene = Scene::new(
        &layout.network,
        &layout.cameras,
        stick,
        design,
        utilities.polylines(),
    );
    let settings = VisualiserSettings {
        connect: connect.cloned(),
        rrd,
        image_every_n_frames: site.rerun.image_every_n_frames,
    };
    let visualiser = Visualiser::start(scene, &settings)
        .with_context(|| format!("{}: [rerun]", site.path.display()))?;
    eprintln!("digsight: Rerun recording to {}", visualiser.sinks());
    Ok(Some(visualiser))
}

/// A session to replay: a folder, or the id of one under `--sessions`.
fn replayed_session(session: &str, sessions: &Path) -> anyhow::Result<(PathBuf, SessionMeta)> {
    let dir = if Path::new(session).is_dir() {
        PathBuf::from(session)
    } else {
        validate_id(session).with_context(|| {
            format!("--source replay:{session}: neither a session folder nor a session id")
        })?;
        sessions.join(session)
    };
    let meta = SessionMeta::read(&dir)
        .with_context(|| format!("--source replay:{session}: {}", dir.display()))?;
    Ok((dir, meta))
}

fn replay_source(
    dir: PathBuf,
    meta: &SessionMeta,
    cameras: &[String],
    config: &Path,
    speed: f64,
) -> anyhow::Result<Source> {
    if meta.cameras != cameras {
        bail!(
            "--source replay:{}: the session's cameras {:?} are not {}'s {:?}",
            dir.display(),
            meta.cameras,
            config.display(),
            cameras
        );
    }
    if !(speed.is_finite() && speed > 0.0 && speed <= 100.0) {
        bail!("--replay-speed must be in (0, 100]");
    }
    let inputs = JsonlReader::open(&dir.join(INPUTS_FILE))?;
    Ok(Source::Replay {
        session: dir,
        inputs: Box::new(inputs),
        cameras: cameras.to_vec(),
        speed,
    })
}

fn relative(site: &SiteConfig, file: &Path) -> PathBuf {
    site.path
        .parent()
        .map_or_else(|| file.to_owned(), |dir| dir.join(file))
}

/// The site's design as the views draw it, the folder `/api/designs` lists, and the design.
fn active_design(site: &SiteConfig) -> anyhow::Result<(ActiveDesign, Option<Design>)> {
    let Some(path) = site.guidance.as_ref().and_then(|g| g.design.as_ref()) else {
        let none = ActiveDesign {
            folder: None,
            file: None,
            drawing: serde_json::Value::Null,
        };
        return Ok((none, None));
    };
    let path = relative(site, path);
    let design = Design::load(&path)?;
    let active = ActiveDesign {
        folder: path.parent().map(Path::to_path_buf),
        file: path.file_name().and_then(|n| n.to_str()).map(str::to_owned),
        drawing: drawing(&design),
    };
    Ok((active, Some(design)))
}

fn utilities_of(site: &SiteConfig) -> anyhow::Result<UtilityMap> {
    let mut map = UtilityMap::default();
    for u in site.guidance.iter().flat_map(|g| &g.utilities) {
        map.merge(UtilityMap::load(relative(site, u))?);
    }
    Ok(map)
}
