//! `digsight calibrate cluster`: the poses of a cluster's cameras relative to a reference camera,
//! with their covariance, from static frames of the site's surveyed markers
//! (`digsight_network::calibration::calibrate_cluster`, paper fig. 6).
//!
//! The site file gives the cameras (intrinsics, with their covariance if known) and the surveyed
//! markers: every marker fixed to the world, its `calibration_sigma` or `pose_sigma` taken as the
//! survey's 1σ. Every frame of the folder is a static view of them (more frames average the image
//! noise). Nothing is written unless the calibration succeeds.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, anyhow, bail};
use clap::Args;
use digsight_network::calibration::{
    ClusterCalibration, ClusterCamera as NetworkClusterCamera, ClusterSettings, SurveyedMarker,
    calibrate_cluster, observations_from_detections,
};

use super::progress_bar;
use crate::calibration_files::{
    CameraIntrinsics, ClusterCamera, ClusterFile, digsight_version, now_rfc3339,
};
use crate::estimation::Estimator;
use crate::frames::{FrameFolder, load_frame};
use crate::site::{SiteConfig, Uncertainty, WORLD};

#[derive(Debug, Args)]
pub struct ClusterArgs {
    /// Site configuration: the cameras and the surveyed markers (those fixed to the world).
    #[arg(long)]
    pub config: PathBuf,
    /// Frame folder of static views (DIR/<camera>/<frame>.png).
    #[arg(long)]
    pub frames: PathBuf,
    /// The camera the others' poses are given relative to.
    #[arg(long)]
    pub reference: String,
    /// Also refine each camera's intrinsics (against their calibration as a prior); refused
    /// when the views cannot determine them.
    #[arg(long)]
    pub refine_intrinsics: bool,
    /// Corner noise σ_u for corners without a measured covariance, px.
    #[arg(long, default_value_t = 0.2)]
    pub sigma_u: f64,
    /// Write the cluster calibration (JSON) here.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: &ClusterArgs) -> anyhow::Result<()> {
    if !(args.sigma_u.is_finite() && args.sigma_u > 0.0) {
        bail!(
            "--sigma-u must be a positive number of pixels, got {}",
            args.sigma_u
        );
    }
    let site = SiteConfig::load(&args.config)?;
    let file = args.config.display().to_string();
    let reference = site
        .cameras
        .iter()
        .position(|c| c.name == args.reference)
        .ok_or_else(|| {
            anyhow!(
                "--reference {:?}: not a camera of {file} (cameras: {})",
                args.reference,
                names(site.cameras.iter().map(|c| c.name.as_str()))
            )
        })?;
    let cameras: Vec<NetworkClusterCamera> = site
        .cameras
        .iter()
        .zip(&site.resolved.cameras)
        .map(|(c, r)| NetworkClusterCamera {
            name: c.name.clone(),
            model: r.model,
            intrinsics_covariance: r.intrinsics_covariance,
        })
        .collect();
    let markers = surveyed_markers(&site)?;
    let mut estimator = Estimator::new(site.clone())?;
    let camera_names: Vec<String> = site.cameras.iter().map(|c| c.name.clone()).collect();
    let folder = FrameFolder::scan(&args.frames, &camera_names)?;
    if folder.frames.is_empty() {
        bail!("{}: no frames", args.frames.display());
    }

