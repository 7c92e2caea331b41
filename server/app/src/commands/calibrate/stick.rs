//! `digsight calibrate stick`: the bucket pin's frame relative to the stick marker and the teeth
//! on the bucket, from total-station shots at several machine positions
//! (`digsight_guidance::stick_calibration`), and the potentiometer's bucket-angle map.
//!
//! For every surveyed position the frame folder holds that instant's images (and, in
//! `sensors.jsonl`, the potentiometer's reading as `bucket_stroke_m`); the site's estimator gives
//! the stick marker's world pose with its covariance, the survey the shots. Nothing is written
//! unless the whole calibration succeeds.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, anyhow, bail};
use clap::Args;
use digsight_guidance::stick_calibration::{StickCalibration, Tooth};
use digsight_guidance::{StickPosition, StickSettings, SurveyedPoint, calibrate_stick};
use digsight_network::adjoint;
use nalgebra::{Isometry3, Matrix6};

use super::progress_bar;
use crate::calibration_files::{
    Potentiometer, StickFile, Teeth, Tooth as ToothRecord, digsight_version, now_rfc3339,
};
use crate::estimation::Estimator;
use crate::frames::{FrameFolder, load_frame, read_sensors};
use crate::site::SiteConfig;
use crate::survey::{Survey, SurveyPosition};

#[derive(Debug, Args)]
pub struct StickArgs {
    /// Site configuration (its cameras see the stick marker and a surveyed benchmark).
    #[arg(long)]
    pub config: PathBuf,
    /// Frame folder with one frame per surveyed position (DIR/<camera>/<frame>.png, and the
    /// potentiometer readings in DIR/sensors.jsonl).
    #[arg(long)]
    pub frames: PathBuf,
    /// Total-station shots (TOML; see README.md, "Stick calibration").
    #[arg(long)]
    pub survey: PathBuf,
    /// The stick marker's name in the site configuration.
    #[arg(long)]
    pub marker: String,
    /// Degree of the potentiometer → bucket angle polynomial.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=5))]
    pub degree: u8,
    /// Write the stick calibration (JSON) here.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: &StickArgs) -> anyhow::Result<()> {
    let survey = Survey::load(&args.survey)?;
    let site = SiteConfig::load(&args.config)?;
    let mut estimator = Estimator::new(site)?;
    let marker = estimator
        .layout
        .network
        .find(&args.marker)
        .map_err(|_| anyhow!("{}: no marker {:?}", args.config.display(), args.marker))?;
    let cameras: Vec<String> = estimator
        .layout
        .cameras
        .iter()
        .map(|(n, _)| n.clone())
        .collect();
    let folder = FrameFolder::scan(&args.frames, &cameras)?;
    let readings = read_sensors(&args.frames)?;

    let bar = progress_bar(survey.positions.len(), "positions");
    let mut positions = Vec::with_capacity(survey.positions.len());
    for (i, shot) in survey.positions.iter().enumerate() {
        let at = || {
            format!(
                "{}: positions[{i}] (frame {})",
                survey.path.display(),
                shot.frame
            )
        };
        let paths = folder
            .frames
            .get(&shot.frame)
            .ok_or_else(|| anyhow!("{}: no such frame in {}", at(), args.frames.display()))?;
        let images = load_frame(paths).with_context(at)?;
        let solution = estimator
            .solve_images(&images)
            .with_context(at)?
            .ok_or_else(|| anyhow!("{}: no marker was seen", at()))?;
        let (Some(pose), Some(covariance)) = (solution.pose(marker), solution.covariance(marker))
        else {
            bail!(
                "{}: the stick marker {:?} was not located",
                at(),
                args.marker
            );
        };
        positions.push(stick_position(
            shot,
            pose,
            covariance,
            readings.get(&shot.frame),
        ));
        bar.inc(1);
    }
    bar.finish_and_clear();

