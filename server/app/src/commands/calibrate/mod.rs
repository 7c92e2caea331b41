//! `digsight calibrate …`: one subcommand per calibration file kind (see `calibration_files`).

pub mod cluster;
pub mod intrinsics;
pub mod stick;

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::cli::{CalibrateArgs, CalibrateTarget};

pub fn run(args: &CalibrateArgs) -> anyhow::Result<()> {
    match &args.target {
        CalibrateTarget::Intrinsics(a) => intrinsics::run(a),
        CalibrateTarget::Cluster(a) => cluster::run(a),
        CalibrateTarget::Stick(a) => stick::run(a),
    }
}

/// A progress bar on standard error, so that standard output stays the report. indicatif hides
/// a stderr target that is not a terminal (or is TERM=dumb), so logs and pipes get no bar.
pub fn progress_bar(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(len as u64), ProgressDrawTarget::stderr());
    let style = ProgressStyle::with_template("{msg:<10} [{bar:40}] {pos}/{len} ({elapsed})")
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message(what.to_owned());
    bar
}

/// Extensions of the images a folder is searched for (`load_gray` reads them by content).
const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "pgm", "ppm", "pnm"];

// Shared by every calibration that takes `--images` (intrinsics now; cluster and stick later).
/// The images named by `args`: folders' image files (sorted by name), files, and `*`/`?`
/// patterns in the file name (for shells that pass them unexpanded). Each image once.
pub fn find_images(args: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut images: Vec<PathBuf> = Vec::new();
    for arg in args {
        let found = if arg.is_dir() {
            images_in_folder(arg)?
        } else if is_pattern(arg) {
            matching_files(arg)?
        } else if arg.is_file() {
            vec![arg.clone()]
        } else {
            bail!("--images {}: no such image or folder", arg.display());
        };
        for path in found {
            if !images.contains(&path) {
                images.push(path);
            }
        }
    }
    if images.is_empty() {
        bail!(
            "no images found in {} (expected {} files)",
            list_paths(args),
            IMAGE_EXTENSIONS.join("/")
        );
    }
    Ok(images)
}

/// Paths for a message: the first few, then how many more, so a folder of hundreds of images
/// does not bury the error.
pub fn list_paths(paths: &[PathBuf]) -> String {
    const SHOWN: usize = 8;
    let mut listed: Vec<String> = paths
        .iter()
        .take(SHOWN)
        .map(|p| p.display().to_string())
        .collect();
    if paths.len() > SHOWN {
        listed.push(format!("and {} more", paths.len() - SHOWN));
    }
    listed.join(", ")
}

fn is_image_name(path: &Path) -> bool {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.as_str()))
}

fn images_in_folder(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let path = entry
            .with_context(|| format!("reading {}", dir.display()))?
            .path();
        if path.is_file() && is_image_name(&path) {
            found.push(path);
        }
    }
    found.sort();
    Ok(found)
}

fn is_pattern(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|n| n.to_string_lossy().contains(['*', '?']))
}

fn matching_files(pattern: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let dir = match pattern.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = pattern
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| {
        format!(
            "--images {}: cannot read {}",
            pattern.display(),
            dir.display()
        )
    })? {
        let entry = entry.with_context(|| format!("reading {}", dir.display()))?;
        let file = entry.file_name().to_string_lossy().into_owned();
        if wildcard_match(&name, &file) && entry.path().is_file() {
            found.push(dir.join(file));
        }
    }
    if found.is_empty() {
        bail!(
            "--images {}: the pattern matches no file",
            pattern.display()
        );
    }
    found.sort();
    Ok(found)
}

/// `*` (any run of characters) and `?` (one character) against a whole file name.
fn wildcard_match(pattern: &str, name: &str) -> bool {
    let (p, n): (Vec<char>, Vec<char>) = (pattern.chars().collect(), name.chars().collect());
    // matched[j]: whether the pattern so far matches the first j characters of the name.
    let mut matched = vec![false; n.len() + 1];
    matched[0] = true;
    for pc in p {
        let mut next = vec![false; n.len() + 1];
        if pc == '*' {
            let mut any = false;
            for j in 0..=n.len() {
                any |= matched[j];
                next[j] = any;
            }
        } else {
            for j in 1..=n.len() {
                next[j] = matched[j - 1] && (pc == '?' || pc == n[j - 1]);
            }
        }
        matched = next;
    }
    matched[n.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_wildcards_match_whole_names() {
        assert!(wildcard_match("*.png", "view-01.png"));
        assert!(wildcard_match("view-??.png", "view-01.png"));
        assert!(!wildcard_match("view-?.png", "view-01.png"));
        assert!(!wildcard_match("*.png", "view-01.png.bak"));
        assert!(wildcard_match("*", ""));
        assert!(wildcard_match("a*b*c", "aXXbYc"));
        assert!(!wildcard_match("a*b*c", "aXXbY"));
    }

    #[test]
    fn calibration_images_are_found_in_folders_files_and_patterns() {
        let dir = tempfile::tempdir().unwrap();
        for name in [
            "b.png",
            "a.PNG",
            "c.jpg",
            "notes.txt",
            "left-1.pgm",
            "left-2.pgm",
        ] {
            std::fs::write(dir.path().join(name), b"").unwrap();
        }
        let found = find_images(&[dir.path().to_owned()]).unwrap();
        let names: Vec<_> = found
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            ["a.PNG", "b.png", "c.jpg", "left-1.pgm", "left-2.pgm"]
        );

        let pattern = dir.path().join("left-*.pgm");
        let file = dir.path().join("b.png");
        let found = find_images(&[pattern, file.clone(), file]).unwrap();
        assert_eq!(found.len(), 3, "{found:?}");

        let e = find_images(&[dir.path().join("right-*.pgm")]).unwrap_err();
        assert!(format!("{e:#}").contains("matches no file"), "{e:#}");
        let e = find_images(&[dir.path().join("absent.png")]).unwrap_err();
        assert!(
            format!("{e:#}").contains("absent.png: no such image or folder"),
            "{e:#}"
        );
    }

    #[test]
    fn calibration_path_lists_are_cut_short() {
        let paths: Vec<PathBuf> = (0..10).map(|i| PathBuf::from(format!("{i}.png"))).collect();
        assert_eq!(list_paths(&paths[..2]), "0.png, 1.png");
        assert!(list_paths(&paths).ends_with("7.png, and 2 more"));
    }
}
