//! The site's calibration, resolved: every camera's intrinsics (inline, or from its calibration
//! file) with their covariance, and every configured pose with how well it is known — exact, a
//! prior (`pose_sigma`), or a calibration (`calibration_sigma`, or from a cluster or stick
//! calibration file). What [`crate::layout::Layout`] builds the network from.
//!
//! Files are named relative to the site file. Every error names the site file, the field that
//! named the calibration file, and what is wrong in which file.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use digsight_network::adjoint;
use nalgebra::Isometry3;

use crate::calibration_files::{ClusterFile, StickFile, load_intrinsics};
use crate::site::{
    CameraConfig, Placement, PoseConfig, PoseSigma, Resolved, ResolvedCamera, SiteConfig,
    Uncertainty,
};

/// Reads every calibration file the site names and resolves its poses and intrinsics.
pub fn resolve(site: &SiteConfig) -> anyhow::Result<Resolved> {
    let mut resolved = Resolved::default();
    let mut clusters: HashMap<PathBuf, ClusterFile> = HashMap::new();
    for (i, b) in site.bodies.iter().enumerate() {
        let at = |f: &str| format!("bodies[{i}] ({:?}).{f}", b.name);
        let placement = b
            .pose
            .as_ref()
            .map(|pose| inline(site, &at, pose, &b.pose_sigma, &b.calibration_sigma))
            .transpose()?;
        resolved.bodies.push(placement);
    }
    for (i, c) in site.cameras.iter().enumerate() {
        let at = |f: &str| format!("cameras[{i}] ({:?}).{f}", c.name);
        let (model, intrinsics_covariance) = match &c.intrinsics_file {
            None => {
                let sigma = c
                    .intrinsics_sigma
                    .as_ref()
                    .and_then(|s| s.covariance().ok());
                (site.inline_model(c), sigma)
            }
            Some(file) => {
                let path = relative(site, file);
                let (model, covariance, warning) = intrinsics_from(&path, c, &mut clusters)
                    .map_err(|e| site.fail(at("intrinsics_file"), format!("{e:#}")))?;
                model
                    .validate()
                    .map_err(|e| site.fail(at("intrinsics_file"), e))?;
                resolved.warnings.extend(warning);
                (model, covariance)
            }
        };
        // Cluster poses are resolved below, once every inline pose is known.
        let placement = match &c.pose {
            Some(pose) => inline(site, &at, pose, &c.pose_sigma, &c.calibration_sigma)?,
            None => Placement {
                pose: Isometry3::identity(),
                uncertainty: Uncertainty::Exact,
            },
        };
        resolved.cameras.push(ResolvedCamera {
            model,
            intrinsics_covariance,
            placement,
        });
    }
    for (i, c) in site.cameras.iter().enumerate() {
        let Some(file) = &c.pose_from else { continue };
        let at = |f: &str| format!("cameras[{i}] ({:?}).{f}", c.name);
        let path = relative(site, file);
        let placement = cluster_placement(site, &resolved, &path, c, &mut clusters)
            .map_err(|e| site.fail(at("pose_from"), format!("{e:#}")))?;
        resolved.cameras[i].placement = placement;
    }
    for (i, m) in site.markers.iter().enumerate() {
        let at = |f: &str| format!("markers[{i}] ({:?}).{f}", m.name);
        let placement = match (&m.pose, &m.pose_from) {
            (Some(pose), _) => inline(site, &at, pose, &m.pose_sigma, &m.calibration_sigma)?,
            (None, Some(file)) => stick_placement(&relative(site, file), &m.name)
                .map_err(|e| site.fail(at("pose_from"), format!("{e:#}")))?,
            (None, None) => unreachable!("validate requires pose or pose_from"),
        };
        resolved.markers.push(placement);
    }
    Ok(resolved)
}

fn relative(site: &SiteConfig, file: &Path) -> PathBuf {
    site.path
        .parent()
        .map_or_else(|| file.to_owned(), |dir| dir.join(file))
}

/// An inline pose with its σ (checked by `SiteConfig::validate`).
fn inline(
    site: &SiteConfig,
    at: &dyn Fn(&str) -> String,
    pose: &PoseConfig,
    prior: &Option<PoseSigma>,
    calibration: &Option<PoseSigma>,
) -> anyhow::Result<Placement> {
    let pose = pose.isometry().map_err(|m| site.fail(at("pose"), m))?;
    let uncertainty = match (prior, calibration) {
        (Some(s), _) => Uncertainty::Prior(s.covariance()),
        (None, Some(s)) => Uncertainty::Calibrated(s.covariance()),
        (None, None) => Uncertainty::Exact,
    };
    Ok(Placement { pose, uncertainty })
}

type Intrinsics = (
    digsight_vision::CameraModel,
    Option<nalgebra::SMatrix<f64, 9, 9>>,
    Option<String>,
);

