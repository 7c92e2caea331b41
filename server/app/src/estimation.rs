//! One frame through the estimator: each camera's image → AprilTag detection → edge refinement →
//! the network's bundle adjustment → positions and covariances of the bodies and points. The
//! offline `estimate` command and (later) the live server share it.

use digsight_guidance::fix::{Fix, Reason, ReasonCode, ToothName};
use digsight_network::{Frame, Loss, NodeId, Solution, SolveSettings, solve};
use digsight_vision::{
    CameraModel, Detection, Detector, FitMemory, RefineSettings, Tracker, TrackerStats,
    refine_detections, refine_detections_from,
};
use image::GrayImage;
use rayon::prelude::*;
use serde::Serialize;

use crate::guidance_pipeline::{Guidance, cut_off_reason};
use crate::layout::Layout;
use crate::site::SiteConfig;

/// What the estimator says about one frame: DESIGN.md's offline contract.
#[derive(Debug, Clone, Serialize)]
pub struct FrameResult {
    pub frame: u64,
    /// "ok", or the reason there is no estimate.
    pub status: String,
    pub bodies: Vec<PositionReport>,
    pub points: Vec<PositionReport>,
    /// RMS reprojection error of the inlier corners, pixels.
    pub rms_reprojection_px: Option<f64>,
    pub observations: usize,
    pub rejected: Vec<RejectedReport>,
    /// Bodies no path from the world reached this frame.
    pub unobserved: Vec<String>,
    /// Tags seen that no marker of the site carries.
    pub ignored_tags: Vec<String>,
    /// Detections whose edge refinement failed (their AprilTag corners were used).
    pub unrefined: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bucket_stroke_m: Option<f64>,
    /// The guidance result (README "The Fix"), when the site has a `[bucket]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fix: Option<Fix>,
    /// T_world_node of every node the solve placed (cameras, markers, bodies): for the
    /// visualiser, not part of the offline contract.
    #[serde(skip)]
    pub poses: Vec<(NodeId, nalgebra::Isometry3<f64>)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PositionReport {
    pub name: String,
    /// World position, metres.
    pub position: [f64; 3],
    /// 3×3 world position covariance, m², rows.
    pub covariance: [[f64; 3]; 3],
    /// The calibration's part of `covariance` (the rest is the image noise's), when the
    /// estimator includes it (`estimator.calibration_covariance`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration_covariance: Option<[[f64; 3]; 3]>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RejectedReport {
    pub camera: String,
    pub marker: String,
    pub tag_id: u32,
    pub chi2: f64,
}

/// One camera's refined detections and a line for every tag whose refinement failed; None when
/// the camera had no image.
pub type CameraDetections = Option<(Vec<Detection>, Vec<String>)>;

/// The per-camera detectors and the solver, set up once from the site configuration.
pub struct Estimator {
    pub layout: Layout,
    detectors: Vec<Detector>,
    /// One per camera, beside its detector: where its tags were, for the next frame's search.
    trackers: Vec<Tracker>,
    /// One per camera: where its tags' edge fits ended, for the next frame's of a sequence.
    fits: Vec<FitMemory>,
    /// The estimator's own threads. Why not rayon's global pool: the simulator renders on it,
    /// and a thread of a shared pool that waits for its part of a frame's refinement steals
    /// whatever else is queued — a whole camera's render — so a Fix waited for the next frame's
    /// picture and went stale under load.
    pool: rayon::ThreadPool,
    site: SiteConfig,
    solve: SolveSettings,
    guidance: Option<Guidance>,
}

impl Estimator {
    pub fn new(site: SiteConfig) -> anyhow::Result<Self> {
        let layout = Layout::build(&site)?;
        let detectors = layout
            .cameras
            .iter()
            .map(|_| Detector::new(site.detector.clone()))
            .collect::<Result<Vec<_>, _>>()?;
        let trackers = layout
            .cameras
            .iter()
            .map(|_| Tracker::new(site.tracking.clone()))
            .collect::<Result<Vec<_>, _>>()?;
        let fits = vec![FitMemory::default(); layout.cameras.len()];
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(std::thread::available_parallelism().map_or(2, |n| n.get()))
            .thread_name(|i| format!("estimator-{i}"))
            .build()
            .map_err(|e| anyhow::anyhow!("the estimator's threads: {e}"))?;
        let e = &site.estimator;
        let loss = match e.robust_loss.as_str() {
            "cauchy" => Loss::Cauchy {
                k: digsight_network::DEFAULT_HUBER_K,
            },
            _ => Loss::default(),
        };
        let solve = SolveSettings {
            sigma_u_px: e.sigma_u_px,
            gate_probability: e.gate_probability,
            loss,
            calibration_covariance: e.calibration_covariance,
            ..SolveSettings::default()
        };
        let pin_body = site
            .bucket
            .as_ref()
            .and_then(|b| layout.network.find(&b.body).ok());
        let guidance = Guidance::new(&site, pin_body)?;
        Ok(Estimator {
            layout,
            detectors,
            trackers,
            fits,
            pool,
            site,
            solve,
            guidance,
        })
    }

