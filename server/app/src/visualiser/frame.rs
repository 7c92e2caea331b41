//! One frame into the recording: poses, the cameras' images and tags, the teeth with their
//! uncertainty, the utilities' alarm colours and the time series.

use std::collections::{HashMap, HashSet};

use digsight_guidance::design::Design;
use digsight_guidance::fix::{AlarmLevel, CutFillLabel, Fix, PointFix, Status, ToothName};
use image::GrayImage;
use nalgebra::{Isometry3, Matrix3, Rotation3, SymmetricEigen, UnitQuaternion};
use rerun::RecordingStream;

use super::VisualFrame;
use super::scene::{Scene, entity_part, log_design};

/// JPEG quality of the logged images: enough to see the tags, a tenth of the raw size.
const JPEG_QUALITY: u8 = 80;

/// The uncertainty drawn: 3σ, as the clearance buffer and the design tolerance use.
const K_SIGMA: f64 = 3.0;

/// Logs frames in order, remembering what changes slowly (the design, alarm colours, status).
pub struct FrameLogger {
    scene: Scene,
    /// Logged with the next frame, at its time.
    design_pending: Option<Design>,
    utilities_logged: bool,
    levels: HashMap<String, AlarmLevel>,
    last_status: Option<String>,
    reported: HashSet<String>,
}

impl FrameLogger {
    pub fn new(mut scene: Scene) -> FrameLogger {
        FrameLogger {
            design_pending: scene.design.take(),
            scene,
            utilities_logged: false,
            levels: HashMap::new(),
            last_status: None,
            reported: HashSet::new(),
        }
    }

    pub fn switch_design(&mut self, rec: &RecordingStream, design: &Design) -> anyhow::Result<()> {
        rec.log(
            "events",
            &rerun::TextLog::new(format!("design switched to {}", design.name))
                .with_level(rerun::TextLogLevel::INFO),
        )?;
        self.design_pending = Some(design.clone());
        Ok(())
    }

    /// Says once on stderr what went wrong with the recording (the same error every frame
    /// would drown the log).
    pub fn report(&mut self, e: &anyhow::Error) {
        let message = format!("{e:#}");
        if self.reported.insert(message.clone()) {
            eprintln!("warning: Rerun visualiser: {message}");
        }
    }

    pub fn log(&mut self, rec: &RecordingStream, f: &VisualFrame) -> anyhow::Result<()> {
        rec.set_timestamp_secs_since_epoch("capture_time", f.time);
        rec.set_time_sequence("frame", f.frame as i64);
        if let Some(design) = self.design_pending.take() {
            log_design(rec, &design)?;
        }
        self.log_poses(rec, &f.poses)?;
        self.log_cameras(rec, f)?;
        if let Some(rms) = f.rms_reprojection_px {
            rec.log("plots/reprojection_rms_px", &rerun::Scalars::single(rms))?;
        }
        match &f.fix {
            Some(fix) => self.log_fix(rec, f, fix)?,
            None => clear_teeth(rec)?,
        }
        Ok(())
    }

    fn log_poses(
        &self,
        rec: &RecordingStream,
        poses: &[(digsight_network::NodeId, Isometry3<f64>)],
    ) -> anyhow::Result<()> {
        for (id, pose) in poses {
            if let Some(node) = self.scene.node(*id) {
                rec.log(node.entity.as_str(), &transform(pose))?;
            }
        }
        Ok(())
    }

    fn log_cameras(&self, rec: &RecordingStream, f: &VisualFrame) -> anyhow::Result<()> {
        for (i, id) in self.scene.cameras.iter().enumerate() {
            let Some(node) = self.scene.node(*id) else {
                continue;
            };
            let image_entity = format!("{}/image", node.entity);
            if let Some(Some(image)) = f.images.get(i) {
                rec.log(image_entity.as_str(), &jpeg(image)?)?;
            }
            let tags_entity = format!("{image_entity}/tags");
            match f.tags.get(i) {
                Some(Some(tags)) => {
                    // Rerun's pixel (0, 0) is the top-left pixel's corner, ours its centre.
                    let strips: Vec<Vec<[f32; 2]>> = tags
                        .iter()
                        .map(|t| {
                            [0, 1, 2, 3, 0]
                                .iter()
                                .map(|&k| {
                                    let c = t.corners[k];
                                    [c.x as f32 + 0.5, c.y as f32 + 0.5]
                                })
                                .collect()
                        })
                        .collect();
                    let labels: Vec<String> = tags.iter().map(|t| t.label.clone()).collect();
                    rec.log(
                        tags_entity.as_str(),
                        &rerun::LineStrips2D::new(strips)
                            .with_labels(labels)
                            .with_colors([[40, 230, 90]])
                            .with_radii([1.5]),
                    )?;
                }
                _ => rec.log(tags_entity.as_str(), &rerun::Clear::flat())?,
            }
        }
        Ok(())
    }

