//! What the simulated cameras see: the site's markers where the machine's state puts them, and
//! each camera where its body is. World-fixed markers stand at their surveyed poses, the markers
//! on the dipper at `T_world_pin · T_pin_marker`, those on the cab at `T_world_cab · T_cab_marker`;
//! a camera on the cab is at `T_world_cab · T_cab_camera`. Rendering gives only images.

use anyhow::{Context, anyhow, bail};
use digsight_vision::CameraModel;
use digsight_vision::render::fixed_camera::FixedCamera;
use digsight_vision::render::{PlacedMarker, RenderSettings, Scene, render};
use image::GrayImage;
use nalgebra::Isometry3;

use super::motion::MachineState;
use crate::site::{SiteConfig, WORLD};

/// Where a camera or marker is fixed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mount {
    /// The world, or a body with a known world pose: this pose.
    Fixed(Isometry3<f64>),
    /// The cab: `T_world_cab · pose`.
    Cab(Isometry3<f64>),
    /// The dipper (the bucket-pin frame): `T_world_pin · pose`.
    Pin(Isometry3<f64>),
}

impl Mount {
    pub fn world_pose(&self, state: &MachineState) -> Isometry3<f64> {
        match self {
            Mount::Fixed(p) => *p,
            Mount::Cab(p) => state.t_world_cab * p,
            Mount::Pin(p) => state.t_world_pin * p,
        }
    }
}

#[derive(Debug, Clone)]
pub struct SimCamera {
    pub name: String,
    pub model: CameraModel,
    pub mount: Mount,
}

#[derive(Debug, Clone)]
pub struct SimMarker {
    pub name: String,
    pub board: digsight_vision::MarkerBoard,
    pub mount: Mount,
}

/// The site's cameras and markers, mounted on the world, the cab or the dipper.
#[derive(Debug, Clone)]
pub struct SimScene {
    pub cameras: Vec<SimCamera>,
    pub markers: Vec<SimMarker>,
}

impl SimScene {
    /// `cab` and `dipper` name the site's bodies the machine moves.
    pub fn new(site: &SiteConfig, cab: &str, dipper: &str) -> anyhow::Result<SimScene> {
        let file = site.path.display();
        let mount = |body: &str, pose: Isometry3<f64>, what: &str| -> anyhow::Result<Mount> {
            if body == WORLD {
                return Ok(Mount::Fixed(pose));
            }
            if body == dipper {
                return Ok(Mount::Pin(pose));
            }
            if body == cab {
                return Ok(Mount::Cab(pose));
            }
            let i = site
                .bodies
                .iter()
                .position(|b| b.name == body)
                .ok_or_else(|| anyhow!("{file}: {what}: body {body:?} is not defined"))?;
            match (
                &site.resolved.bodies.get(i).copied().flatten(),
                &site.bodies[i].parent,
            ) {
                (Some(p), parent) if parent == WORLD => Ok(Mount::Fixed(p.pose * pose)),
                _ => bail!(
                    "{file}: {what}: the simulator moves only the cab ({cab:?}) and the dipper \
                     ({dipper:?}); body {body:?} needs a pose in the world"
                ),
            }
        };
        let cameras = site
            .cameras
            .iter()
            .zip(&site.resolved.cameras)
            .map(|(c, r)| {
                Ok(SimCamera {
                    name: c.name.clone(),
                    model: r.model,
                    mount: mount(
                        &c.body,
                        r.placement.pose,
                        &format!("cameras ({:?}).body", c.name),
                    )?,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let markers = site
            .markers
            .iter()
            .zip(&site.resolved.markers)
            .map(|(m, r)| {
                Ok(SimMarker {
                    name: m.name.clone(),
                    board: site.board(m),
                    mount: mount(&m.body, r.pose, &format!("markers ({:?}).body", m.name))?,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(SimScene { cameras, markers })
    }

    /// Every marker placed in the world for this state, but those `hidden` says are covered.
    pub fn scene(&self, state: &MachineState, hidden: impl Fn(&str) -> bool) -> Scene {
        self.placed(state, |m| !hidden(&m.name))
    }

    /// Every marker that moves with the dipper placed for this state, but those `hidden` says
    /// are covered: what a [`FixedCamera`] draws each frame.
    pub fn moving(&self, state: &MachineState, hidden: impl Fn(&str) -> bool) -> Scene {
        self.placed(state, |m| {
            matches!(m.mount, Mount::Pin(_)) && !hidden(&m.name)
        })
    }

    fn placed(&self, state: &MachineState, keep: impl Fn(&SimMarker) -> bool) -> Scene {
        Scene {
            markers: self
                .markers
                .iter()
                .filter(|m| keep(m))
                .map(|m| PlacedMarker {
                    board: m.board.clone(),
                    pose: m.mount.world_pose(state),
                })
                .collect(),
        }
    }

    /// Whether marker `name` stands still: fixed in the world or on the cab, which the dig
    /// cycle does not move.
    pub fn is_fixed(&self, name: &str) -> bool {
        self.markers
            .iter()
            .any(|m| m.name == name && !matches!(m.mount, Mount::Pin(_)))
    }

    /// Camera `i` with the markers that stand still rendered once (outdoor settings, their rays
    /// jittered by `seed`), when the camera stands still too: on the world or the cab, not the
    /// dipper.
    pub fn fixed_view(
        &self,
        i: usize,
        state: &MachineState,
        seed: u64,
    ) -> anyhow::Result<Option<FixedCamera>> {
        let camera = &self.cameras[i];
        if matches!(camera.mount, Mount::Pin(_)) {
            return Ok(None);
        }
        let fixed = self.placed(state, |m| !matches!(m.mount, Mount::Pin(_)));
        FixedCamera::new(
            &camera.model,
            &self.camera_pose(i, state),
            &fixed,
            &Self::settings(i, seed),
        )
        .map(Some)
        .with_context(|| format!("rendering camera {:?}", camera.name))
    }

    /// The outdoor settings of camera `i`, its sensor noise from `seed`. The cameras do not move
    /// on the cab: the same background every frame. They send raw 8-bit frames, as a USB3 or
    /// GigE measurement camera does: the preset's JPEG round trip (a compressed stream) would
    /// cost 25 ms a camera and frame on this machine, more than the rest of a fixed camera's
    /// frame, and the simulator could not keep its 15 Hz beside the estimator.
    fn settings(i: usize, seed: u64) -> RenderSettings {
        RenderSettings {
            background_seed: Some(0x5eed_0000 + i as u64),
            jpeg_quality: None,
            ..RenderSettings::outdoor(seed)
        }
    }

    /// T_world_camera of camera `i`.
    pub fn camera_pose(&self, i: usize, state: &MachineState) -> Isometry3<f64> {
        self.cameras[i].mount.world_pose(state)
    }

    /// Camera `i`'s image of `scene` (this state's), outdoor settings with `seed`.
    pub fn render(
        &self,
        i: usize,
        state: &MachineState,
        scene: &Scene,
        seed: u64,
    ) -> anyhow::Result<GrayImage> {
        let camera = &self.cameras[i];
        let rendered = render(
            &camera.model,
            &self.camera_pose(i, state),
            scene,
            &Self::settings(i, seed),
        )
        .with_context(|| format!("rendering camera {:?}", camera.name))?;
        Ok(rendered.image)
    }
}
