//! The site's camera-marker network as the estimator sees it, built from the site configuration.

use anyhow::Context;
use digsight_network::{Network, NodeId};
use nalgebra::Point3;

use crate::site::{PoseConfig, PoseSigma, SiteConfig, WORLD};

/// Fixes `child` in `parent` at a configured pose, exactly or with its configured 1σ.
fn place(
    net: &mut Network,
    parent: NodeId,
    child: NodeId,
    pose: &PoseConfig,
    sigma: Option<&PoseSigma>,
    what: impl Fn() -> String,
) -> anyhow::Result<()> {
    let t = pose
        .isometry()
        .map_err(anyhow::Error::msg)
        .with_context(&what)?;
    net.add_constraint(parent, child, t, sigma.map(PoseSigma::covariance))
        .with_context(what)?;
    Ok(())
}

/// A point of interest on a body, reported every frame.
#[derive(Debug, Clone)]
pub struct NamedPoint {
    pub name: String,
    pub node: NodeId,
    pub position: Point3<f64>,
}

pub struct Layout {
    pub network: Network,
    /// Cameras in configuration order.
    pub cameras: Vec<(String, NodeId)>,
    /// Bodies the estimator solves for or that are known, in configuration order.
    pub bodies: Vec<(String, NodeId)>,
    pub points: Vec<NamedPoint>,
}

impl Layout {
    pub fn build(site: &SiteConfig) -> anyhow::Result<Layout> {
        let file = site.path.display();
        let mut net = Network::new();
        let mut bodies = Vec::new();
        for b in &site.bodies {
            let id = net
                .add_body(&b.name)
                .with_context(|| format!("{file}: body {:?}", b.name))?;
            bodies.push((b.name.clone(), id));
        }
        let node = |net: &Network, name: &str| -> anyhow::Result<NodeId> {
            if name == WORLD {
                return Ok(net.world());
            }
            net.find(name).with_context(|| format!("{file}: {name:?}"))
        };
        for b in &site.bodies {
            if let Some(pose) = &b.pose {
                let (parent, child) = (node(&net, &b.parent)?, node(&net, &b.name)?);
                let what = || format!("{file}: bodies {:?}.pose", b.name);
                place(&mut net, parent, child, pose, b.pose_sigma.as_ref(), what)?;
            }
        }
        let mut cameras = Vec::new();
        for c in &site.cameras {
            let id = net
                .add_camera(&c.name, site.camera_model(c))
                .with_context(|| format!("{file}: camera {:?}", c.name))?;
            let body = node(&net, &c.body)?;
            let what = || format!("{file}: camera {:?}.pose", c.name);
            place(&mut net, body, id, &c.pose, c.pose_sigma.as_ref(), what)?;
            cameras.push((c.name.clone(), id));
        }
        for m in &site.markers {
            let id = net
                .add_marker(&m.name, site.board(m))
                .with_context(|| format!("{file}: marker {:?}", m.name))?;
            let body = node(&net, &m.body)?;
            let what = || format!("{file}: marker {:?}.pose", m.name);
            place(&mut net, body, id, &m.pose, m.pose_sigma.as_ref(), what)?;
        }
        let points = site
            .points
            .iter()
            .map(|p| {
                Ok(NamedPoint {
                    name: p.name.clone(),
                    node: node(&net, &p.body)?,
                    position: Point3::from(p.position),
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(Layout {
            network: net,
            cameras,
            bodies,
            points,
        })
    }
}