    fn log_fix(&mut self, rec: &RecordingStream, f: &VisualFrame, fix: &Fix) -> anyhow::Result<()> {
        self.log_status(rec, fix)?;
        self.log_utilities(rec, fix)?;
        let Some(teeth) = &fix.teeth else {
            return clear_teeth(rec);
        };
        let points: Vec<&PointFix> = ToothName::ALL.iter().map(|&t| teeth.get(t)).collect();
        let colours: Vec<[u8; 3]> = ToothName::ALL
            .iter()
            .map(|&t| {
                fix.cut_fill
                    .iter()
                    .find(|c| c.tooth == t)
                    .map_or([200, 200, 200], |c| cut_fill_colour(c.label))
            })
            .collect();
        let positions: Vec<[f32; 3]> = points.iter().map(|p| vec3(&p.position)).collect();
        rec.log(
            "world/teeth",
            &rerun::Points3D::new(positions.clone())
                .with_labels(["L", "C", "R"])
                .with_colors(colours.clone())
                .with_radii([0.03]),
        )?;
        let (half_sizes, rotations): (Vec<[f32; 3]>, Vec<rerun::Quaternion>) =
            points.iter().map(|p| ellipsoid(&p.covariance)).unzip();
        rec.log(
            "world/teeth/uncertainty_3sigma",
            &rerun::Ellipsoids3D::from_centers_and_half_sizes(positions.clone(), half_sizes)
                .with_quaternions(rotations)
                .with_colors(colours),
        )?;
        self.log_stick(rec, f, fix, positions[1])?;
        for c in &fix.cut_fill {
            rec.log(
                format!("plots/cut_fill/{}", c.tooth.name()),
                &rerun::Scalars::single(c.delta_m),
            )?;
        }
        let reference = teeth.get(fix.reference_tooth);
        rec.log(
            "plots/sigma_z_m",
            &rerun::Scalars::single(reference.sigma_z),
        )?;
        Ok(())
    }

    /// The stick as a line: its marker, the bucket pin, the centre tooth.
    fn log_stick(
        &self,
        rec: &RecordingStream,
        f: &VisualFrame,
        fix: &Fix,
        centre_tooth: [f32; 3],
    ) -> anyhow::Result<()> {
        let mut line = Vec::new();
        if let Some(marker) = self.scene.stick_marker
            && let Some((_, pose)) = f.poses.iter().find(|(id, _)| id.index() == marker.index())
        {
            let t = pose.translation.vector;
            line.push([t.x as f32, t.y as f32, t.z as f32]);
        }
        if let Some(pin) = &fix.pin {
            line.push(vec3(&pin.position));
        }
        line.push(centre_tooth);
        rec.log(
            "world/stick",
            &rerun::LineStrips3D::new([line])
                .with_colors([[255, 200, 40]])
                .with_radii([0.04]),
        )?;
        Ok(())
    }

    fn log_status(&mut self, rec: &RecordingStream, fix: &Fix) -> anyhow::Result<()> {
        let status = match fix.status {
            Status::Ok => "ok".to_string(),
            Status::Degraded | Status::NoFix => {
                let reasons: Vec<String> = fix.reasons.iter().map(|r| r.message.clone()).collect();
                let kind = if fix.status == Status::NoFix {
                    "no_fix"
                } else {
                    "degraded"
                };
                format!("{kind}: {}", reasons.join("; "))
            }
        };
        if self.last_status.as_deref() != Some(status.as_str()) {
            let level = match fix.status {
                Status::Ok => rerun::TextLogLevel::INFO,
                Status::Degraded => rerun::TextLogLevel::WARN,
                Status::NoFix => rerun::TextLogLevel::ERROR,
            };
            rec.log(
                "events",
                &rerun::TextLog::new(status.clone()).with_level(level),
            )?;
            self.last_status = Some(status);
        }
        Ok(())
    }

