//! A session folder and its metadata: `<root>/<id>/session.json`, the id (UTC start time), and
//! `config/`: a copy of the site file and of every file it names, so that a session replays with
//! exactly the configuration and calibration it ran with.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::frames::AtomicFile;

pub const SESSION_FILE: &str = "session.json";
pub const CONFIG_DIR: &str = "config";
pub const INPUTS_FILE: &str = "inputs.jsonl";
pub const FIXES_FILE: &str = "fixes.jsonl";
pub const EVENTS_FILE: &str = "events.jsonl";
pub const IMAGES_DIR: &str = "images";

/// Longest id accepted.
const MAX_ID_LEN: usize = 64;

/// Refuses anything but a plain, non-empty name of `[0-9A-Za-z_-]` (at most 64 characters):
/// no `.`, `..`, `/`, `\`, NUL. Guards every path built from a session id (the HTTP routes)
/// against path traversal.
pub fn validate_id(id: &str) -> anyhow::Result<()> {
    if id.is_empty() || id.len() > MAX_ID_LEN {
        bail!("session id must have 1 to {MAX_ID_LEN} characters");
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        bail!("session id {id:?}: only letters, digits, '_' and '-' are allowed");
    }
    Ok(())
}

/// Opens a file of a session for reading, refusing a symbolic link (ELOOP): a link inside the
/// sessions folder must not serve, export or replay a file from elsewhere.
pub fn open_no_follow(path: &Path) -> std::io::Result<File> {
    OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
}

/// The start time (s since the Unix epoch) that an id's leading `YYYYMMDDTHHMMSSZ` encodes.
pub fn start_time_of_id(id: &str) -> Option<f64> {
    let s = id.get(..16)?.as_bytes();
    if s[8] != b'T' || s[15] != b'Z' {
        return None;
    }
    let num = |from: usize, to: usize| -> Option<i64> {
        let digits = std::str::from_utf8(&s[from..to]).ok()?;
        digits
            .bytes()
            .all(|b| b.is_ascii_digit())
            .then(|| digits.parse().ok())?
    };
    let (y, m, d) = (num(0, 4)?, num(4, 6)?, num(6, 8)?);
    let (hh, mm, ss) = (num(9, 11)?, num(11, 13)?, num(13, 15)?);
    if !(1..=12).contains(&m) || !(1..=31).contains(&d) || hh > 23 || mm > 59 || ss > 60 {
        return None;
    }
    Some((days_from_civil(y, m, d) * 86_400 + hh * 3600 + mm * 60 + ss) as f64)
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// `YYYYMMDDTHHMMSSZ` for a time in s since the Unix epoch (UTC).
pub fn utc_id(time: f64) -> String {
    let secs = time.floor() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = crate::calibration_files::common::civil_from_days(days);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Creates `<root>/<utc id>` (or `<utc id>-2`, `-3`, … if taken) and returns its id and path.
/// `create_dir` is atomic: two recorders never share a folder.
pub fn create_session_dir(root: &Path, time: f64) -> anyhow::Result<(String, PathBuf)> {
    std::fs::create_dir_all(root)
        .with_context(|| format!("cannot create the sessions folder {}", root.display()))?;
    let base = utc_id(time);
    for n in 1..1000 {
        let id = if n == 1 {
            base.clone()
        } else {
            format!("{base}-{n}")
        };
        let dir = root.join(&id);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok((id, dir)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e).with_context(|| format!("cannot create {}", dir.display())),
        }
    }
    bail!("{}: too many sessions started at {base}", root.display())
}

/// Counts of what a session holds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    pub frames: u64,
    pub fixes: u64,
    pub images: u64,
    /// Images not recorded because the encoder was still busy with earlier ones (or failed).
    #[serde(default)]
    pub images_dropped: u64,
    pub events: u64,
}

/// One file of `config/`: what it was (its role in the site file, where it was read from) and
/// its name in `config/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigFile {
    /// The site file's key, e.g. `cameras[1].intrinsics_file`, `bucket.calibration`, or
    /// `site` for the site file itself.
    pub role: String,
    /// The path as the site file gave it.
    pub given: String,
    /// Where it was read from.
    pub source: String,
    /// Its name in `config/`.
    pub copy: String,
}

