//! Total-station shots for the stick calibration (`digsight calibrate stick --survey FILE`), in
//! TOML. World (project) frame, metres: X east, Y north, Z up — a total station's
//! "northing easting elevation" must be reordered to `[easting, northing, elevation]`.
//!
//! ```toml
//! sigma_m = 0.003              # 1σ of every shot unless a position says otherwise
//!
//! [[positions]]
//! frame = 1                    # the frame number in the frame folder taken at this position
//! pin = [12.031, 40.552, 101.220]                 # a point on the bucket pin's axis (optional)
//! pin_ends = [[11.52, 40.61, 101.22], [12.54, 40.49, 101.22]]  # both ends of the pin (optional)
//! teeth_left = [11.60, 41.90, 100.31]             # any of the three may be missing
//! teeth_centre = [12.08, 41.85, 100.30]
//! teeth_right = [12.57, 41.80, 100.30]
//! sigma_m = 0.005                                  # this position's shots (optional)
//! ```
//!
//! Every error names the file and the field (`positions[2].teeth_left`) and what was expected.

use std::path::{Path, PathBuf};

use anyhow::Context;
use nalgebra::Point3;
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSurvey {
    #[serde(default)]
    sigma_m: Option<f64>,
    positions: Vec<RawPosition>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPosition {
    frame: u64,
    #[serde(default)]
    pin: Option<[f64; 3]>,
    #[serde(default)]
    pin_ends: Option<[[f64; 3]; 2]>,
    #[serde(default)]
    teeth_left: Option<[f64; 3]>,
    #[serde(default)]
    teeth_centre: Option<[f64; 3]>,
    #[serde(default)]
    teeth_right: Option<[f64; 3]>,
    #[serde(default)]
    sigma_m: Option<f64>,
}

/// One position's shots, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct SurveyPosition {
    pub frame: u64,
    pub sigma_m: f64,
    pub pin: Option<Point3<f64>>,
    pub pin_ends: Option<[Point3<f64>; 2]>,
    /// Left, centre, right.
    pub teeth: [Option<Point3<f64>>; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct Survey {
    pub path: PathBuf,
    pub positions: Vec<SurveyPosition>,
}

impl Survey {
    pub fn load(path: &Path) -> anyhow::Result<Survey> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read survey {}", path.display()))?;
        Survey::parse(path, &text)
    }

    /// [`Survey::load`] of a file's text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<Survey> {
        let file = path.display();
        let raw: RawSurvey =
            toml::from_str(text).with_context(|| format!("{file}: not a valid survey file"))?;
        let fail = |field: String, why: &str| anyhow::anyhow!("{file}: {field}: {why}");
        if raw.positions.is_empty() {
            return Err(fail(
                "positions".into(),
                "no positions: expected [[positions]] tables",
            ));
        }
        let default_sigma = match raw.sigma_m {
            Some(s) if !(s.is_finite() && s > 0.0) => {
                return Err(fail(
                    "sigma_m".into(),
                    "expected a positive number of metres",
                ));
            }
            s => s,
        };
        let mut positions = Vec::with_capacity(raw.positions.len());
        let mut frames = Vec::new();
        for (i, p) in raw.positions.iter().enumerate() {
            let at = |f: &str| format!("positions[{i}].{f}");
            if frames.contains(&p.frame) {
                return Err(fail(
                    at("frame"),
                    "this frame is already another position's",
                ));
            }
            frames.push(p.frame);
            let sigma_m = match p.sigma_m.or(default_sigma) {
                Some(s) if s.is_finite() && s > 0.0 => s,
                Some(_) => return Err(fail(at("sigma_m"), "expected a positive number of metres")),
                None => {
                    return Err(fail(
                        at("sigma_m"),
                        "missing: give the shots' 1σ here or as a top-level sigma_m",
                    ));
                }
            };
            let point =
                |field: &str, v: &Option<[f64; 3]>| -> anyhow::Result<Option<Point3<f64>>> {
                    match v {
                        Some(v) if v.iter().all(|x| x.is_finite()) => Ok(Some(Point3::from(*v))),
                        Some(_) => Err(fail(at(field), "expected three finite numbers (metres)")),
                        None => Ok(None),
                    }
                };
            let pin_ends = match &p.pin_ends {
                Some([a, b]) => {
                    match (point("pin_ends", &Some(*a))?, point("pin_ends", &Some(*b))?) {
                        (Some(a), Some(b)) => Some([a, b]),
                        _ => None,
                    }
                }
                None => None,
            };
            let position = SurveyPosition {
                frame: p.frame,
                sigma_m,
                pin: point("pin", &p.pin)?,
                pin_ends,
                teeth: [
                    point("teeth_left", &p.teeth_left)?,
                    point("teeth_centre", &p.teeth_centre)?,
                    point("teeth_right", &p.teeth_right)?,
                ],
            };
            if position.teeth.iter().all(Option::is_none) {
                return Err(fail(
                    at("teeth_centre"),
                    "no tooth was shot at this position: give at least one of teeth_left, \
                     teeth_centre, teeth_right",
                ));
            }
            positions.push(position);
        }
        Ok(Survey {
            path: path.to_owned(),
            positions,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> anyhow::Result<Survey> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("survey.toml");
        std::fs::write(&path, text).unwrap();
        Survey::load(&path)
    }

    #[test]
    fn reads_the_documented_example() {
        let s = load(
            "sigma_m = 0.003\n[[positions]]\nframe = 1\npin = [1.0, 2.0, 3.0]\n\
             teeth_left = [1.0, 2.5, 2.0]\nteeth_centre = [1.5, 2.5, 2.0]\n\
             [[positions]]\nframe = 2\nteeth_right = [2.0, 2.5, 2.0]\nsigma_m = 0.005\n",
        )
        .unwrap();
        assert_eq!(s.positions.len(), 2);
        assert_eq!(s.positions[0].sigma_m, 0.003);
        assert_eq!(s.positions[1].sigma_m, 0.005);
        assert_eq!(s.positions[0].pin, Some(Point3::new(1.0, 2.0, 3.0)));
        assert!(s.positions[1].teeth[0].is_none() && s.positions[1].teeth[2].is_some());
    }

    #[test]
    fn errors_name_the_file_and_the_field() {
        let cases = [
            (
                "[[positions]]\nframe = 1\nteeth_left = [1.0, 2.0, 3.0]\n",
                "positions[0].sigma_m",
            ),
            (
                "sigma_m = 0.003\n[[positions]]\nframe = 1\npin = [1.0, 2.0, 3.0]\n",
                "no tooth",
            ),
            (
                "sigma_m = 0.003\n[[positions]]\nframe = 1\nteeth_left = [1.0, 2.0, 3.0]\n\
                 [[positions]]\nframe = 1\nteeth_left = [1.0, 2.0, 3.0]\n",
                "positions[1].frame",
            ),
            (
                "sigma_m = -1\n[[positions]]\nframe = 1\nteeth_left = [1.0, 2.0, 3.0]\n",
                "sigma_m",
            ),
            (
                "sigma_m = 0.003\n[[positions]]\nframe = 1\nteeth_left = [1.0, 2.0]\n",
                "survey.toml",
            ),
            ("sigma_m = 0.003\n", "positions"),
        ];
        for (text, expected) in cases {
            let e = format!("{:#}", load(text).unwrap_err());
            assert!(e.contains("survey.toml") && e.contains(expected), "{e}");
        }
    }
}
