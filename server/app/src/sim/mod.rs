//! The simulated excavator the server serves by default (`config/sim-site.toml`): a machine
//! digging the site's trench (`motion`: the dig cycle, a pure function of time), whose cameras'
//! images are *rendered* (`scene`) and go through the real detector and estimator, and whose
//! potentiometer reading carries the site's noise (`source`: [`SimSource`], deterministic in
//! its seed and the frame number). The simulator never hands out poses or corners to the
//! estimator; its truth (pin, bucket angle, teeth, cut/fill) comes beside each frame for tests
//! and the recorder.

// The truth beside each frame and some accessors serve the tests now and the session recorder
// later (issue 6, item 6); the server uses the frames.
#![allow(dead_code)]

pub mod motion;
pub mod scene;
pub mod source;

pub use source::SimSource;

#[cfg(test)]
pub(crate) mod tests {
    use std::time::Instant;

    use nalgebra::{Point3, Vector3};

    use super::*;
    use crate::site::SiteConfig;

    pub(crate) fn sample_site() -> SiteConfig {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim-site.toml");
        SiteConfig::load(&path).unwrap()
    }

    #[test]
    fn sim_stick_marker_stays_in_view_and_facing_the_camera() {
        let site = sample_site();
        let source = SimSource::new(&site, 1, 5.0).unwrap();
        let cam = source.stick_camera();
        assert_eq!(source.camera_names()[cam], "stick");
        let scene = source.scene();
        let model = scene.cameras[cam].model;
        let stick = scene
            .markers
            .iter()
            .find(|m| matches!(m.mount, scene::Mount::Pin(_)))
            .unwrap();
        let (hx, hy) = stick.board.half_extent();
        let margin = 40.0;
        let (mut worst_margin, mut worst_angle, mut best_angle) =
            (f64::INFINITY, 0.0f64, f64::INFINITY);
        let (mut range_lo, mut range_hi) = (f64::INFINITY, 0.0f64);
        let period = source.cycle().period();
        for i in 0..100 {
            let t = period * i as f64 / 100.0;
            let state = source.cycle().state(t);
            let t_world_camera = scene.camera_pose(cam, &state);
            let t_world_marker = stick.mount.world_pose(&state);
            let t_camera_marker = t_world_camera.inverse() * t_world_marker;
            for (x, y) in [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)] {
                let p = t_camera_marker * Point3::new(x, y, 0.0);
                assert!(p.z > 0.0);
                let px = model.project(&p).unwrap();
                let m =
                    px.x.min(px.y)
                        .min(model.width as f64 - 1.0 - px.x)
                        .min(model.height as f64 - 1.0 - px.y);
                worst_margin = worst_margin.min(m);
            }
            // The marker faces the camera: its front (−z) against the line of sight.
            let centre = t_camera_marker * Point3::origin();
            let front = t_camera_marker.rotation * -Vector3::z();
            let angle = front.angle(&-centre.coords);
            worst_angle = worst_angle.max(angle);
            best_angle = best_angle.min(angle);
            range_lo = range_lo.min(centre.coords.norm());
            range_hi = range_hi.max(centre.coords.norm());
            assert!(
                state.stick_pitch.abs() <= 20f64.to_radians(),
                "pitch {}",
                state.stick_pitch
            );
        }
        println!(
            "stick marker over the cycle: nearest the image edge {worst_margin:.0} px, angle \
             to the line of sight {:.1}°–{:.1}°, range {range_lo:.2}–{range_hi:.2} m",
            best_angle.to_degrees(),
            worst_angle.to_degrees()
        );
        assert!(worst_margin > margin, "{worst_margin} px from the edge");
        assert!(worst_angle < 45f64.to_radians());
        // Never head-on either: a single tag seen within a few degrees of frontal has an
        // ill-determined tilt, and the teeth 3 m from it then carry 2–4 cm of σ (measured with
        // the pitch crossing the line of sight), so the stick stays pitched 12–18°.
        assert!(
            best_angle > 10f64.to_radians(),
            "{:.1}°",
            best_angle.to_degrees()
        );
    }

    #[test]
    fn sim_frames_are_deterministic() {
        let site = sample_site();
        let a = SimSource::new(&site, 42, 5.0).unwrap();
        let b = SimSource::new(&site, 42, 5.0)
            .unwrap()
            .with_start_epoch(0.0);
        let start = Instant::now();
        let f1 = a.frame(17).unwrap();
        let elapsed = start.elapsed();
        println!(
            "render time per frame ({} cameras, 1280×960, outdoor): {:.0} ms",
            f1.images.len(),
            elapsed.as_secs_f64() * 1e3
        );
        let f2 = b.frame(17).unwrap();
        let f3 = a.frame(18).unwrap();
        assert_eq!(f1.images.len(), 2);
        for (x, y) in f1.images.iter().zip(&f2.images) {
            assert_eq!(x.as_ref().unwrap().as_raw(), y.as_ref().unwrap().as_raw());
        }
        assert_eq!(f1.reading, f2.reading);
        assert_eq!(f1.truth, f2.truth);
        assert!((f2.time - 17.0 / 5.0).abs() < 1e-12);
        // Another frame: other noise (and another state).
        for (x, y) in f1.images.iter().zip(&f3.images) {
            assert_ne!(x.as_ref().unwrap().as_raw(), y.as_ref().unwrap().as_raw());
        }
        assert_ne!(f1.reading - f1.truth.reading, f3.reading - f3.truth.reading);
        // Another seed: other noise on the same state.
        let c = SimSource::new(&site, 43, 5.0).unwrap();
        let f4 = c.frame(17).unwrap();
        assert_eq!(f4.truth, f1.truth);
        assert_ne!(
            f4.images[0].as_ref().unwrap().as_raw(),
            f1.images[0].as_ref().unwrap().as_raw()
        );
        assert_ne!(f4.reading, f1.reading);
    }

    #[test]
    fn sim_frames_through_the_real_pipeline_give_the_true_cut_fill() {
        use digsight_guidance::fix::{CutFillLabel, ToothName};
        let site = sample_site();
        let rate = 5.0;
        let source = SimSource::new(&site, 7, rate)
            .unwrap()
            .with_start_epoch(1.8e9);
        let mut estimator = crate::estimation::Estimator::new(site.clone()).unwrap();
        // The frame deepest in the over-dig, and five more spread over the cycle.
        let per_cycle = (source.cycle().period() * rate) as u64;
        let over_dig = (0..per_cycle)
            .min_by(|&a, &b| {
                let depth = |n| source.state(n).commanded.map_or(f64::INFINITY, |c| c.depth);
                depth(a).total_cmp(&depth(b))
            })
            .unwrap();
        let mut frames: Vec<u64> = [1.2, 3.5, 4.6, 6.2, 10.4]
            .iter()
            .map(|t| (t * rate) as u64)
            .collect();
        frames.push(over_dig);
        let mut worst: f64 = 0.0;
        for n in frames {
            let frame = source.frame(n).unwrap();
            let start = Instant::now();
            let result = estimator
                .estimate(n, &frame.images, Some(frame.reading), frame.time)
                .unwrap();
            let took = start.elapsed().as_secs_f64();
            let fix = result.fix.expect("a site with [bucket] gives a fix");
            let centre = fix
                .cut_fill
                .iter()
                .find(|c| c.tooth == ToothName::Centre)
                .unwrap_or_else(|| panic!("frame {n}: no centre cut/fill ({:?})", fix.reasons));
            let truth = frame.truth.cut_fill[1];
            let err = centre.delta_m - truth;
            println!(
                "frame {n:3} ({:?}, {:4.1} s): centre Δ true {:+.4} m, estimated {:+.4} ± {:.4} m \
                 {:?}, error {:+.4} m = {:+.2}σ; {} observations, rms {:.3} px, estimate {:.0} ms",
                frame.truth.phase,
                n as f64 / rate,
                truth,
                centre.delta_m,
                centre.sigma_m,
                centre.label,
                err,
                err / centre.sigma_m,
                result.observations,
                result.rms_reprojection_px.unwrap_or(f64::NAN),
                took * 1e3
            );
            println!(
                "    true Δ left/centre/right {:+.3} {:+.3} {:+.3} m",
                frame.truth.cut_fill[0], frame.truth.cut_fill[1], frame.truth.cut_fill[2]
            );
            assert_eq!(result.status, "ok");
            assert!(err.abs() < 3.0 * centre.sigma_m && err.abs() < 0.03);
            if n == over_dig {
                assert!((truth + 0.04).abs() < 1e-3, "the over-dig is 4 cm: {truth}");
                assert_eq!(centre.label, CutFillLabel::Fill);
            }
            worst = worst.max((err / centre.sigma_m).abs());
        }
        println!("worst centre-tooth error {worst:.2}σ");
    }
}