    /// Switches the design the teeth are graded against (the site must have a `[bucket]`).
    pub fn set_design(&mut self, design: digsight_guidance::design::Design) -> anyhow::Result<()> {
        let guidance = self.guidance.as_mut().ok_or_else(|| {
            anyhow::anyhow!("the site has no [bucket]: there is nothing to grade")
        })?;
        guidance.set_design(design);
        Ok(())
    }

    /// Detects and refines every camera's tags, each image searched whole, the cameras in
    /// parallel on the estimator's own pool (their detectors are independent; its threads live as
    /// long as the estimator, so a frame spawns none); `None` for a camera without an image.
    pub(crate) fn detect_all(
        &mut self,
        images: &[Option<GrayImage>],
    ) -> anyhow::Result<Vec<CameraDetections>> {
        self.detect_each(images, None)
    }

    /// [`Estimator::detect_all`] for the frame captured at `time` (s) of a sequence: each
    /// camera's tracker searches around its tags when it can (`[tracking]`; the same frame
    /// through a full search whenever a tracked tag is missing, and one at least every
    /// `max_search_gap_s`).
    pub(crate) fn detect_all_at(
        &mut self,
        images: &[Option<GrayImage>],
        time: f64,
    ) -> anyhow::Result<Vec<CameraDetections>> {
        self.detect_each(images, Some(time))
    }

    fn detect_each(
        &mut self,
        images: &[Option<GrayImage>],
        time: Option<f64>,
    ) -> anyhow::Result<Vec<CameraDetections>> {
        let refine = self
            .site
            .refine
            .enabled
            .then_some(&self.site.refine.settings);
        let net = &self.layout.network;
        let (detectors, trackers, fits, cameras) = (
            &mut self.detectors,
            &mut self.trackers,
            &mut self.fits,
            &self.layout.cameras,
        );
        self.pool.install(|| {
            detectors
                .par_iter_mut()
                .zip(trackers.par_iter_mut())
                .zip(fits.par_iter_mut())
                .zip(cameras.par_iter())
                .zip(images.par_iter())
                .map(
                    |((((detector, tracker), fits), (name, node)), image)| -> anyhow::Result<_> {
                        let Some(image) = image else { return Ok(None) };
                        let model = net
                            .camera(*node)
                            .copied()
                            .ok_or_else(|| anyhow::anyhow!("camera node {name} without a model"))?;
                        // A frame on its own starts its fits from the image alone, so that it
                        // gives the same corners whatever came before it.
                        let (detections, fits) = match time {
                            Some(t) => (tracker.detect(detector, image, t)?, Some(fits)),
                            None => (detector.detect(image)?, None),
                        };
                        Ok(Some(refine_camera(
                            &model, name, image, detections, refine, fits,
                        )))
                    },
                )
                .collect()
        })
    }

    /// What each camera's tracker has done so far, in the site's camera order.
    pub fn tracking_stats(&self) -> Vec<TrackerStats> {
        self.trackers.iter().map(Tracker::stats).collect()
    }

    /// Forgets every tracked tag (a sequence starts again): the next frame is searched whole.
    pub fn reset_tracking(&mut self) {
        self.trackers.iter_mut().for_each(Tracker::reset);
        self.fits.iter_mut().for_each(FitMemory::clear);
    }

    /// Detects and refines every camera's tags and gathers them into the network's frame; also
    /// a line for every tag whose refinement failed.
    fn observe(&mut self, images: &[Option<GrayImage>]) -> anyhow::Result<(Frame, Vec<String>)> {
        let seen = self.detect_all(images)?;
        self.frame_of(&seen)
    }

