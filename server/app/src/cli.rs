//! Command-line grammar. DESIGN.md's contracts fix the names other tools rely on.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use digsight_network::calibration::DistortionModel;
use digsight_vision::TagFamily;

#[derive(Debug, Parser)]
#[command(
    name = "digsight",
    version,
    about = "Vision-based excavator grade control without GNSS"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Detect AprilTags in an image and print them as JSON (corners in pixels, (0, 0) at the
    /// centre of the top-left pixel).
    Detect(DetectArgs),
    /// Run the estimator offline over a frame folder: one JSON line per frame with each body's
    /// and point's world position and 3×3 covariance.
    Estimate(EstimateArgs),
    /// Predict, without images, the covariance a camera-marker layout can give (paper 3.3.2):
    /// for a site configuration's planned poses, or one of the built-in studies.
    Predict(PredictArgs),
    /// Render a printable AprilTag grid board at true scale from a board layout (TOML): a PNG at
    /// a given dpi (with its pixel density set) and/or an SVG in millimetres.
    Board(BoardArgs),
    /// Calibrate cameras and the rig from images of boards and markers; each writes a
    /// calibration file (JSON, see README.md "Calibration files").
    Calibrate(CalibrateArgs),
    /// Design files: check one before it goes to the machine.
    Design(DesignArgs),
    /// The onboard server: the live pipeline, the HTTP API and WebSocket stream, the web views.
    /// With no arguments at all, `digsight` serves the simulated excavator of
    /// config/sim-site.toml on http://127.0.0.1:8080.
    Serve(ServeArgs),
    /// Recorded sessions.
    Session(SessionArgs),
    /// The simulated excavator offline.
    Sim(SimArgs),
    /// The V4L2 cameras on this machine: path, card, driver, and each one's formats and frame
    /// sizes (what a site camera's `device` table may ask for).
    Devices(DevicesArgs),
}

#[derive(Debug, Args)]
pub struct DevicesArgs {
    /// Print the list as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct SimArgs {
    #[command(subcommand)]
    pub action: SimAction,
}

#[derive(Debug, Subcommand)]
pub enum SimAction {
    /// Render the simulator's frames into a frame folder (the offline layout `estimate` and
    /// `serve --source frames:DIR` read), with `sensors.jsonl` (the noisy readings) and
    /// `truth.jsonl` (per frame the teeth's true world positions and cut/fill).
    Render {
        /// Site configuration (default: config/sim-site.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// How many frames, from the start of the dig cycle.
        #[arg(long)]
        frames: u64,
        /// Frames per second of simulated time (default: the site's `[server] sim_rate_hz`).
        #[arg(long)]
        rate: Option<f64>,
        /// `pgm` (raw, fastest to read back) or `png`.
        #[arg(long, default_value = "png")]
        format: String,
        /// The folder to fill (created; must be empty or absent).
        #[arg(long)]
        out: PathBuf,
    },
    /// Render the prototype's fixed-distance scene (shared/scenes/prototype.md, layout A or B)
    /// with the stick marker jittered per frame, as a frame folder with `truth.jsonl` (its true
    /// pose and every tag's true corners) and `scene.json` (cameras, rig, boards): the frames of
    /// the OpenCV comparison (bench/opencv).
    Prototype(crate::commands::sim_prototype::PrototypeArgs),
    /// Time the estimator compute-only on a frame folder decoded into memory: per frame
    /// detection, refinement, solve and covariance, as JSON (bench/opencv).
    Bench(crate::commands::sim_prototype::BenchArgs),
}

#[derive(Debug, Args)]
pub struct SessionArgs {
    #[command(subcommand)]
    pub action: SessionAction,
}