/// A camera's intrinsics from an intrinsics file, a YAML import, or a cluster file's refined
/// intrinsics; and a warning when they come without a covariance.
fn intrinsics_from(
    path: &Path,
    camera: &CameraConfig,
    clusters: &mut HashMap<PathBuf, ClusterFile>,
) -> anyhow::Result<Intrinsics> {
    let wanted = camera.intrinsics_camera.as_deref().unwrap_or(&camera.name);
    if json_kind(path).as_deref() == Some("cluster") {
        let cluster = cluster_file(path, clusters)?;
        let entry = cluster
            .intrinsics
            .iter()
            .find(|k| k.camera == wanted)
            .with_context(|| {
                format!(
                    "{}: intrinsics: no refined intrinsics of camera {wanted:?} (it has: {})",
                    path.display(),
                    names(cluster.intrinsics.iter().map(|k| k.camera.as_str()))
                )
            })?;
        return Ok((entry.model, Some(entry.covariance), None));
    }
    // A Kalibr camchain names its cameras cam0, cam1, ...: a site name that is not among them
    // must not hide the file's only camera.
    let file = match load_intrinsics(path, Some(wanted)) {
        Ok(file) => file,
        Err(_) if camera.intrinsics_camera.is_none() => load_intrinsics(path, None)?,
        Err(e) => return Err(e),
    };
    let warning = file.covariance_warning();
    Ok((file.model, file.covariance, warning))
}

/// The `kind` of a digsight JSON file, if it is one.
fn json_kind(path: &Path) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let value: serde_json::Value = serde_json::from_str(&text).ok()?;
    value.get("kind")?.as_str().map(str::to_owned)
}

fn cluster_file<'a>(
    path: &Path,
    clusters: &'a mut HashMap<PathBuf, ClusterFile>,
) -> anyhow::Result<&'a ClusterFile> {
    if !clusters.contains_key(path) {
        clusters.insert(path.to_owned(), ClusterFile::load(path)?);
    }
    Ok(&clusters[path])
}

fn names<'a>(items: impl Iterator<Item = &'a str>) -> String {
    items.collect::<Vec<_>>().join(", ")
}

/// `T_body_camera = T_body_reference · T_reference_camera` with the cluster calibration's
/// covariance carried into the body frame (`Ad(T_body_reference) P Adᵀ`).
fn cluster_placement(
    site: &SiteConfig,
    resolved: &Resolved,
    path: &Path,
    camera: &CameraConfig,
    clusters: &mut HashMap<PathBuf, ClusterFile>,
) -> anyhow::Result<Placement> {
    let cluster = cluster_file(path, clusters)?;
    let file = path.display();
    if cluster.reference == camera.name {
        anyhow::bail!(
            "{file}: camera {:?} is the cluster's reference: give it a `pose` in its body; the \
             file places the other cameras relative to it",
            camera.name
        );
    }
    let entry = cluster
        .cameras
        .iter()
        .find(|c| c.name == camera.name)
        .with_context(|| {
            format!(
                "{file}: cameras: no camera {:?} (it has: {})",
                camera.name,
                names(cluster.cameras.iter().map(|c| c.name.as_str()))
            )
        })?;
    let reference = site
        .cameras
        .iter()
        .position(|c| c.name == cluster.reference)
        .with_context(|| {
            format!(
                "{file}: reference: camera {:?} is not a camera of the site",
                cluster.reference
            )
        })?;
    let reference_config = &site.cameras[reference];
    if reference_config.body != camera.body || reference_config.pose.is_none() {
        anyhow::bail!(
            "{file}: reference camera {:?} must be on the same body ({:?}) with its own `pose`",
            cluster.reference,
            camera.body
        );
    }
    let t_body_reference = resolved.cameras[reference].placement;
    if t_body_reference.uncertainty != Uncertainty::Exact {
        anyhow::bail!(
            "{file}: reference camera {:?} must have an exact pose (no pose_sigma or \
             calibration_sigma): the cluster file gives the others relative to it",
            cluster.reference
        );
    }
    let ad = adjoint(&t_body_reference.pose);
    Ok(Placement {
        pose: t_body_reference.pose * entry.pose_in_reference,
        uncertainty: Uncertainty::Calibrated(ad * entry.covariance * ad.transpose()),
    })
}

/// The stick marker's pose in the bucket-pin frame (its body's frame) from a stick calibration.
fn stick_placement(path: &Path, marker: &str) -> anyhow::Result<Placement> {
    let stick = StickFile::load(path)?;
    if stick.marker != marker {
        anyhow::bail!(
            "{}: marker: the file calibrates marker {:?}, not {marker:?}",
            path.display(),
            stick.marker
        );
    }
    Ok(Placement {
        pose: stick.marker_in_pin,
        uncertainty: Uncertainty::Calibrated(stick.covariance),
    })
}
