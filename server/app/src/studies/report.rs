//! What a study (or a site prediction) hands back: text and tables in reading order, and plots.
//! Printing and writing files are kept apart from the computing, so the studies stay pure and
//! testable.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::plot::{Plot, render_svg};
use super::table::Table;

#[derive(Debug, Clone)]
pub enum Section {
    Text(String),
    Table(Table),
}

#[derive(Debug, Clone, Default)]
pub struct Report {
    pub sections: Vec<Section>,
    pub plots: Vec<Plot>,
}

impl Report {
    pub fn text(&mut self, text: impl Into<String>) {
        self.sections.push(Section::Text(text.into()));
    }

    pub fn table(&mut self, table: Table) {
        self.sections.push(Section::Table(table));
    }

    pub fn tables(&self) -> impl Iterator<Item = &Table> {
        self.sections.iter().filter_map(|s| match s {
            Section::Table(t) => Some(t),
            Section::Text(_) => None,
        })
    }

    /// Everything printable, separated by blank lines.
    pub fn print(&self, out: &mut dyn Write) -> std::io::Result<()> {
        for (i, section) in self.sections.iter().enumerate() {
            if i > 0 {
                writeln!(out)?;
            }
            match section {
                Section::Text(t) => writeln!(out, "{}", t.trim_end())?,
                Section::Table(t) => write!(out, "{t}")?,
            }
        }
        Ok(())
    }

    /// Writes each table as `<name>.csv` and each plot as `<name>.svg` into `dir` (created if
    /// missing); returns the paths written.
    pub fn write_files(&self, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create output folder {}", dir.display()))?;
        let mut written = Vec::new();
        let mut write = |name: String, contents: String| -> anyhow::Result<()> {
            let path = dir.join(name);
            std::fs::write(&path, contents)
                .with_context(|| format!("cannot write {}", path.display()))?;
            written.push(path);
            Ok(())
        };
        for table in self.tables() {
            write(format!("{}.csv", table.name), table.to_csv())?;
        }
        for plot in &self.plots {
            let svg = render_svg(plot).with_context(|| format!("plot {:?}", plot.name))?;
            write(format!("{}.svg", plot.name), svg)?;
        }
        Ok(written)
    }
}