    let bar = progress_bar(folder.frames.len(), "frames");
    let mut observations = Vec::new();
    for (number, paths) in &folder.frames {
        let images = load_frame(paths).with_context(|| format!("frame {number}"))?;
        let seen = estimator
            .detect_all(&images)
            .with_context(|| format!("frame {number}"))?;
        for (camera, found) in seen.into_iter().enumerate() {
            if let Some((detections, _)) = found {
                observations.extend(observations_from_detections(camera, &markers, &detections).0);
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();

    let settings = ClusterSettings {
        sigma_u_px: args.sigma_u,
        reference,
        refine_intrinsics: args.refine_intrinsics,
        ..ClusterSettings::default()
    };
    let calibration = calibrate_cluster(&cameras, &markers, &observations, &settings)
        .with_context(|| format!("cluster calibration from {}", args.frames.display()))?;
    let out = cluster_file(&site, &markers, &calibration, reference, observations.len());
    print_summary(&out, &calibration, &site)?;
    out.save(&args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

fn names<'a>(items: impl Iterator<Item = &'a str>) -> String {
    items.collect::<Vec<_>>().join(", ")
}

/// The site's markers fixed to the world, with their survey's covariance.
fn surveyed_markers(site: &SiteConfig) -> anyhow::Result<Vec<SurveyedMarker>> {
    let markers: Vec<SurveyedMarker> = site
        .markers
        .iter()
        .zip(&site.resolved.markers)
        .filter(|(m, _)| m.body == WORLD)
        .map(|(m, placement)| SurveyedMarker {
            name: m.name.clone(),
            board: site.board(m),
            t_world_marker: placement.pose,
            covariance: match placement.uncertainty {
                Uncertainty::Exact => None,
                Uncertainty::Prior(p) | Uncertainty::Calibrated(p) => Some(p),
            },
        })
        .collect();
    if markers.is_empty() {
        bail!(
            "{}: markers: no surveyed marker (a marker with body = \"world\"): the cluster is \
             calibrated from them",
            site.path.display()
        );
    }
    Ok(markers)
}

fn cluster_file(
    site: &SiteConfig,
    markers: &[SurveyedMarker],
    c: &ClusterCalibration,
    reference: usize,
    observations: usize,
) -> ClusterFile {
    let cameras = site
        .cameras
        .iter()
        .enumerate()
        .map(|(i, camera)| {
            let relative = c.relative_to_reference(i);
            ClusterCamera {
                name: camera.name.clone(),
                pose_in_reference: relative
                    .map_or(nalgebra::Isometry3::identity(), |r| r.t_ref_cam),
                covariance: relative.map_or(nalgebra::Matrix6::zeros(), |r| r.covariance),
            }
        })
        .collect();
    let intrinsics = c
        .intrinsics
        .iter()
        .flatten()
        .zip(&site.cameras)
        .map(|(k, camera)| CameraIntrinsics {
            camera: camera.name.clone(),
            model: k.model,
            covariance: k.covariance,
        })
        .collect();
    let squares: f64 = c.camera_rms_px.iter().map(|r| r * r).sum();
    ClusterFile {
        reference: site.cameras[reference].name.clone(),
        cameras,
        intrinsics,
        rms_px: (squares / c.camera_rms_px.len().max(1) as f64).sqrt(),
        observations,
        markers: markers.iter().map(|m| m.name.clone()).collect(),
        created: now_rfc3339(),
        digsight_version: digsight_version(),
    }
}

fn print_summary(
    file: &ClusterFile,
    c: &ClusterCalibration,
    site: &SiteConfig,
) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "cluster calibration: {} tag observations of {} surveyed markers; χ² {:.1} on {} dof; {} \
         iterations{}",
        file.observations,
        file.markers.len(),
        c.chi2,
        c.dof,
        c.iterations,
        if c.converged { "" } else { " (NOT converged)" }
    )?;
    writeln!(
        out,
        "poses relative to {} (1σ: rotation °, translation mm):",
        file.reference
    )?;
    for (i, camera) in file.cameras.iter().enumerate() {
        let t = camera.pose_in_reference.translation.vector;
        let sigma = |k: usize| camera.covariance[(k, k)].max(0.0).sqrt();
        writeln!(
            out,
            "  {:<12} t = [{:+.4}, {:+.4}, {:+.4}] m ±[{:.2}, {:.2}, {:.2}] mm, rotation ±[{:.4}, \
             {:.4}, {:.4}]°, RMS {:.3} px",
            site.cameras[i].name,
            t.x,
            t.y,
            t.z,
            sigma(3) * 1e3,
            sigma(4) * 1e3,
            sigma(5) * 1e3,
            sigma(0).to_degrees(),
            sigma(1).to_degrees(),
            sigma(2).to_degrees(),
            c.camera_rms_px[i]
        )?;
    }
    for k in &file.intrinsics {
        let i = &k.model.intrinsics;
        writeln!(
            out,
            "  refined intrinsics of {}: fx {:.2} fy {:.2} cx {:.2} cy {:.2}",
            k.camera, i.fx, i.fy, i.cx, i.cy
        )?;
    }
    Ok(())
}
