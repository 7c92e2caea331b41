//! A whole session as one `.tar.gz`: what a remote reviewer downloads. Written as it is read,
//! so exporting a session of many gigabytes needs no disk and little memory.

use std::io::Write;
use std::path::Path;

use anyhow::Context;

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

fn append_sorted<W: Write>(
    tar: &mut tar::Builder<W>,
    dir: &Path,
    name: &Path,
) -> anyhow::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
    entries.sort_by_key(|e| e.file_name());
    for entry in entries {
        let path = entry.path();
        let inside = name.join(entry.file_name());
        let kind = entry.file_type()?;
        if kind.is_dir() {
            append_sorted(tar, &path, &inside)?;
        } else if kind.is_file() {
            // A file the recorder is appending to is taken as far as it was written.
            tar.append_path_with_name(&path, &inside)?;
        }
    }
    Ok(())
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
}