    /// The network's frame from every camera's refined detections (None: no image).
    fn frame_of(&self, seen: &[CameraDetections]) -> anyhow::Result<(Frame, Vec<String>)> {
        // A recorded frame of another site (found by fuzzing the replay: it indexed past the
        // cameras).
        if seen.len() != self.layout.cameras.len() {
            anyhow::bail!(
                "{} cameras' detections, but the site has {} cameras ({})",
                seen.len(),
                self.layout.cameras.len(),
                self.layout
                    .cameras
                    .iter()
                    .map(|(name, _)| name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let mut observations = Frame::new();
        let mut unrefined = Vec::new();
        for (i, found) in seen.iter().enumerate() {
            let Some((detections, failed)) = found else {
                continue;
            };
            unrefined.extend(failed.iter().cloned());
            observations.add_detections(
                &self.layout.network,
                self.layout.cameras[i].1,
                detections,
            )?;
        }
        Ok((observations, unrefined))
    }

    /// The network's solution for one frame, for callers that need more than the report (the
    /// stick calibration needs the marker's pose covariance); None if no marker was seen.
    pub fn solve_images(
        &mut self,
        images: &[Option<GrayImage>],
    ) -> anyhow::Result<Option<Solution>> {
        let (observations, _) = self.observe(images)?;
        if observations.is_empty() {
            return Ok(None);
        }
        Ok(Some(solve(
            &self.layout.network,
            &observations,
            &self.solve,
        )?))
    }

    /// Estimates one frame from the images of the cameras that have one (`None`: no image).
    /// `reading` is the potentiometer's for this frame, `time` its capture time (s since the
    /// Unix epoch), both for the guidance. Frames are a sequence in capture order: the tag
    /// trackers search around the last frame's tags (a time not after the last one starts the
    /// tracking again with a full search).
    pub fn estimate(
        &mut self,
        frame: u64,
        images: &[Option<GrayImage>],
        reading: Option<f64>,
        time: f64,
    ) -> anyhow::Result<FrameResult> {
        let seen = self.detect_all_at(images, time)?;
        self.estimate_detections(frame, &seen, reading, time)
    }

    /// [`Estimator::estimate`] from every camera's refined detections instead of its image:
    /// what the live pipeline records, and what a replay feeds back (the same detections give
    /// the same Fix, bit for bit).
    pub fn estimate_detections(
        &mut self,
        frame: u64,
        seen: &[CameraDetections],
        reading: Option<f64>,
        time: f64,
    ) -> anyhow::Result<FrameResult> {
        let (observations, unrefined) = self.frame_of(seen)?;
        let down: Vec<String> = seen
            .iter()
            .zip(&self.layout.cameras)
            .filter(|(found, _)| found.is_none())
            .map(|(_, (name, _))| name.clone())
            .collect();
        let net = &self.layout.network;
        let name = |id: NodeId| net.node(id).map(|n| n.name.clone()).unwrap_or_default();
        let mut result = FrameResult {
            frame,
            status: "ok".into(),
            bodies: Vec::new(),
            points: Vec::new(),
            rms_reprojection_px: None,
            observations: observations.observations().len(),
            rejected: Vec::new(),
            unobserved: Vec::new(),
            ignored_tags: observations
                .ignored()
                .iter()
                .map(|d| format!("{} {} {}", name(d.camera), d.family, d.id))
                .collect(),
            unrefined,
            bucket_stroke_m: reading,
            fix: None,
            poses: Vec::new(),
        };
        if observations.is_empty() {
            result.status = "no_markers_seen".into();
            result.fix = self
                .guidance
                .as_mut()
                .map(|g| g.fix(time, frame, net, None, reading, &down));
            return Ok(result);
        }
        let solution = match solve(net, &observations, &self.solve) {
            Ok(s) => s,
            Err(e) => {
                result.status = format!("solve_failed: {e}");
                result.fix = self.guidance.as_mut().map(|g| {
                    let mut fix = g.fix(time, frame, net, None, reading, &down);
                    // Markers were seen; the solve refused them: say that, not "not seen".
                    fix.reasons[0] = Reason::new(ReasonCode::SolveRejected, e.to_string());
                    fix
                });
                return Ok(result);
            }
        };
        result.rms_reprojection_px = Some(solution.rms_px());
        result.rejected = solution
            .rejected()
            .iter()
            .map(|r| RejectedReport {
                camera: name(r.camera),
                marker: name(r.marker),
                tag_id: r.tag_id,
                chi2: r.chi2,
            })
            .collect();
        result.unobserved = solution.unobserved().iter().map(|&n| name(n)).collect();
        result.poses = net
            .nodes()
            .filter_map(|(id, _)| Some((id, solution.estimate().pose(id)?)))
            .collect();
        let origin = nalgebra::Point3::origin();
        for (body, id) in &self.layout.bodies {
            if let Some(report) = position_report(body, solution.estimate(), *id, &origin) {
                result.bodies.push(report);
            }
        }
        for p in &self.layout.points {
            if let Some(report) = position_report(&p.name, solution.estimate(), p.node, &p.position)
            {
                result.points.push(report);
            }
        }
        let missing: Vec<(&str, NodeId)> = self
            .layout
            .bodies
            .iter()
            .filter(|(b, _)| !result.bodies.iter().any(|r| &r.name == b))
            .map(|(b, id)| (b.as_str(), *id))
            .collect();
        if !missing.is_empty() {
            result.status = missing_status(net, &solution, &missing);
        }
        if let Some(g) = self.guidance.as_mut() {
            let fix = g.fix(time, frame, net, Some(&solution), reading, &down);
            if let Some(teeth) = &fix.teeth {
                for tooth in ToothName::ALL {
                    let t = teeth.get(tooth);
                    result.points.push(PositionReport {
                        name: format!("tooth-{}", tooth.name()),
                        position: t.position,
                        covariance: t.covariance,
                        calibration_covariance: None,
                    });
                }
            }
            result.fix = Some(fix);
        }
        Ok(result)
    }
}

/// The status of a frame that left bodies without an estimate: `solve_rejected: …` for those
/// the χ² gate cut off from the world (naming the rejected tags and their χ²), then
/// `not_observed: …` for those nothing linked to the world.
fn missing_status(
    net: &digsight_network::Network,
    solution: &Solution,
    missing: &[(&str, NodeId)],
) -> String {
    let (cut, unseen): (Vec<_>, Vec<_>) = missing
        .iter()
        .copied()
        .partition(|(_, id)| !solution.cut_off_by(*id).is_empty());
    let mut parts = Vec::new();
    if let Some(why) = cut_off_reason(net, solution, &cut) {
        parts.push(format!("solve_rejected: {why}"));
    }
    if !unseen.is_empty() {
        let names: Vec<&str> = unseen.iter().map(|(b, _)| *b).collect();
        parts.push(format!("not_observed: {}", names.join(", ")));
    }
    parts.join("; ")
}

/// One camera's detections, refined (see `refine_detections` for what is kept), in a sequence
/// from where `fits` says its tags' last fits ended, and a line for every tag not refined.
fn refine_camera(
    model: &CameraModel,
    name: &str,
    image: &GrayImage,
    mut detections: Vec<Detection>,
    refine: Option<&RefineSettings>,
    fits: Option<&mut FitMemory>,
) -> (Vec<Detection>, Vec<String>) {
    let Some(settings) = refine else {
        return (detections, Vec::new());
    };
    let not_refined = match fits {
        Some(fits) => refine_detections_from(image, model, &mut detections, settings, fits),
        None => refine_detections(image, model, &mut detections, settings),
    };
    let not_refined = not_refined
        .into_iter()
        .map(|n| {
            let fate = if n.dropped { "dropped" } else { "unrefined" };
            format!("{name} {} {} {fate}: {}", n.family, n.id, n.error)
        })
        .collect();
    (detections, not_refined)
}

fn position_report(
    name: &str,
    estimate: &digsight_network::Estimate,
    node: NodeId,
    point: &nalgebra::Point3<f64>,
) -> Option<PositionReport> {
    let parts = estimate.point_parts(node, point)?;
    let rows = |c: &nalgebra::Matrix3<f64>| [0, 1, 2].map(|r| [c[(r, 0)], c[(r, 1)], c[(r, 2)]]);
    let p = parts.position;
    Some(PositionReport {
        name: name.to_string(),
        position: [p.x, p.y, p.z],
        covariance: rows(&parts.covariance),
        calibration_covariance: (estimate.calibration_parameters() > 0)
            .then(|| rows(&parts.calibration)),
    })
}
