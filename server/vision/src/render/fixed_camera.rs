//! A camera that stays where it is, watching markers of which only some move: the simulated
//! excavator's cab cameras, which see the jobsite's benchmark board still and the stick's marker
//! swing. [`render`](super::render) casts sixteen rays a pixel over every plate and blurs the
//! whole frame each time (225–450 ms for the simulator's two cameras on two cores); here the
//! fixed part of the picture goes through the lens once, and each frame casts rays only over the
//! moving plates, blurs only as far as their light spreads, and adds the sensor's noise and the
//! encoder afresh. Before the sensor the frame is the one `render` makes with the same seed, to
//! the bit (tested below).

use image::GrayImage;
use nalgebra::Isometry3;

use super::{
    BoardRaster, PlacedMarker, RenderError, RenderSettings, Rendered, Scene, draw_boards, effects,
    rasters, through_the_lens, truth,
};
use crate::camera::CameraModel;

/// A camera fixed in the world, with the markers that do not move rendered once.
pub struct FixedCamera {
    camera: CameraModel,
    t_world_camera: Isometry3<f64>,
    settings: RenderSettings,
    fixed: Vec<PlacedMarker>,
    rasters: Vec<BoardRaster>,
    /// The background's light alone: what rays that miss every plate see.
    background: Vec<f32>,
    /// The fixed scene through the lens, the starting point of every frame.
    optics: Vec<f32>,
}

impl std::fmt::Debug for FixedCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FixedCamera")
            .field("camera", &self.camera)
            .field("fixed_markers", &self.fixed.len())
            .finish_non_exhaustive()
    }
}

impl FixedCamera {
    /// The camera at `t_world_camera` with the `fixed` markers, rendered with `settings` (its
    /// seed jitters the fixed plates' rays; each frame's own seed does the rest).
    pub fn new(
        camera: &CameraModel,
        t_world_camera: &Isometry3<f64>,
        fixed: &Scene,
        settings: &RenderSettings,
    ) -> Result<Self, RenderError> {
        let lit = through_the_lens(camera, t_world_camera, &fixed.markers, settings)?;
        Ok(FixedCamera {
            camera: *camera,
            t_world_camera: *t_world_camera,
            settings: settings.clone(),
            fixed: fixed.markers.clone(),
            rasters: lit.rasters,
            background: lit.background,
            optics: lit.optics,
        })
    }

    /// The light on the sensor (after the lens, before the sensor's response and noise) with
    /// the `moving` markers where they are now, their rays jittered by `seed`.
    pub fn linear(&self, moving: &Scene, seed: u64) -> Result<Vec<f32>, RenderError> {
        let mut out = self.optics.clone();
        let first = self.fixed.len();
        let moving = rasters(
            &self.camera,
            &self.t_world_camera,
            &moving.markers,
            &self.settings,
            first,
        )?;
        let Some(plates) = moving
            .iter()
            .filter_map(BoardRaster::window)
            .reduce(|a, b| a.union(&b))
        else {
            return Ok(out);
        };
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        let reach = effects::optics_reach(&self.settings);
        // The frame differs from the fixed one where the moving plates' light reaches; that
        // light depends on the scene a reach further out, drawn again there with every plate
        // that covers it (a fixed plate may hide a moving one, or be hidden by it).
        let changed = plates.grown(reach, w, h);
        let source = changed.grown(reach, w, h);
        let mut boards: Vec<&BoardRaster> = self
            .rasters
            .iter()
            .filter(|b| b.window().is_some_and(|p| p.overlaps(&source)))
            .collect();
        boards.extend(moving.iter());
        let mut radiance = Vec::with_capacity(source.width() * source.height());
        for v in source.v0..source.v1 {
            radiance.extend_from_slice(&self.background[v * w + source.u0..v * w + source.u1]);
        }
        draw_boards(
            &self.camera,
            &boards,
            self.settings.supersampling,
            seed,
            &mut radiance,
            source,
        );
        let light = effects::optics(
            radiance,
            source.width(),
            source.height(),
            (source.u0, w),
            &self.settings,
        );
        for v in changed.v0..changed.v1 {
            let row = (v - source.v0) * source.width();
            let from = row + changed.u0 - source.u0;
            out[v * w + changed.u0..v * w + changed.u1]
                .copy_from_slice(&light[from..from + changed.width()]);
        }
        Ok(out)
    }

    /// The camera's image with the `moving` markers where they are now: [`FixedCamera::linear`]
    /// through the sensor (noise drawn from `seed`) and the encoder, with the truth of every
    /// tag, the fixed markers' first.
    pub fn render(&self, moving: &Scene, seed: u64) -> Result<Rendered, RenderError> {
        let linear = self.linear(moving, seed)?;
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        let image = effects::expose_rows(&linear, w, h, &self.settings, seed)?;
        let scene = Scene {
            markers: self.fixed.iter().chain(&moving.markers).cloned().collect(),
        };
        Ok(Rendered {
            image,
            truth: truth(&self.camera, &self.t_world_camera, &scene),
        })
    }

