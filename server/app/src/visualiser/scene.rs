//! What does not change from frame to frame: the cameras' lenses, the markers' tags, the design
//! and the utilities, and which node is which.

use digsight_guidance::design::Design;
use digsight_guidance::utilities::UtilityPolyline;
use digsight_network::{Network, NodeId, NodeKind};
use digsight_vision::{CameraModel, MarkerBoard};
use rerun::RecordingStream;

/// A node of the network as the recording names it.
#[derive(Debug, Clone)]
pub struct SceneNode {
    pub id: NodeId,
    /// `world/cameras/<name>`, `world/markers/<name>` or `world/bodies/<name>`.
    pub entity: String,
    pub kind: SceneKind,
}

#[derive(Debug, Clone)]
pub enum SceneKind {
    Camera(CameraModel),
    Marker(MarkerBoard),
    Body,
}

/// The static scene.
#[derive(Debug, Clone)]
pub struct Scene {
    pub nodes: Vec<SceneNode>,
    /// The marker on the stick (the body whose frame is the bucket-pin frame), if the site has
    /// a bucket.
    pub stick_marker: Option<NodeId>,
    pub design: Option<Design>,
    pub utilities: Vec<UtilityPolyline>,
    /// Cameras in site order (the order of a frame's images and tags).
    pub cameras: Vec<NodeId>,
}

impl Scene {
    pub fn new(
        network: &Network,
        cameras: &[(String, NodeId)],
        stick: Option<NodeId>,
        design: Option<Design>,
        utilities: Vec<UtilityPolyline>,
    ) -> Scene {
        let nodes: Vec<SceneNode> = network
            .nodes()
            .filter_map(|(id, node)| {
                let (folder, kind) = match &node.kind {
                    NodeKind::World => return None,
                    NodeKind::Camera(model) => ("cameras", SceneKind::Camera(*model)),
                    NodeKind::Marker(board) => ("markers", SceneKind::Marker(board.clone())),
                    NodeKind::Body => ("bodies", SceneKind::Body),
                };
                Some(SceneNode {
                    id,
                    entity: format!("world/{folder}/{}", entity_part(&node.name)),
                    kind,
                })
            })
            .collect();
        let stick_marker = stick.and_then(|stick| {
            nodes
                .iter()
                .filter(|n: &&SceneNode| matches!(n.kind, SceneKind::Marker(_)))
                .find(|n| network.same_group(n.id, stick).unwrap_or(false))
                .map(|n| n.id)
        });
        Scene {
            nodes,
            stick_marker,
            design,
            utilities,
            cameras: cameras.iter().map(|(_, id)| *id).collect(),
        }
    }

    /// The node by its index: the scene's network is built from the same site as the
    /// estimator's, node for node, but a [`NodeId`] belongs to the network that made it.
    pub fn node(&self, id: NodeId) -> Option<&SceneNode> {
        self.nodes.iter().find(|n| n.id.index() == id.index())
    }

    /// The world's axes, each camera's lens, each marker's tags and each body's axes. The design
    /// and the utilities come with the first frame: the design can be switched and a utility's
    /// colour follows its alarm, and in Rerun a static entity always hides later values.
    pub fn log_static(&self, rec: &RecordingStream) -> rerun::RecordingStreamResult<()> {
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        for node in &self.nodes {
            match &node.kind {
                SceneKind::Camera(model) => {
                    rec.log_static(node.entity.as_str(), &pinhole(model))?
                }
                SceneKind::Marker(board) => {
                    rec.log_static(node.entity.as_str(), &tag_outlines(board))?
                }
                SceneKind::Body => {
                    rec.log_static(node.entity.as_str(), &rerun::TransformAxes3D::new(0.5))?
                }
            }
        }
        Ok(())
    }
}

/// An entity path part: Rerun separates parts with `/`, so a name must not carry one.
pub fn entity_part(name: &str) -> String {
    name.replace(['/', ' '], "_")
}

/// The lens as Rerun draws it. Rerun's pixel (0, 0) is the top-left pixel's corner, ours its
/// centre: the principal point moves by half a pixel.
fn pinhole(model: &CameraModel) -> rerun::Pinhole {
    let k = &model.intrinsics;
    let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
    rerun::Pinhole::new([[fx, 0.0, 0.0], [0.0, fy, 0.0], [cx + 0.5, cy + 0.5, 1.0]])
        .with_resolution([model.width as f32, model.height as f32])
        .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
        .with_image_plane_distance(0.5)
}

/// Each tag's black square in the marker frame, labelled with its id.
fn tag_outlines(board: &MarkerBoard) -> rerun::LineStrips3D {
    let tags: Vec<_> = board.tags().collect();
    let strips: Vec<Vec<[f32; 3]>> = tags
        .iter()
        .map(|tag| {
            let c = board.tag_corners(tag);
            [0, 1, 2, 3, 0]
                .iter()
                .map(|&i| [c[i].x as f32, c[i].y as f32, c[i].z as f32])
                .collect()
        })
        .collect();
    let labels: Vec<String> = tags
        .iter()
        .map(|t| format!("{}:{}", board.family, t.id))
        .collect();
    rerun::LineStrips3D::new(strips)
        .with_labels(labels)
        .with_radii([0.01])
        .with_colors([[250, 250, 250]])
}

/// The design's centreline and edges, from the current time on.
pub fn log_design(rec: &RecordingStream, design: &Design) -> rerun::RecordingStreamResult<()> {
    let centreline: Vec<[f32; 3]> = design
        .centreline()
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z.unwrap_or(0.0) as f32])
        .collect();
    let edges = design.edges();
    let strips: Vec<Vec<[f32; 3]>> = edges
        .iter()
        .map(|e| {
            e.points
                .iter()
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect()
        })
        .collect();
    let labels: Vec<String> = edges.iter().map(|e| e.name.clone()).collect();
    let centre = rerun::LineStrips3D::new([centreline])
        .with_labels([design.name.clone()])
        .with_colors([[80, 160, 255]])
        .with_radii([0.02]);
    let edges = rerun::LineStrips3D::new(strips)
        .with_labels(labels)
        .with_colors([[120, 200, 255]])
        .with_radii([0.015]);
    rec.log("world/design/centreline", &centre)?;
    rec.log("world/design/edges", &edges)
}
