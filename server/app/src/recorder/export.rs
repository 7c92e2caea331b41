//! A whole session as one `.tar.gz`: what a remote reviewer downloads. Written as it is read,
//! so exporting a session of many gigabytes needs no disk and little memory.
//!
//! A running session is exported as far as each file was written when the export reached it:
//! each file is opened once, its length taken then, and exactly that many bytes copied under a
//! header of that size (the recorder appends meanwhile; what it appends later is not in the
//! archive). A file that yields fewer bytes than its header says (truncated meanwhile) fails
//! the export — the download breaks — rather than giving an archive that is silently wrong.
//! Symbolic links are never followed, and the writers' `.partial` temporary files are left out.

use std::io::{Read, Write};
use std::path::Path;

use anyhow::Context;

use super::session::open_no_follow;

/// Writes `dir` (a session folder) as a gzipped tar whose entries sit under `<id>/`. Files are
/// added in name order so that two exports of a closed session are the same bytes.
pub fn export_tar_gz(dir: &Path, id: &str, out: impl Write) -> anyhow::Result<()> {
    let gz = flate2::write::GzEncoder::new(out, flate2::Compression::fast());
    let mut tar = tar::Builder::new(gz);
    tar.mode(tar::HeaderMode::Deterministic);
    tar.follow_symlinks(false);
    append_sorted(&mut tar, dir, Path::new(id))
        .with_context(|| format!("exporting {}", dir.display()))?;
    tar.into_inner()?.finish()?.flush()?;
    Ok(())
}

/// A temporary file of an atomic write (`frames::AtomicFile`, the JPEG writer): not yet part
/// of the session.
fn is_temporary(name: &std::ffi::OsStr) -> bool {
    let name = name.to_string_lossy();
    name.starts_with('.') && name.ends_with(".partial")
}

fn append_sorted<W: Write>(
    tar: &mut tar::Builder<W>,
    dir: &Path,
    name: &Path,
) -> anyhow::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.file_name());
    for entry in entries {
        if is_temporary(&entry.file_name()) {
            continue;
        }
        let path = entry.path();
        let inside = name.join(entry.file_name());
        // The entry's own type: a link is neither a folder nor a file here.
        let kind = entry.file_type()?;
        if kind.is_dir() {
            append_sorted(tar, &path, &inside)?;
        } else if kind.is_file() {
            append_file(tar, &path, &inside)
                .with_context(|| format!("adding {}", inside.display()))?;
        }
    }
    Ok(())
}

/// One file, as long as it is now. Gone or replaced by a link since it was listed: left out.
fn append_file<W: Write>(
    tar: &mut tar::Builder<W>,
    path: &Path,
    inside: &Path,
) -> anyhow::Result<()> {
    let file = match open_no_follow(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => return Ok(()),
        Err(e) => return Err(e.into()),
    };
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Ok(());
    }
    let mut header = tar::Header::new_gnu();
    header.set_metadata_in_mode(&meta, tar::HeaderMode::Deterministic);
    let size = meta.len();
    header.set_size(size);
    let data = Exactly {
        inner: file.take(size),
        left: size,
    };
    tar.append_data(&mut header, inside, data)?;
    Ok(())
}

/// Reads exactly `left` bytes of `inner`, or fails: `tar` pads an entry that came short
/// without a word, which would leave every later entry misplaced.
struct Exactly<R> {
    inner: R,
    left: u64,
}

impl<R: Read> Read for Exactly<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        if n == 0 && self.left > 0 && !buf.is_empty() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                format!(
                    "the file shrank while exported ({} bytes missing)",
                    self.left
                ),
            ));
        }
        self.left -= n as u64;
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_exports_whole_and_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let session = dir.path().join("20261213T120000Z");
        std::fs::create_dir_all(session.join("images/bench")).unwrap();
        std::fs::write(session.join("session.json"), b"{}").unwrap();
        std::fs::write(session.join("images/bench/000000.jpg"), [0xffu8; 300]).unwrap();
        let mut bytes = Vec::new();
        export_tar_gz(&session, "20261213T120000Z", &mut bytes).unwrap();
        let mut again = Vec::new();
        export_tar_gz(&session, "20261213T120000Z", &mut again).unwrap();
        assert_eq!(bytes, again, "the same session exports to the same bytes");

        let mut archive = tar::Archive::new(flate2::read::GzDecoder::new(&bytes[..]));
        let mut names: Vec<(String, u64)> = archive
            .entries()
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (e.path().unwrap().display().to_string(), e.size())
            })
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                ("20261213T120000Z/images/bench/000000.jpg".to_string(), 300),
                ("20261213T120000Z/session.json".to_string(), 2),
            ]
        );
    }

    #[test]
    fn a_file_that_shrinks_fails_the_export_and_links_and_temporaries_are_left_out() {
        let dir = tempfile::tempdir().unwrap();
        let session = dir.path().join("s");
        std::fs::create_dir_all(session.join("images/bench")).unwrap();
        std::fs::write(session.join("fixes.jsonl"), b"{}\n").unwrap();
        std::fs::write(session.join("images/bench/.000001.jpg.partial"), b"x").unwrap();
        let canary = dir.path().join("canary");
        std::fs::write(&canary, b"CANARY").unwrap();
        std::os::unix::fs::symlink(&canary, session.join("events.jsonl")).unwrap();
        let mut bytes = Vec::new();
        export_tar_gz(&session, "s", &mut bytes).unwrap();
        let mut archive = tar::Archive::new(flate2::read::GzDecoder::new(&bytes[..]));
        let names: Vec<String> = archive
            .entries()
            .unwrap()
            .map(|e| e.unwrap().path().unwrap().display().to_string())
            .collect();
        assert_eq!(names, ["s/fixes.jsonl"]);

        let mut short = Exactly {
            inner: &b"abc"[..],
            left: 5,
        };
        let err = std::io::copy(&mut short, &mut std::io::sink()).unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::UnexpectedEof);
    }
}