    /// Each utility's axis, coloured by its alarm level, re-logged when the level changes; the
    /// clearance to the ones the Fix reports.
    fn log_utilities(&mut self, rec: &RecordingStream, fix: &Fix) -> anyhow::Result<()> {
        let level_of = |name: &str| {
            fix.utilities
                .iter()
                .find(|u| u.name == name)
                .map_or(AlarmLevel::Clear, |u| u.level)
        };
        for u in &self.scene.utilities {
            let level = level_of(&u.name);
            let changed = self.levels.get(&u.name) != Some(&level);
            if !changed && self.utilities_logged {
                continue;
            }
            let axis: Vec<[f32; 3]> = u.points.iter().map(vec3).collect();
            rec.log(
                format!("world/utilities/{}", entity_part(&u.name)),
                &rerun::LineStrips3D::new([axis])
                    .with_radii([(u.diameter_m / 2.0) as f32])
                    .with_colors([alarm_colour(level)])
                    .with_labels([format!("{} ({:?}, {:?})", u.name, u.kind, level)]),
            )?;
            if changed && self.utilities_logged {
                rec.log(
                    "events",
                    &rerun::TextLog::new(format!("{}: alarm {:?}", u.name, level)).with_level(
                        if level == AlarmLevel::Clear {
                            rerun::TextLogLevel::INFO
                        } else {
                            rerun::TextLogLevel::WARN
                        },
                    ),
                )?;
            }
            self.levels.insert(u.name.clone(), level);
        }
        self.utilities_logged = true;
        for c in &fix.utilities {
            rec.log(
                format!("plots/clearance/{}", entity_part(&c.name)),
                &rerun::Scalars::single(c.clearance_m),
            )?;
        }
        Ok(())
    }
}

/// No teeth this frame: the viewer must not keep showing the last ones as if current.
fn clear_teeth(rec: &RecordingStream) -> anyhow::Result<()> {
    rec.log("world/teeth", &rerun::Clear::recursive())?;
    rec.log("world/stick", &rerun::Clear::flat())?;
    Ok(())
}

fn vec3(p: &[f64; 3]) -> [f32; 3] {
    [p[0] as f32, p[1] as f32, p[2] as f32]
}

pub fn transform(pose: &Isometry3<f64>) -> rerun::Transform3D {
    let t = pose.translation.vector;
    let q = pose.rotation;
    rerun::Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

/// The K_SIGMA ellipsoid of a 3×3 covariance: half-axes along its eigenvectors.
pub fn ellipsoid(covariance: &[[f64; 3]; 3]) -> ([f32; 3], rerun::Quaternion) {
    let c = Matrix3::from_fn(|r, k| covariance[r][k]);
    let eigen = SymmetricEigen::new((c + c.transpose()) / 2.0);
    let mut axes = eigen.eigenvectors;
    if axes.determinant() < 0.0 {
        axes.column_mut(2).neg_mut();
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes));
    let half = eigen
        .eigenvalues
        .map(|l| (K_SIGMA * l.max(0.0).sqrt()) as f32);
    (
        [half[0], half[1], half[2]],
        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

fn jpeg(image: &GrayImage) -> anyhow::Result<rerun::EncodedImage> {
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, JPEG_QUALITY)
        .encode_image(image)?;
    Ok(rerun::EncodedImage::new(bytes).with_media_type(rerun::components::MediaType::jpeg()))
}

fn cut_fill_colour(label: CutFillLabel) -> [u8; 3] {
    match label {
        CutFillLabel::Cut => [235, 110, 40],
        CutFillLabel::Fill => [60, 120, 235],
        CutFillLabel::OnGrade => [60, 200, 80],
    }
}

fn alarm_colour(level: AlarmLevel) -> [u8; 3] {
    match level {
        AlarmLevel::Clear => [60, 200, 80],
        AlarmLevel::Caution => [240, 180, 30],
        AlarmLevel::Stop => [230, 40, 40],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The drawn ellipsoid's axes are the covariance's: R diag(h/3)² Rᵀ gives it back.
    #[test]
    fn ellipsoid_reconstructs_the_covariance() {
        let a = Matrix3::new(0.02, 0.001, -0.003, 0.004, 0.01, 0.002, 0.0, 0.005, 0.03);
        let c = a * a.transpose();
        let rows = [0, 1, 2].map(|r| [c[(r, 0)], c[(r, 1)], c[(r, 2)]]);
        let (half, q) = ellipsoid(&rows);
        let [x, y, z, w] = q.xyzw();
        let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            w as f64, x as f64, y as f64, z as f64,
        ))
        .to_rotation_matrix();
        let s = Matrix3::from_diagonal(&nalgebra::Vector3::from_fn(|i, _| {
            (half[i] as f64 / K_SIGMA).powi(2)
        }));
        let back = r.matrix() * s * r.matrix().transpose();
        assert!((back - c).norm() < 1e-6 * c.norm(), "{back} vs {c}");
    }
}