#[derive(Debug, Subcommand)]
pub enum SessionAction {
    /// Re-run the estimator on a session's recorded inputs and compare every Fix with the
    /// recorded one.
    Replay {
        /// The session's folder (`sessions/<id>`).
        dir: PathBuf,
    },
    /// Write a whole session (inputs, Fixes, events, images, configuration, Rerun recording)
    /// as one .tar.gz.
    Export {
        /// The session's folder (`sessions/<id>`).
        dir: PathBuf,
        /// The archive to write (written whole, then renamed into place).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Site configuration (default: config/sim-site.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Where frames come from: `sim` (the simulated excavator, rendered), `frames:DIR` (a
    /// frame folder played once at the sim rate) or `v4l` (the site's cameras on their V4L2
    /// devices, paired by capture time) or `replay:SESSION` (a recorded session's detections
    /// and readings at their recorded pace, through the estimator again; SESSION is a folder
    /// or an id under --sessions; its own configuration unless --config is given).
    #[arg(long, default_value = "sim")]
    pub source: String,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: std::net::SocketAddr,
    /// The folder of the web views.
    #[arg(long)]
    pub web: Option<PathBuf>,
    /// A live potentiometer replacing the source's readings: `udp:HOST:PORT` or `serial:PATH`,
    /// lines `READING [TIME]` (README, "Server").
    #[arg(long)]
    pub potentiometer: Option<String>,
    /// Pair a reading with a frame only within this many seconds of its capture time.
    #[arg(long, default_value_t = 0.1)]
    pub pairing_tolerance: f64,
    /// Record every run as a session in this folder (README, "Sessions").
    #[arg(long, default_value = "sessions")]
    pub sessions: PathBuf,
    /// Do not record.
    #[arg(long)]
    pub no_record: bool,
    /// Keep all sessions under --sessions (the running ones included) under this many bytes,
    /// deleting the oldest finished ones (never one being recorded, by this server or
    /// another); 0: no budget.
    #[arg(long, default_value_t = 20 << 30)]
    pub sessions_budget_bytes: u64,
    /// Frames per second of the simulator and of a frame folder (default: the site's
    /// `[server] sim_rate_hz`).
    #[arg(long)]
    pub rate: Option<f64>,
    /// With `--source frames:DIR`: play the folder again and again.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// With `--source replay:SESSION`: the playback speed (1 = as recorded).
    #[arg(long, default_value_t = 1.0)]
    pub replay_speed: f64,
    /// Stream to a Rerun viewer at this gRPC proxy address, e.g.
    /// `rerun+http://127.0.0.1:9876/proxy` (overrides the site's `[rerun] connect`).
    #[arg(long)]
    pub rerun: Option<String>,
    /// A file whose first line is the operator token: it opens the operator actions (switching
    /// the design, deleting sessions, settings) besides every read. Or DIGSIGHT_OPERATOR_TOKEN.
    /// Without one, operator actions are refused.
    #[arg(long)]
    pub operator_token_file: Option<PathBuf>,
    /// A file whose first line is the viewer token: it opens the views, the stream and the
    /// sessions, read-only. Or DIGSIGHT_VIEWER_TOKEN. Without one, reads are open, which is
    /// allowed only when --bind is a loopback address.
    #[arg(long)]
    pub viewer_token_file: Option<PathBuf>,
    /// Serve HTTPS with this certificate chain (PEM, leaf first); needs --tls-key.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// At most this many WebSocket clients (live stream and replays together), 1 to 4096.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=4096))]
    pub max_stream_clients: u32,
    /// A host name the server answers to besides its IP addresses and `localhost` (e.g. the
    /// name on its TLS certificate); repeatable. Requests for any other name are refused, which
    /// stops DNS rebinding.
    #[arg(long = "server-name", value_name = "NAME")]
    pub server_names: Vec<String>,
}

#[derive(Debug, Args)]
pub struct DesignArgs {
    #[command(subcommand)]
    pub action: DesignAction,
}

#[derive(Debug, Subcommand)]
pub enum DesignAction {
    /// What a design or utility file holds: units, coordinate system, alignments (length,
    /// stations, elements, profile), cross-sections, surfaces, pipe networks, utilities, and a
    /// warning for every element digsight does not use.
    Inspect(InspectArgs),
}

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// A LandXML file, a native JSON trench or a GeoJSON utility map.
    pub file: PathBuf,
    /// Print the inspection as JSON instead of a report.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    pub target: CalibrateTarget,
}

/// What to calibrate. One variant per calibration file kind.
#[derive(Debug, Subcommand)]
pub enum CalibrateTarget {
    /// One camera's intrinsics (fx, fy, cx, cy and distortion, with their covariance) from
    /// images of a printed tag board (`digsight board`): detection, Zhang + Levenberg–Marquardt,
    /// then a second pass on edge-refined corners.
    Intrinsics(CalibrateIntrinsicsArgs),
    /// The poses of a cluster's cameras relative to a reference camera, with their covariance,
    /// from static frames of the site's surveyed markers (and optionally their intrinsics).
    Cluster(crate::commands::calibrate::cluster::ClusterArgs),
    /// The bucket pin's frame relative to the stick marker, the teeth on the bucket and the
    /// potentiometer's bucket-angle map, from total-station shots at several machine positions
    /// and the frames taken there.
    Stick(crate::commands::calibrate::stick::StickArgs),
}

