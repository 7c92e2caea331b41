//! A table of already formatted cells, printed aligned for people and written as CSV for tools.
//! The same cells go to both, so the CSV says exactly what was printed (units in the headers).

use std::fmt;

#[derive(Debug, Clone)]
pub struct Table {
    /// File stem of the CSV (`<name>.csv`).
    pub name: String,
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new(name: &str, title: &str, columns: &[&str]) -> Self {
        Table {
            name: name.into(),
            title: title.into(),
            columns: columns.iter().map(|c| c.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    pub fn push(&mut self, row: Vec<String>) {
        debug_assert_eq!(row.len(), self.columns.len(), "{}: row width", self.name);
        self.rows.push(row);
    }

    /// RFC 4180: a header line, then one line per row; cells with commas, quotes or line breaks
    /// quoted.
    pub fn to_csv(&self) -> String {
        let line = |cells: &[String]| {
            cells
                .iter()
                .map(|c| csv_cell(c))
                .collect::<Vec<_>>()
                .join(",")
        };
        let mut out = line(&self.columns);
        out.push('\n');
        for row in &self.rows {
            out.push_str(&line(row));
            out.push('\n');
        }
        out
    }
}

fn csv_cell(cell: &str) -> String {
    if cell.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", cell.replace('"', "\"\""))
    } else {
        cell.to_string()
    }
}

impl fmt::Display for Table {
    /// The title, then the columns: the first (it names the row) and any that are not all
    /// numbers left-aligned, the others right-aligned.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let width = |i: usize| {
            std::iter::once(&self.columns[i])
                .chain(self.rows.iter().map(|r| &r[i]))
                .map(|c| c.chars().count())
                .max()
                .unwrap_or(0)
        };
        let widths: Vec<usize> = (0..self.columns.len()).map(width).collect();
        // Numbers right-aligned (they line up on their last digit), words and vectors left.
        let numeric: Vec<bool> = (0..self.columns.len())
            .map(|i| {
                i > 0
                    && self.rows.iter().all(|r| {
                        r[i].parse::<f64>().is_ok() || matches!(r[i].as_str(), "-" | "unobserved")
                    })
            })
            .collect();
        writeln!(f, "{}", self.title)?;
        let line = |f: &mut fmt::Formatter<'_>, cells: &[String]| -> fmt::Result {
            let mut text = String::new();
            for (i, (cell, w)) in cells.iter().zip(&widths).enumerate() {
                let pad = " ".repeat(w - cell.chars().count());
                if numeric[i] {
                    text.push_str(&format!("  {pad}{cell}"));
                } else {
                    text.push_str(&format!("  {cell}{pad}"));
                }
            }
            writeln!(f, "{}", text.trim_end())
        };
        line(f, &self.columns)?;
        let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
        line(f, &rule)?;
        for row in &self.rows {
            line(f, row)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_quotes_what_needs_quoting_and_text_aligns() {
        let mut t = Table::new("t", "A table", &["name", "σ (mm)"]);
        t.push(vec!["a, b".into(), "1.5".into()]);
        t.push(vec!["say \"hi\"".into(), "10.25".into()]);
        assert_eq!(
            t.to_csv(),
            "name,σ (mm)\n\"a, b\",1.5\n\"say \"\"hi\"\"\",10.25\n"
        );
        let text = t.to_string();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "A table");
        assert!(lines[3].ends_with("  1.5") && lines[4].ends_with("10.25"));
        assert_eq!(lines[3].chars().count(), lines[4].chars().count());
    }
}