/// `session.json`: written atomically at start, periodically, and at stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionMeta {
    pub id: String,
    /// s since the Unix epoch.
    pub start_time: f64,
    /// None until the session is stopped (or if it never was: a crash).
    pub end_time: Option<f64>,
    pub digsight_version: String,
    /// The frame source, e.g. "sim (2 Hz)".
    pub source: String,
    /// The site file's name in `config/` (loadable as is: its file names point into `config/`).
    pub site_file: String,
    /// Camera names in the site's order (the order of `inputs.jsonl`'s `cameras`).
    pub cameras: Vec<String>,
    /// Folder name of each camera under `images/` (the camera's name when it is a safe name).
    pub image_dirs: Vec<String>,
    pub counts: Counts,
    /// Stopped properly. A session that is neither closed nor running was interrupted (crash or
    /// power cut): its files are still readable up to the last whole line.
    pub closed: bool,
    /// The recorder's settings.
    pub settings: serde_json::Value,
    /// What `config/` holds.
    pub config_files: Vec<ConfigFile>,
}

impl SessionMeta {
    pub fn write(&self, dir: &Path) -> anyhow::Result<()> {
        let mut file = AtomicFile::create(&dir.join(SESSION_FILE))?;
        serde_json::to_writer_pretty(&mut file.file, self)?;
        file.file.write_all(b"\n")?;
        file.commit()
    }

    pub fn read(dir: &Path) -> anyhow::Result<SessionMeta> {
        let path = dir.join(SESSION_FILE);
        let mut text = String::new();
        open_no_follow(&path)
            .and_then(|mut f| f.read_to_string(&mut text))
            .with_context(|| format!("cannot read {}", path.display()))?;
        SessionMeta::parse(&path, &text)
    }

    /// [`SessionMeta::read`] of a `session.json` text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> anyhow::Result<SessionMeta> {
        let meta: SessionMeta = serde_json::from_str(text)
            .with_context(|| format!("{}: not a session file", path.display()))?;
        // These names are joined to the session's folders: a session copied from elsewhere
        // must not point a replay or a review at a file outside it.
        let names = std::iter::once(("site_file", &meta.site_file))
            .chain(meta.image_dirs.iter().map(|d| ("image_dirs", d)));
        for (field, name) in names {
            if !is_plain_name(name) {
                anyhow::bail!(
                    "{}: {field} {name:?}: expected a name inside the session's folder (no '/', '\\' or '..')",
                    path.display()
                );
            }
        }
        Ok(meta)
    }
}

/// A single file or folder name: not empty, not `.` or `..`, no separator, no NUL.
fn is_plain_name(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\', '\0'])
}

/// The keys of a site file that name other files: (table path, key, is a list).
const FILE_KEYS: [(&str, &str); 6] = [
    ("cameras", "intrinsics_file"),
    ("cameras", "pose_from"),
    ("markers", "pose_from"),
    ("bucket", "calibration"),
    ("guidance", "design"),
    ("guidance", "utilities"),
];

/// Copies the site file and every file it names into `config_dir`, keeping their names (a
/// different file of the same name gets `-2`, `-3`, … before its extension), and writes the
/// site file with its file names pointing at the copies; the site file as read is kept beside
/// it as `<name>.original`. Returns the site file's name in `config_dir` and what was copied.
pub fn copy_config(
    site_path: &Path,
    config_dir: &Path,
) -> anyhow::Result<(String, Vec<ConfigFile>)> {
    std::fs::create_dir_all(config_dir)
        .with_context(|| format!("cannot create {}", config_dir.display()))?;
    let text = std::fs::read_to_string(site_path)
        .with_context(|| format!("cannot read {}", site_path.display()))?;
    let mut table: toml::Table = toml::from_str(&text)
        .with_context(|| format!("{}: not a TOML file", site_path.display()))?;
    let base = site_path.parent().unwrap_or(Path::new(""));
    let site_name = file_name(site_path)?;
    let mut copier = Copier {
        dir: config_dir,
        used: BTreeMap::from([(site_name.clone(), PathBuf::new())]),
        files: Vec::new(),
    };
    for (section, key) in FILE_KEYS {
        let Some(value) = table.get_mut(section) else {
            continue;
        };
        // `[[cameras]]` is an array of tables, `[bucket]` a table.
        let tables: Vec<(String, &mut toml::Table)> = match value {
            toml::Value::Array(items) => items
                .iter_mut()
                .enumerate()
                .filter_map(|(i, v)| v.as_table_mut().map(|t| (format!("{section}[{i}]"), t)))
                .collect(),
            toml::Value::Table(t) => vec![(section.to_string(), t)],
            _ => Vec::new(),
        };
        for (at, t) in tables {
            let role = format!("{at}.{key}");
            match t.get_mut(key) {
                Some(toml::Value::String(given)) => {
                    *given = copier.copy(&role, given, base)?;
                }
                Some(toml::Value::Array(list)) => {
                    for (j, v) in list.iter_mut().enumerate() {
                        if let toml::Value::String(given) = v {
                            *given = copier.copy(&format!("{role}[{j}]"), given, base)?;
                        }
                    }
                }
                _ => {}
            }
        }
    }
    let mut files = vec![ConfigFile {
        role: "site".into(),
        given: site_path.display().to_string(),
        source: site_path.display().to_string(),
        copy: site_name.clone(),
    }];
    files.append(&mut copier.files);
    let rewritten = format!(
        "# The site file {} as a digsight session recorded it: its file names point at the\n\
         # copies beside it ({site_name}.original is the file as read).\n\n{}",
        site_path.display(),
        toml::to_string(&table).context("writing the session's site file")?
    );
    std::fs::write(config_dir.join(&site_name), rewritten)
        .with_context(|| format!("cannot write {}", config_dir.join(&site_name).display()))?;
    std::fs::write(config_dir.join(format!("{site_name}.original")), text)?;
    Ok((site_name, files))
}