/// Studies behind the cycle's choices, run on demand (`cargo test --release -p digsight --bin
/// digsight sim::studies -- --ignored --nocapture`): the centre tooth's σ and error along the
/// cycle with the marker's angle to the line of sight, and the render time by setting.
#[cfg(test)]
mod studies {
    use nalgebra::{Point3, Vector3};

    use super::*;

    #[test]
    #[ignore]
    fn sim_scan_sigma_along_the_cycle() {
        let site = tests::sample_site();
        let source = SimSource::new(&site, 3, 5.0).unwrap();
        let mut estimator = crate::estimation::Estimator::new(site.clone()).unwrap();
        let cam = source.stick_camera();
        let scene = source.scene();
        let stick = scene
            .markers
            .iter()
            .find(|m| matches!(m.mount, scene::Mount::Pin(_)))
            .unwrap();
        for n in (0..60).step_by(2) {
            let state = source.state(n);
            let tc = scene.camera_pose(cam, &state).inverse() * stick.mount.world_pose(&state);
            let centre = tc * Point3::origin();
            let front = tc.rotation * -Vector3::z();
            let angle = front.angle(&-centre.coords).to_degrees();
            let frame = source.frame(n).unwrap();
            let r = estimator
                .estimate(n, &frame.images, Some(frame.reading), frame.time)
                .unwrap();
            let fix = r.fix.unwrap();
            let c = fix
                .cut_fill
                .iter()
                .find(|c| c.tooth == digsight_guidance::fix::ToothName::Centre);
            println!(
                "n {n:3} {:?} pitch {:+5.1} angle {angle:5.1} range {:5.2} theta {:.3} err {:?} sigma {:?}",
                state.phase,
                state.stick_pitch.to_degrees(),
                centre.coords.norm(),
                state.bucket_angle,
                c.map(|c| c.delta_m - frame.truth.cut_fill[1]),
                c.map(|c| c.sigma_m)
            );
        }
    }

