//! The site's camera-marker network as the estimator sees it, built from the site configuration.

use anyhow::Context;
use digsight_network::{Network, NodeId};
use nalgebra::Point3;

use crate::site::{Placement, SiteConfig, Uncertainty, WORLD};

/// Fixes `child` in `parent` at a resolved pose: exactly, as a prior, or as a calibration.
fn place(
    net: &mut Network,
    parent: NodeId,
    child: NodeId,
    placement: &Placement,
    what: impl Fn() -> String,
) -> anyhow::Result<()> {
    let t = placement.pose;
    match placement.uncertainty {
        Uncertainty::Exact => net.add_constraint(parent, child, t, None),
        Uncertainty::Prior(p) => net.add_constraint(parent, child, t, Some(p)),
        Uncertainty::Calibrated(p) => net.add_calibrated_constraint(parent, child, t, p),
    }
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
        let resolved = &site.resolved;
        for (b, placement) in site.bodies.iter().zip(&resolved.bodies) {
            if let Some(placement) = placement {
                let (parent, child) = (node(&net, &b.parent)?, node(&net, &b.name)?);
                let what = || format!("{file}: bodies {:?}.pose", b.name);
                place(&mut net, parent, child, placement, what)?;
            }
        }
        let mut cameras = Vec::new();
        for (c, r) in site.cameras.iter().zip(&resolved.cameras) {
            let id = net
                .add_camera(&c.name, r.model)
                .with_context(|| format!("{file}: camera {:?}", c.name))?;
            if let Some(p) = r.intrinsics_covariance {
                net.set_intrinsics_covariance(id, p)
                    .with_context(|| format!("{file}: camera {:?} intrinsics", c.name))?;
            }
            let body = node(&net, &c.body)?;
            let what = || format!("{file}: camera {:?}.pose", c.name);
            place(&mut net, body, id, &r.placement, what)?;
            cameras.push((c.name.clone(), id));
        }
        for (m, placement) in site.markers.iter().zip(&resolved.markers) {
            let id = net
                .add_marker(&m.name, site.board(m))
                .with_context(|| format!("{file}: marker {:?}", m.name))?;
            let body = node(&net, &m.body)?;
            let what = || format!("{file}: marker {:?}.pose", m.name);
            place(&mut net, body, id, placement, what)?;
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