fn file_name(path: &Path) -> anyhow::Result<String> {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .with_context(|| format!("{}: not a file name", path.display()))
}

struct Copier<'a> {
    dir: &'a Path,
    /// Name in `config/` → the file it is a copy of.
    used: BTreeMap<String, PathBuf>,
    files: Vec<ConfigFile>,
}

impl Copier<'_> {
    /// Copies `given` (relative to `base`, as the site loader resolves it) and returns its name.
    fn copy(&mut self, role: &str, given: &str, base: &Path) -> anyhow::Result<String> {
        let source = base.join(given);
        let canonical = source
            .canonicalize()
            .with_context(|| format!("{role}: cannot find {}", source.display()))?;
        let name = file_name(&source)?;
        let (stem, ext) = match name.rsplit_once('.') {
            Some((s, e)) if !s.is_empty() => (s.to_string(), format!(".{e}")),
            _ => (name.clone(), String::new()),
        };
        let mut copy = name.clone();
        for n in 2.. {
            match self.used.get(&copy) {
                Some(p) if *p == canonical => break,
                Some(_) => copy = format!("{stem}-{n}{ext}"),
                None => {
                    std::fs::copy(&canonical, self.dir.join(&copy))
                        .with_context(|| format!("{role}: cannot copy {}", canonical.display()))?;
                    self.used.insert(copy.clone(), canonical.clone());
                    break;
                }
            }
        }
        self.files.push(ConfigFile {
            role: role.to_string(),
            given: given.to_string(),
            source: canonical.display().to_string(),
            copy: copy.clone(),
        });
        Ok(copy)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_session_file_cannot_point_outside_its_session() {
        for bad in ["../../etc/passwd", "/etc/passwd", "..", "a\\b", ""] {
            let text = format!(
                r#"{{"id": "x", "start_time": 0, "end_time": null, "digsight_version": "0",
                "source": "sim", "site_file": {bad:?}, "cameras": [], "image_dirs": [],
                "counts": {{"frames": 0, "fixes": 0, "images": 0, "events": 0}}, "closed": true, "settings": null, "config_files": []}}"#
            );
            let err = super::SessionMeta::parse(std::path::Path::new("s/session.json"), &text);
            let err = format!("{:#}", err.expect_err(bad));
            assert!(
                err.contains("s/session.json") && err.contains("site_file"),
                "{err}"
            );
        }
    }

    use super::*;

    #[test]
    fn ids_are_safe_names() {
        for bad in [
            "",
            "..",
            ".",
            "a/b",
            "../x",
            "a\\b",
            "x.y",
            "a\0b",
            &"a".repeat(65),
        ] {
            assert!(validate_id(bad).is_err(), "{bad:?} accepted");
        }
        for good in ["20261213T160000Z", "20261213T160000Z-2", "a_b-C9"] {
            validate_id(good).unwrap();
        }
    }

    #[test]
    fn utc_ids() {
        assert_eq!(utc_id(0.0), "19700101T000000Z");
        // 2026-12-13 16:00:00 UTC.
        assert_eq!(utc_id(1_797_177_600.7), "20261213T160000Z");
        assert_eq!(utc_id(951_782_400.0), "20000229T000000Z");
    }

    #[test]
    fn an_id_gives_back_its_start_time() {
        for t in [0.0, 951_782_400.0, 1_797_177_600.0, 4_102_444_799.0] {
            assert_eq!(start_time_of_id(&utc_id(t)), Some(t));
        }
        assert_eq!(
            start_time_of_id("20261213T160000Z-2"),
            Some(1_797_177_600.0)
        );
        for bad in [
            "",
            "copy",
            "20261313T160000Z",
            "2026121xT160000Z",
            "20261213X160000Z",
        ] {
            assert_eq!(start_time_of_id(bad), None, "{bad}");
        }
    }
}