    #[test]
    #[ignore]
    fn sim_render_time_by_setting() {
        use digsight_vision::render::{RenderSettings, render};
        let site = tests::sample_site();
        let source = SimSource::new(&site, 3, 5.0).unwrap();
        let state = source.state(30);
        let scene = source.scene().scene(&state, |_| false);
        let cam = source.scene().cameras[source.stick_camera()].model;
        let pose = source.scene().camera_pose(source.stick_camera(), &state);
        let variants = [
            ("outdoor", RenderSettings::outdoor(1)),
            (
                "outdoor, supersampling 2",
                RenderSettings {
                    supersampling: 2,
                    ..RenderSettings::outdoor(1)
                },
            ),
            (
                "outdoor, no clutter",
                RenderSettings {
                    clutter: false,
                    ..RenderSettings::outdoor(1)
                },
            ),
            (
                "outdoor, no JPEG",
                RenderSettings {
                    jpeg_quality: None,
                    ..RenderSettings::outdoor(1)
                },
            ),
            (
                "outdoor, no defocus",
                RenderSettings {
                    defocus_sigma_px: 0.0,
                    ..RenderSettings::outdoor(1)
                },
            ),
        ];
        for (name, settings) in variants {
            let start = std::time::Instant::now();
            for _ in 0..3 {
                render(&cam, &pose, &scene, &settings).unwrap();
            }
            println!(
                "{name}: {:.0} ms per camera",
                start.elapsed().as_secs_f64() / 3.0 * 1e3
            );
        }
    }
}