    let settings = StickSettings {
        potentiometer_degree: args.degree as usize,
        ..StickSettings::default()
    };
    let calibration = calibrate_stick(&positions, &settings).with_context(|| {
        format!(
            "stick calibration from {} and {}",
            args.survey.display(),
            args.frames.display()
        )
    })?;
    let file = stick_file(&args.marker, &calibration, &survey, positions.len())?;
    print_summary(&calibration, &survey)?;
    file.save(&args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

fn stick_position(
    shot: &SurveyPosition,
    pose: Isometry3<f64>,
    covariance: Matrix6<f64>,
    reading: Option<&f64>,
) -> StickPosition {
    let point = |p: nalgebra::Point3<f64>| SurveyedPoint {
        position: p,
        sigma_m: shot.sigma_m,
    };
    StickPosition {
        t_world_marker: pose,
        marker_covariance: covariance,
        potentiometer: reading.copied(),
        pin: shot.pin.map(point),
        pin_ends: shot.pin_ends.map(|e| e.map(point)),
        teeth: shot.teeth.map(|t| t.map(point)),
    }
}

/// The result in the file's terms: the marker's pose in the pin frame (the stick body's frame)
/// with its covariance carried there (`T_pin_marker = T_marker_pin⁻¹`: a left perturbation δ of
/// `T_marker_pin` is `−Ad(T_pin_marker) δ` of its inverse).
fn stick_file(
    marker: &str,
    c: &StickCalibration,
    survey: &Survey,
    positions: usize,
) -> anyhow::Result<StickFile> {
    let t_pin_marker = c.t_marker_pin.inverse();
    let ad = adjoint(&t_pin_marker);
    let tooth = |t: Tooth| -> anyhow::Result<ToothRecord> {
        let e = c.teeth[t.index()].as_ref().ok_or_else(|| {
            anyhow!(
                "{}: the {t} tooth was never shot: the file needs all three teeth",
                survey.path.display()
            )
        })?;
        Ok(ToothRecord {
            position: e.position,
            covariance: e.covariance,
        })
    };
    Ok(StickFile {
        marker: marker.to_string(),
        marker_in_pin: t_pin_marker,
        covariance: ad * c.t_marker_pin_covariance * ad.transpose(),
        teeth: Teeth {
            left: tooth(Tooth::Left)?,
            centre: tooth(Tooth::Centre)?,
            right: tooth(Tooth::Right)?,
        },
        potentiometer: c.angle_map.as_ref().map(|fit| {
            let (lo, hi) = fit.map.reading_range();
            Potentiometer {
                coefficients: fit.map.normalised_coefficients().to_vec(),
                reading_range: [lo, hi],
                residual_rms_rad: fit.rms,
            }
        }),
        rms_mm: c.rms_mm,
        positions,
        rejected_shots: c.rejected.iter().map(|r| r.to_string()).collect(),
        created: now_rfc3339(),
        digsight_version: digsight_version(),
    })
}

fn print_summary(c: &StickCalibration, survey: &Survey) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    let pin = c.pin_centre();
    let sigma = |m: &nalgebra::Matrix3<f64>, k: usize| m[(k, k)].max(0.0).sqrt() * 1e3;
    writeln!(
        out,
        "stick calibration from {} positions ({})",
        survey.positions.len(),
        survey.path.display()
    )?;
    writeln!(
        out,
        "pin centre in the marker frame: [{:.4}, {:.4}, {:.4}] m  ±[{:.1}, {:.1}, {:.1}] mm",
        pin.x,
        pin.y,
        pin.z,
        sigma(&c.pin_centre_covariance, 0),
        sigma(&c.pin_centre_covariance, 1),
        sigma(&c.pin_centre_covariance, 2)
    )?;
    let axis = c.axis();
    writeln!(
        out,
        "pin axis in the marker frame: [{:.5}, {:.5}, {:.5}]",
        axis.x, axis.y, axis.z
    )?;
    for t in Tooth::ALL {
        if let Some(e) = &c.teeth[t.index()] {
            writeln!(
                out,
                "{t} in the bucket frame: [{:.4}, {:.4}, {:.4}] m  ±[{:.1}, {:.1}, {:.1}] mm",
                e.position.x,
                e.position.y,
                e.position.z,
                sigma(&e.covariance, 0),
                sigma(&e.covariance, 1),
                sigma(&e.covariance, 2)
            )?;
        }
    }
    writeln!(
        out,
        "shots: RMS {:.2} mm; χ² {:.1} on {} dof (p = {:.3}, {})",
        c.rms_mm,
        c.chi_square.chi2,
        c.chi_square.dof,
        c.chi_square.p_value,
        if c.chi_square.passed {
            "consistent"
        } else {
            "NOT consistent with the stated σ"
        }
    )?;
    for r in &c.rejected {
        writeln!(out, "rejected: {r}")?;
    }
    if let Some(fit) = &c.angle_map {
        writeln!(
            out,
            "potentiometer → bucket angle: degree {}, residual RMS {:.2} mrad",
            fit.map.degree(),
            fit.rms * 1e3
        )?;
    }
    Ok(())
}
