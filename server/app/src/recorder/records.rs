//! The lines of a session's files: `inputs.jsonl` ([`FrameRecord`]: everything
//! `Estimator::estimate_detections` needs for one frame), `fixes.jsonl` (the Fix's own JSON)
//! and `events.jsonl` ([`EventRecord`]).
//!
//! Every f64 is written by serde_json's shortest round-trip form and read back with its
//! `float_roundtrip` parser, so a replay gets the very bits that were recorded. The detector's
//! f32 `decision_margin` is written as its (exact) f64 value for the same reason. Non-finite
//! numbers are not representable in JSON (serde_json writes `null`); the estimator's inputs are
//! finite.

use digsight_vision::{Detection, TagFamily};
use nalgebra::{Point2, SMatrix};
use serde::{Deserialize, Serialize};

use crate::estimation::CameraDetections;

/// One line of `inputs.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    pub frame: u64,
    /// Capture time, s since the Unix epoch.
    pub time: f64,
    /// The potentiometer's reading (bucket cylinder stroke, m), if there was one.
    pub reading: Option<f64>,
    /// Per camera in the site's order: null when the camera had no image, else what it saw.
    pub cameras: Vec<Option<CameraRecord>>,
}

/// One camera's refined detections and the lines for tags whose refinement failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraRecord {
    pub detections: Vec<DetectionRecord>,
    pub unrefined: Vec<String>,
}

/// A [`Detection`] with everything, including the corner covariance the vision crate's own
/// serde form skips.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionRecord {
    pub family: TagFamily,
    pub id: u32,
    pub hamming: u32,
    /// The detector's f32, written as its exact f64 value.
    pub decision_margin: f64,
    pub center: [f64; 2],
    pub corners: [[f64; 2]; 4],
    /// 8×8 rows, px² (u₀, v₀, u₁, v₁, …), or null.
    pub corner_covariance: Option<[[f64; 8]; 8]>,
    /// The standing part of `corner_covariance` (`Detection::corner_standing_covariance`), same
    /// layout; absent in recordings made before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corner_standing_covariance: Option<[[f64; 8]; 8]>,
}

fn matrix_rows(c: &SMatrix<f64, 8, 8>) -> [[f64; 8]; 8] {
    std::array::from_fn(|r| std::array::from_fn(|k| c[(r, k)]))
}

impl From<&Detection> for DetectionRecord {
    fn from(d: &Detection) -> Self {
        DetectionRecord {
            family: d.family,
            id: d.id,
            hamming: d.hamming,
            decision_margin: f64::from(d.decision_margin),
            center: [d.center.x, d.center.y],
            corners: d.corners.map(|c| [c.x, c.y]),
            corner_covariance: d.corner_covariance.as_ref().map(matrix_rows),
            corner_standing_covariance: d.corner_standing_covariance.as_ref().map(matrix_rows),
        }
    }
}

impl From<&DetectionRecord> for Detection {
    fn from(d: &DetectionRecord) -> Self {
        Detection {
            family: d.family,
            id: d.id,
            hamming: d.hamming,
            // Exact: the value was an f32's.
            decision_margin: d.decision_margin as f32,
            center: Point2::new(d.center[0], d.center[1]),
            corners: d.corners.map(|[u, v]| Point2::new(u, v)),
            corner_covariance: d
                .corner_covariance
                .map(|rows| SMatrix::<f64, 8, 8>::from_fn(|r, k| rows[r][k])),
            corner_standing_covariance: d
                .corner_standing_covariance
                .map(|rows| SMatrix::<f64, 8, 8>::from_fn(|r, k| rows[r][k])),
        }
    }
}

impl FrameRecord {
    pub fn new(frame: u64, time: f64, reading: Option<f64>, seen: &[CameraDetections]) -> Self {
        FrameRecord {
            frame,
            time,
            reading,
            cameras: seen
                .iter()
                .map(|c| {
                    c.as_ref().map(|(detections, unrefined)| CameraRecord {
                        detections: detections.iter().map(DetectionRecord::from).collect(),
                        unrefined: unrefined.clone(),
                    })
                })
                .collect(),
        }
    }

    /// What `Estimator::estimate_detections` takes.
    pub fn detections(&self) -> Vec<CameraDetections> {
        self.cameras
            .iter()
            .map(|c| {
                c.as_ref().map(|c| {
                    (
                        c.detections.iter().map(Detection::from).collect(),
                        c.unrefined.clone(),
                    )
                })
            })
            .collect()
    }
}

/// One line of `events.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRecord {
    /// s since the Unix epoch.
    pub time: f64,
    /// `start`, `stop`, `source_ended`, `camera_down`, `camera_up`, `alarm`, `budget`, … .
    pub kind: String,
    pub message: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_read_back_bit_exact() {
        let d = Detection {
            family: TagFamily::Tag36h11,
            id: 7,
            hamming: 1,
            decision_margin: 0.1f32 + 1e-7,
            center: Point2::new(0.1 + 0.2, 1.0 / 3.0),
            corners: [
                Point2::new(std::f64::consts::PI, 1e-300),
                Point2::new(-0.0, 5e-324),
                Point2::new(123456.789012345, 2.0f64.sqrt()),
                Point2::new(f64::MAX, f64::MIN_POSITIVE),
            ],
            corner_covariance: Some(SMatrix::from_fn(|r, k| (r * 8 + k) as f64 / 7.0 + 1e-17)),
            corner_standing_covariance: Some(SMatrix::from_fn(|r, k| (r + k) as f64 / 3.0)),
        };
        let seen: Vec<CameraDetections> = vec![Some((vec![d.clone()], vec!["x".into()])), None];
        let line =
            serde_json::to_string(&FrameRecord::new(3, 1.7e9 + 0.1, Some(0.3), &seen)).unwrap();
        let back: FrameRecord = serde_json::from_str(&line).unwrap();
        let again = back.detections();
        let (ds, unrefined) = again[0].as_ref().unwrap();
        assert_eq!(unrefined, &["x".to_string()]);
        let b = &ds[0];
        assert_eq!(b.decision_margin.to_bits(), d.decision_margin.to_bits());
        for (p, q) in b.corners.iter().zip(&d.corners) {
            assert_eq!(
                (p.x.to_bits(), p.y.to_bits()),
                (q.x.to_bits(), q.y.to_bits())
            );
        }
        let (cb, cd) = (b.corner_covariance.unwrap(), d.corner_covariance.unwrap());
        assert!(
            cb.iter()
                .zip(cd.iter())
                .all(|(x, y)| x.to_bits() == y.to_bits())
        );
        assert_eq!(b.corner_standing_covariance, d.corner_standing_covariance);
        assert_eq!(b.center, d.center);
        assert!(again[1].is_none());
        assert_eq!(back.time.to_bits(), (1.7e9 + 0.1f64).to_bits());
    }
}