    /// Only the image of [`FixedCamera::render`].
    pub fn image(&self, moving: &Scene, seed: u64) -> Result<GrayImage, RenderError> {
        let linear = self.linear(moving, seed)?;
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        effects::expose_rows(&linear, w, h, &self.settings, seed)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Point3;

    use super::*;
    use crate::family::TagFamily;
    use crate::marker::MarkerBoard;
    use crate::render::placement::{facing, look_at};

    fn marker(id: u32, at: Point3<f64>, eye: Point3<f64>) -> PlacedMarker {
        PlacedMarker {
            board: MarkerBoard::single(TagFamily::Tag36h11, id, 0.3),
            pose: facing(at, eye).unwrap(),
        }
    }

    /// The whole frame as `render` makes it, before the sensor.
    fn linear_of_render(
        camera: &CameraModel,
        pose: &Isometry3<f64>,
        scene: &Scene,
        settings: &RenderSettings,
    ) -> Vec<f32> {
        through_the_lens(camera, pose, &scene.markers, settings)
            .unwrap()
            .optics
    }

    #[test]
    fn fixed_camera_frame_is_the_full_render_before_the_sensor() {
        let mut camera = CameraModel::pinhole(320, 240, 300.0, 300.0, 159.5, 119.5);
        camera.distortion.k1 = -0.1;
        let eye = Point3::new(0.0, 0.0, 0.0);
        let pose = look_at(eye, Point3::new(0.0, 5.0, 0.0)).unwrap();
        let fixed = Scene {
            markers: vec![marker(1, Point3::new(-0.6, 5.0, 0.0), eye)],
        };
        let settings = RenderSettings {
            motion_blur_px: 1.5,
            ..RenderSettings::outdoor(11)
        };
        let view = FixedCamera::new(&camera, &pose, &fixed, &settings).unwrap();
        // A moving tag clear of the fixed one, one in front of it (hiding part of it), one at
        // the image's edge, and none.
        for (at, label) in [
            (Point3::new(0.5, 4.0, 0.2), "apart"),
            (Point3::new(-0.5, 4.0, 0.0), "in front of the fixed tag"),
            (Point3::new(2.1, 4.0, -1.5), "cut by the image's edge"),
        ] {
            let moving = Scene {
                markers: vec![marker(2, at, eye)],
            };
            let plate = rasters(&camera, &pose, &moving.markers, &settings, 0).unwrap()[0]
                .window()
                .unwrap();
            let fixed_plate = view.rasters[0].window().unwrap();
            match label {
                "apart" => assert!(!plate.grown(8, 320, 240).overlaps(&fixed_plate)),
                "cut by the image's edge" => assert!(plate.u1 == 320 && plate.v1 == 240),
                _ => assert!(plate.overlaps(&fixed_plate)),
            }
            let mut whole = fixed.clone();
            whole.markers.extend(moving.markers.clone());
            let expected = linear_of_render(&camera, &pose, &whole, &settings);
            let got = view.linear(&moving, settings.seed).unwrap();
            assert!(
                expected == got,
                "{label}: {} pixels differ",
                expected.iter().zip(&got).filter(|(a, b)| a != b).count()
            );
        }
        let nothing = view.linear(&Scene::default(), settings.seed).unwrap();
        assert!(nothing == linear_of_render(&camera, &pose, &fixed, &settings));
    }

    #[test]
    fn fixed_camera_adds_fresh_sensor_noise_of_the_settings_sigma() {
        let camera = CameraModel::pinhole(320, 240, 300.0, 300.0, 159.5, 119.5);
        let pose = look_at(Point3::origin(), Point3::new(0.0, 5.0, 0.0)).unwrap();
        let settings = RenderSettings {
            read_noise: 6.0,
            ..RenderSettings::clean()
        };
        let view = FixedCamera::new(&camera, &pose, &Scene::default(), &settings).unwrap();
        let (a, b) = (
            view.image(&Scene::default(), 1).unwrap(),
            view.image(&Scene::default(), 2).unwrap(),
        );
        assert_eq!(
            a,
            view.image(&Scene::default(), 1).unwrap(),
            "one seed, one frame"
        );
        // The even background, 0.35 of full scale: a − b has twice the noise's variance.
        let n = a.len() as f64;
        let d: Vec<f64> = a
            .iter()
            .zip(b.iter())
            .map(|(&x, &y)| x as f64 - y as f64)
            .collect();
        let mean_a = a.iter().map(|&x| x as f64).sum::<f64>() / n;
        let mean_d = d.iter().sum::<f64>() / n;
        let sd = (d.iter().map(|x| (x - mean_d).powi(2)).sum::<f64>() / n / 2.0).sqrt();
        assert!((mean_a - 0.35 * 255.0).abs() < 0.1, "mean {mean_a}");
        // 76 800 pixels: the σ of σ's estimate is 0.4 %; quantisation adds 1/12 grey level².
        let expected = (36.0f64 + 1.0 / 12.0).sqrt();
        assert!(
            (sd / expected - 1.0).abs() < 0.02,
            "σ {sd}, expected {expected}"
        );
        // Neighbouring rows draw from their own generators: no correlation between them.
        let w = camera.width as usize;
        let rho = (0..d.len() - w).map(|i| d[i] * d[i + w]).sum::<f64>()
            / d.iter().map(|x| x * x).sum::<f64>();
        assert!(rho.abs() < 0.02, "row correlation {rho}");
    }
}
