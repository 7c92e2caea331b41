//! The offline frame folder (DESIGN.md): `DIR/<camera name>/<frame number>.png`, the same number
//! meaning the same instant, and an optional `DIR/sensors.jsonl` of `{"frame": n,
//! "bucket_stroke_m": s}` lines.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use std::io::Write;

use anyhow::{Context, bail};
use digsight_vision::image_io::load_gray;
use image::GrayImage;
use serde::Deserialize;

pub const SENSORS_FILE: &str = "sensors.jsonl";

/// One frame's images, camera by camera (None where a camera has no image), decoded in
/// parallel: they are independent files.
pub fn load_frame(paths: &[Option<PathBuf>]) -> anyhow::Result<Vec<Option<GrayImage>>> {
    let images = std::thread::scope(|s| {
        let handles: Vec<_> = paths
            .iter()
            .map(|p| s.spawn(move || p.as_deref().map(load_gray).transpose()))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("image loading does not panic"))
            .collect::<Result<Vec<_>, _>>()
    })?;
    Ok(images)
}

/// Every frame number and, per camera (in the order given), its image file if it has one.
pub struct FrameFolder {
    pub frames: BTreeMap<u64, Vec<Option<PathBuf>>>,
}

impl FrameFolder {
    pub fn scan(dir: &Path, cameras: &[String]) -> anyhow::Result<FrameFolder> {
        let entries = std::fs::read_dir(dir)
            .with_context(|| format!("cannot read the frame folder {}", dir.display()))?;
        let mut frames: BTreeMap<u64, Vec<Option<PathBuf>>> = BTreeMap::new();
        for entry in entries {
            let entry = entry.with_context(|| format!("reading {}", dir.display()))?;
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if !path.is_dir() {
                continue;
            }
            let Some(index) = cameras.iter().position(|c| *c == name) else {
                bail!(
                    "{}: not a camera of the site configuration (cameras: {})",
                    path.display(),
                    cameras.join(", ")
                );
            };
            for file in std::fs::read_dir(&path)
                .with_context(|| format!("cannot read {}", path.display()))?
            {
                let file = file
                    .with_context(|| format!("reading {}", path.display()))?
                    .path();
                let Some(stem) = file.file_stem().map(|s| s.to_string_lossy().into_owned()) else {
                    continue;
                };
                if stem.starts_with('.') {
                    continue;
                }
                let number: u64 = stem.parse().with_context(|| {
                    format!(
                        "{}: frame files are named by their frame number (e.g. 000042.png)",
                        file.display()
                    )
                })?;
                let slot = frames
                    .entry(number)
                    .or_insert_with(|| vec![None; cameras.len()]);
                if let Some(other) = &slot[index] {
                    bail!(
                        "{} and {} are both frame {number} of camera {name}",
                        other.display(),
                        file.display()
                    );
                }
                slot[index] = Some(file);
            }
        }
        if frames.is_empty() {
            bail!(
                "{}: no frames (expected {}/<camera>/<frame number>.png for cameras {})",
                dir.display(),
                dir.display(),
                cameras.join(", ")
            );
        }
        Ok(FrameFolder { frames })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SensorLine {
    frame: u64,
    bucket_stroke_m: f64,
}

/// Bucket strokes by frame from `sensors.jsonl`, if the folder has one.
pub fn read_sensors(dir: &Path) -> anyhow::Result<BTreeMap<u64, f64>> {
    let path = dir.join(SENSORS_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    parse_sensors(&path, &text)
}

/// [`read_sensors`] of a `sensors.jsonl` text; `path` names it in errors.
pub fn parse_sensors(path: &Path, text: &str) -> anyhow::Result<BTreeMap<u64, f64>> {
    let mut strokes = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = || format!("{} line {}", path.display(), i + 1);
        let s: SensorLine = serde_json::from_str(line).with_context(|| {
            format!(
                "{}: expected {{\"frame\": n, \"bucket_stroke_m\": s}}",
                at()
            )
        })?;
        if !s.bucket_stroke_m.is_finite() {
            bail!(
                "{}: bucket_stroke_m must be a finite number of metres",
                at()
            );
        }
        if strokes.insert(s.frame, s.bucket_stroke_m).is_some() {
            bail!("{}: frame {} has a reading already", at(), s.frame);
        }
    }
    Ok(strokes)
}

/// Writes to a temporary file beside the target and renames it into place on `commit`, so an
/// interrupted or failed run never leaves half a result where a finished one is expected.
pub struct AtomicFile {
    target: PathBuf,
    temp: PathBuf,
    pub file: std::io::BufWriter<std::fs::File>,
}

impl AtomicFile {
    pub fn create(target: &Path) -> anyhow::Result<AtomicFile> {
        let name = target
            .file_name()
            .with_context(|| format!("{}: not a file name", target.display()))?;
        let temp = target.with_file_name(format!(".{}.partial", name.to_string_lossy()));
        let file = std::fs::File::create(&temp)
            .with_context(|| format!("cannot write {}", temp.display()))?;
        Ok(AtomicFile {
            target: target.to_owned(),
            temp,
            file: std::io::BufWriter::new(file),
        })
    }

    pub fn commit(mut self) -> anyhow::Result<()> {
        self.file.flush()?;
        self.file.get_ref().sync_all()?;
        std::fs::rename(&self.temp, &self.target).with_context(|| {
            format!(
                "cannot move {} to {}",
                self.temp.display(),
                self.target.display()
            )
        })
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        // After a commit the temporary name no longer exists; otherwise discard the partial file.
        let _ = std::fs::remove_file(&self.temp);
    }
}