#[derive(Debug, Args)]
pub struct CalibrateIntrinsicsArgs {
    /// Board layout (TOML, as for `digsight board --layout`) of the board in the images.
    #[arg(long)]
    pub board: PathBuf,
    /// Images of the board: folders (every PNG, JPEG or PGM/PPM in them), files, or patterns
    /// with `*` and `?` in the file name (e.g. 'shots/left-*.png'). Repeat or list several.
    #[arg(long, required = true, num_args = 1..)]
    pub images: Vec<PathBuf>,
    /// The camera's name, as the site configuration calls it.
    #[arg(long)]
    pub camera: String,
    /// Write the intrinsics file (JSON) here, atomically, once the calibration succeeded.
    #[arg(long)]
    pub out: PathBuf,
    /// Corner noise σ_u for the covariance, pixels (default: estimated from the residuals).
    #[arg(long, allow_negative_numbers = true)]
    pub sigma_u: Option<f64>,
    /// Distortion terms to estimate; the others are held at zero. `auto` (the default) fits
    /// every model and chooses from the data (nested χ² tests at p < 0.001, then BIC); naming a
    /// model forces it, with a warning when the data reject it.
    #[arg(long, value_enum, default_value = "auto")]
    pub distortion: DistortionTerms,
    /// Tag family of the printed board, when it differs from the layout's `family` (same
    /// geometry, other codes).
    #[arg(long, value_parser = parse_family)]
    pub family: Option<TagFamily>,
}

/// Which of OpenCV's `k1, k2, p1, p2, k3` a calibration estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DistortionTerms {
    /// Chosen from the data among the four models below.
    #[value(name = "auto")]
    Auto,
    #[value(name = "k1,k2")]
    K1K2,
    #[value(name = "k1,k2,k3")]
    K1K2K3,
    #[value(name = "k1,k2,p1,p2")]
    K1K2P1P2,
    /// k1, k2, p1, p2 and k3.
    #[value(name = "all5")]
    All5,
}

impl DistortionTerms {
    /// The forced model, None for `auto`.
    pub fn forced(self) -> Option<DistortionModel> {
        match self {
            DistortionTerms::Auto => None,
            DistortionTerms::K1K2 => Some(DistortionModel::K1K2),
            DistortionTerms::K1K2K3 => Some(DistortionModel::K1K2K3),
            DistortionTerms::K1K2P1P2 => Some(DistortionModel::K1K2P1P2),
            DistortionTerms::All5 => Some(DistortionModel::All5),
        }
    }
}

#[derive(Debug, Args)]
pub struct BoardArgs {
    /// Board layout (TOML: family, rows, cols, tag_size, gap, first_id, margin, optional label;
    /// see config/calibration-board.toml).
    #[arg(long)]
    pub layout: PathBuf,
    /// Write the board as an 8-bit grey PNG here.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Write the board as an SVG in millimetres here.
    #[arg(long)]
    pub svg: Option<PathBuf>,
    /// PNG resolution, dots per inch (tag cells are rounded to whole pixels).
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u32).range(10..=4800))]
    pub dpi: u32,
}

#[derive(Debug, Args)]
pub struct PredictArgs {
    /// Site configuration whose bodies have `planned` poses.
    #[arg(long, conflicts_with = "study")]
    pub config: Option<PathBuf>,
    /// A built-in study instead of a site: the paper's single-camera study, or the prototype's
    /// two-camera layouts A and B with their variants.
    #[arg(long, value_enum)]
    pub study: Option<Study>,
    /// Corner noise σ_u, pixels (default: the site's estimator.sigma_u_px, or 0.2).
    #[arg(long, allow_negative_numbers = true)]
    pub sigma_u: Option<f64>,
    /// Also write the tables as CSV and the plots as SVG into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Study {
    SingleCamera,
    Prototype,
}

#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// Site configuration (TOML; see README.md, "Site configuration").
    #[arg(long)]
    pub config: PathBuf,
    /// Frame folder: DIR/<camera>/<frame number>.png and optionally DIR/sensors.jsonl.
    #[arg(long)]
    pub frames: PathBuf,
    /// Write the JSON lines here (atomically, when complete) instead of to standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct DetectArgs {
    /// PNG, JPEG or PGM/PPM image (colour is reduced to its luma).
    pub image: PathBuf,
    /// Tag family; repeat to look for several.
    #[arg(long = "family", default_value = "tag36h11", value_parser = parse_family)]
    pub families: Vec<TagFamily>,
    /// Find quads on an image decimated by this factor (corners are refined at full resolution).
    #[arg(long, default_value_t = 2.0, value_parser = parse_decimate)]
    pub decimate: f32,
    /// Keep the quad fit's corners instead of snapping edges to the full-resolution gradient.
    #[arg(long)]
    pub no_refine_edges: bool,
    /// Gaussian blur (σ, pixels) before quad detection; helps on noisy images.
    #[arg(long, default_value_t = 0.0)]
    pub sigma: f32,
    /// Bit errors to correct when decoding (0 to 3).
    #[arg(long, default_value_t = 2)]
    pub max_hamming: u8,
    /// Detector threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

fn parse_family(s: &str) -> Result<TagFamily, String> {
    s.parse()
        .map_err(|e: digsight_vision::family::UnknownFamily| e.to_string())
}

fn parse_decimate(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v >= 1.0 => Ok(v),
        _ => Err(format!(
            "expected a number >= 1 (1 = full resolution), got {s:?}"
        )),
    }
}
