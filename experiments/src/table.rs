//! The CSV every experiment writes: a header row and one row per
//! measurement, text or numbers. Wig and strategy names are checked to hold
//! no comma or quote, so no field ever needs quoting; reading a table back
//! is what the tests of each experiment's claims do.

use std::fmt::Write as _;
use std::path::Path;

/// One experiment's data.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    columns: Vec<String>,
    rows: Vec<Vec<String>>,
}

/// A table that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A row does not have a field for every column, or the file is empty.
    #[error("{path} line {line}: {reason}")]
    Malformed {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
}

impl Table {
    /// An empty table with these columns.
    pub fn new(columns: &[&str]) -> Table {
        Table {
            columns: columns.iter().map(|c| c.to_string()).collect(),
            rows: vec![],
        }
    }

    /// Appends a row; numbers are written with enough digits to read back exactly.
    ///
    /// # Panics
    /// If the row does not have one field per column: that is a bug in the experiment.
    pub fn push(&mut self, row: &[Field]) {
        assert_eq!(row.len(), self.columns.len(), "one field per column");
        self.rows.push(row.iter().map(Field::to_string).collect());
    }

    /// The number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True when there is no row.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Every row, each as a [`Row`] that reads fields by column name.
    pub fn rows(&self) -> impl Iterator<Item = Row<'_>> {
        self.rows.iter().map(|fields| Row {
            table: self,
            fields,
        })
    }

    /// The table as CSV text.
    pub fn to_csv(&self) -> String {
        let mut out = self.columns.join(",");
        out.push('\n');
        for row in &self.rows {
            let _ = writeln!(out, "{}", row.join(","));
        }
        out
    }

    /// Writes the table to `path` as CSV.
    pub fn write(&self, path: &Path) -> Result<(), TableError> {
        std::fs::write(path, self.to_csv()).map_err(|source| TableError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads a table [`write`](Self::write) wrote.
    pub fn read(path: &Path) -> Result<Table, TableError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| TableError::Io {
            path: name.clone(),
            source,
        })?;
        Table::parse(&text, &name)
    }

    /// Parses CSV text already read (a caller that had to look at the
    /// file's bytes first to tell what kind of file it is); `name` names it
    /// in errors.
    pub fn parse(text: &str, name: &str) -> Result<Table, TableError> {
        let name = name.to_string();
        let mut lines = text.lines();
        let malformed = |line, reason: String| TableError::Malformed {
            path: name.clone(),
            line,
            reason,
        };
        let header = lines
            .next()
            .ok_or_else(|| malformed(1, "no header".into()))?;
        let columns: Vec<String> = header.split(',').map(str::to_string).collect();
        let mut rows = vec![];
        for (i, line) in lines.enumerate() {
            let fields: Vec<String> = line.split(',').map(str::to_string).collect();
            if fields.len() != columns.len() {
                return Err(malformed(
                    i + 2,
                    format!("{} fields for {} columns", fields.len(), columns.len()),
                ));
            }
            rows.push(fields);
        }
        Ok(Table { columns, rows })
    }

    fn index(&self, column: &str) -> usize {
        self.columns
            .iter()
            .position(|c| c == column)
            .unwrap_or_else(|| panic!("no column {column:?} in {:?}", self.columns))
    }
}

/// One field of a row being written.
#[derive(Debug, Clone, PartialEq)]
pub enum Field {
    /// A name.
    Text(String),
    /// A measurement.
    Number(f64),
}

impl std::fmt::Display for Field {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Field::Text(text) => f.write_str(text),
            Field::Number(n) => write!(f, "{n}"),
        }
    }
}

impl From<&str> for Field {
    fn from(text: &str) -> Field {
        Field::Text(text.to_string())
    }
}

impl From<f64> for Field {
    fn from(n: f64) -> Field {
        Field::Number(n)
    }
}

impl From<usize> for Field {
    fn from(n: usize) -> Field {
        Field::Number(n as f64)
    }
}

/// A row read by column name.
#[derive(Debug, Clone, Copy)]
pub struct Row<'a> {
    table: &'a Table,
    fields: &'a [String],
}

impl Row<'_> {
    /// The field in `column` as text.
    pub fn text(&self, column: &str) -> &str {
        &self.fields[self.table.index(column)]
    }

    /// The field in `column` as a number; NaN if it is not one.
    pub fn number(&self, column: &str) -> f64 {
        self.text(column).parse().unwrap_or(f64::NAN)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_reads_back_as_written() {
        let mut table = Table::new(&["wig", "peak_n"]);
        table.push(&["coily-200".into(), 9.876_543_210_123.into()]);
        table.push(&["straight-300".into(), 0.1.into()]);
        let dir = std::env::temp_dir().join(format!("detangle-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.csv");
        table.write(&path).unwrap();
        let back = Table::read(&path).unwrap();
        assert_eq!(back, table);
        let first = back.rows().next().unwrap();
        assert_eq!(first.text("wig"), "coily-200");
        assert_eq!(first.number("peak_n"), 9.876_543_210_123);
        std::fs::write(&path, "a,b\n1\n").unwrap();
        let err = Table::read(&path).unwrap_err().to_string();
        assert!(err.ends_with("line 2: 1 fields for 2 columns"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn parsed_text_names_its_origin() {
        let table = Table::parse("a,b\n1,2\n", "points.csv").unwrap();
        assert_eq!(table.rows().next().unwrap().number("b"), 2.0);
        let err = Table::parse("a,b\n1\n", "points.csv").unwrap_err();
        assert_eq!(err.to_string(), "points.csv line 2: 1 fields for 2 columns");
    }
}
