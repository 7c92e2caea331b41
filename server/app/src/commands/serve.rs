//! `digsight serve` (and `digsight` with no arguments): loads the site, starts the live pipeline
//! on its own threads and the HTTP server on a tokio runtime.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use digsight_guidance::design::Design;
use digsight_guidance::utilities::UtilityMap;

use crate::cli::ServeArgs;
use crate::pipeline::{self, Source};
use crate::potentiometer::PotentiometerInput;
use crate::recorder::{Recorder, RecorderSettings, SessionStore};
use crate::server::design::{ActiveDesign, drawing};
use crate::server::{self, AppState};
use crate::sim::SimSource;
use crate::site::SiteConfig;

/// The sample site `cargo run --release` serves, found from the working directory (the
/// checkout) or else beside the sources the binary was built from.
fn default_config() -> PathBuf {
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
    let config = args.config.clone().unwrap_or_else(default_config);
    let site = SiteConfig::load(&config)?;
    for w in &site.resolved.warnings {
        eprintln!("warning: {w}");
    }
    let cameras: Vec<String> = site.cameras.iter().map(|c| c.name.clone()).collect();
    let rate = site.server.sim_rate_hz;
    let source = match args.source.as_str() {
        "sim" => Source::Sim {
            source: Box::new(
                SimSource::new(&site, site.server.sim_seed, rate)
                    .with_context(|| format!("{}: the simulator", config.display()))?,
            ),
            rate_hz: rate,
        },
        s if s.starts_with("frames:") => {
            Source::folder(Path::new(&s["frames:".len()..]), &cameras, rate)?
        }
        s if s == "v4l" || s.starts_with("replay:") => {
            bail!("--source {s}: not built yet (issue 6); available: sim, frames:DIR")
        }
        s => bail!("--source {s:?}: expected sim or frames:DIR"),
    };
    let design = active_design(&site)?;
    let utilities = drawing_of_utilities(&site)?;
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
            RecorderSettings::default(),
        )
        .with_context(|| format!("--sessions {}: cannot record", args.sessions.display()))?;
        (Some(recorder), Some(SessionStore::new(&args.sessions)))
    };
    let published = pipeline::start(site, source, potentiometer, recorder)?;
    let state = AppState {
        published,
        max_fix_age,
        design: Arc::new(std::sync::RwLock::new(design)),
        utilities: Arc::new(utilities),
        started: Instant::now(),
        sessions,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(server::serve(
        state,
        args.bind,
        args.web.clone().unwrap_or_else(default_web),
    ))
}

fn relative(site: &SiteConfig, file: &Path) -> PathBuf {
    site.path
        .parent()
        .map_or_else(|| file.to_owned(), |dir| dir.join(file))
}

/// The site's design as the views draw it, and the folder `/api/designs` lists.
fn active_design(site: &SiteConfig) -> anyhow::Result<ActiveDesign> {
    let Some(path) = site.guidance.as_ref().and_then(|g| g.design.as_ref()) else {
        return Ok(ActiveDesign {
            folder: None,
            file: None,
            drawing: serde_json::Value::Null,
        });
    };
    let path = relative(site, path);
    let design = Design::load(&path)?;
    Ok(ActiveDesign {
        folder: path.parent().map(Path::to_path_buf),
        file: path.file_name().and_then(|n| n.to_str()).map(str::to_owned),
        drawing: drawing(&design),
    })
}

fn drawing_of_utilities(site: &SiteConfig) -> anyhow::Result<serde_json::Value> {
    let mut map = UtilityMap::default();
    for u in site.guidance.iter().flat_map(|g| &g.utilities) {
        map.merge(UtilityMap::load(relative(site, u))?);
    }
    Ok(serde_json::to_value(map.polylines())?)
}
