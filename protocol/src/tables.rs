//! CSV files, read and written with the `csv` crate: rows are `serde` structs (or
//! tuples) under a header of column names, and the writer refuses a row whose number of
//! fields differs from the header's, so a file's layout cannot drift from its header.
//!
//! - [`read_csv`]: a whole file, header and rows.
//! - [`CsvWriter`]: a file written row by row during a run, under `NAME.partial` until
//!   finished; [`CsvWriter::resume`] continues one of an interrupted run.
//! - [`csv_bytes`]: a whole small file at once (then [`crate::runtime::atomic_write`]).
//! - [`append_csv_row`]: one row appended to a log-like file (a supervisor's records).
//! - [`markdown`]: a Markdown table (with the `tabled` crate), for the reports.

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::config::ConfigError;
use crate::runtime::{tmp_path, ProcessError};

/// One row of a CSV file, read.
pub type CsvRecord = csv::StringRecord;

/// Reads a CSV file: its header and its rows. Rows may be short or long (an interrupted
/// write leaves a short last row); the caller checks what it uses.
pub fn read_csv(path: &Path) -> Result<(CsvRecord, Vec<CsvRecord>), ProcessError> {
    let undecodable = |e: csv::Error| ProcessError::undecodable(path, e);
    let mut reader = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .map_err(undecodable)?;
    let header = reader.headers().map_err(undecodable)?.clone();
    let rows = reader
        .records()
        .collect::<Result<Vec<_>, _>>()
        .map_err(undecodable)?;
    Ok((header, rows))
}

/// The numbers of a CSV column by name, as `f64` (`NaN` where a row has none).
pub fn column(header: &CsvRecord, rows: &[CsvRecord], name: &str) -> Option<Vec<f64>> {
    let i = header.iter().position(|c| c == name)?;
    Some(
        rows.iter()
            .map(|r| r.get(i).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN))
            .collect(),
    )
}

/// The column names a struct of scalar fields gives (its field names, serde renames
/// applied): what the tests hold a file's header constant against.
pub fn field_names<R: Serialize>(row: &R) -> Result<Vec<String>, csv::Error> {
    let mut out = csv::Writer::from_writer(Vec::new());
    out.serialize(row)?;
    let bytes = out
        .into_inner()
        .map_err(|e| csv::Error::from(e.into_error()))?;
    let mut reader = csv::Reader::from_reader(&bytes[..]);
    Ok(reader.headers()?.iter().map(str::to_string).collect())
}

/// A writer of rows without a header of its own: the header is written as the first
/// record, so the `csv` crate's check of equal record lengths covers every row.
fn writer<W: std::io::Write>(out: W) -> csv::Writer<W> {
    csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(out)
}

fn write_error(path: &Path, e: csv::Error) -> ProcessError {
    ProcessError::write(path, e.into())
}

/// A CSV file written row by row under `NAME.partial` and renamed to `NAME` when
/// finished, so a file under the final name is always complete. Each row is encoded in
/// memory first, checked against the header's length, and reaches the file only whole.
pub struct CsvWriter {
    path: PathBuf,
    tmp: PathBuf,
    out: BufWriter<File>,
    header: Vec<String>,
}

impl CsvWriter {
    pub fn create<S: AsRef<str>>(path: PathBuf, header: &[S]) -> Result<Self, ProcessError> {
        let tmp = tmp_path(&path);
        let file = File::create(&tmp).map_err(|e| ProcessError::write(&tmp, e))?;
        let header: Vec<String> = header.iter().map(|c| c.as_ref().to_string()).collect();
        let mut out = BufWriter::new(file);
        let bytes =
            csv_bytes(&header, std::iter::empty::<()>()).map_err(|e| write_error(&tmp, e))?;
        out.write_all(&bytes)
            .map_err(|e| ProcessError::write(&tmp, e))?;
        Ok(Self {
            path,
            tmp,
            out,
            header,
        })
    }

    /// Continues a CSV of an interrupted run: keeps the existing rows (from `NAME` or
    /// `NAME.partial`) whose integer column `column` (found by name in the existing
    /// file's header) satisfies `keep`, and appends after them. Rows to keep under
    /// another header (another version wrote them) are an error, not a silent mix of
    /// layouts; a file with nothing to keep is simply started anew.
    pub fn resume<S: AsRef<str>>(
        path: PathBuf,
        header: &[S],
        column: &str,
        keep: impl Fn(u64) -> bool,
    ) -> Result<Self, ProcessError> {
        let tmp = tmp_path(&path);
        let expected: Vec<&str> = header.iter().map(|c| c.as_ref()).collect();
        let (found, kept) = match [&path, &tmp].into_iter().find(|p| p.is_file()) {
            Some(existing) => {
                let (found, rows) = read_csv(existing)?;
                let index = found.iter().position(|c| c == column);
                let kept: Vec<CsvRecord> = rows
                    .into_iter()
                    .filter(|row| {
                        index
                            .and_then(|i| row.get(i))
                            .and_then(|v| v.parse::<u64>().ok())
                            .is_some_and(&keep)
                    })
                    .collect();
                (found.iter().map(str::to_string).collect(), kept)
            }
            None => (Vec::new(), Vec::new()),
        };
        if found != expected && !kept.is_empty() {
            return Err(ConfigError::Invalid(format!(
                "{}: written with another header, cannot continue it:\n  found    {}\n  expected {}",
                path.display(),
                found.join(","),
                expected.join(",")
            ))
            .into());
        }
        let mut w = Self::create(path, header)?;
        for row in &kept {
            w.write(&row.iter().collect::<Vec<&str>>())?;
        }
        Ok(w)
    }

    /// Appends one row: a struct (its fields in the header's order) or a tuple; arrays
    /// and vectors inside it give one column per element. A row of another length than
    /// the header is refused, and nothing of it is written.
    pub fn write(&mut self, row: &impl Serialize) -> Result<(), ProcessError> {
        let bytes = encode_row(&self.header, row).map_err(|e| write_error(&self.tmp, e))?;
        self.out
            .write_all(&bytes)
            .map_err(|e| ProcessError::write(&self.tmp, e))
    }

    /// Flushes buffered rows to the `.partial` file (before a checkpoint).
    pub fn flush(&mut self) -> Result<(), ProcessError> {
        self.out
            .flush()
            .map_err(|e| ProcessError::write(&self.tmp, e))
    }

    /// Flushes, syncs and renames the file to its final name.
    pub fn finish(mut self) -> Result<(), ProcessError> {
        self.flush()?;
        self.out
            .get_ref()
            .sync_all()
            .map_err(|e| ProcessError::write(&self.tmp, e))?;
        fs::rename(&self.tmp, &self.path).map_err(|e| ProcessError::write(&self.path, e))
    }
}

/// One row encoded as a CSV record, checked to have as many fields as `header`: the
/// `csv` crate refuses a record whose length differs from the one before it, so the
/// header is encoded first, and only the row's bytes are returned.
fn encode_row<S: AsRef<str>>(header: &[S], row: &impl Serialize) -> Result<Vec<u8>, csv::Error> {
    let mut out = writer(Vec::new());
    out.write_record(header.iter().map(|c| c.as_ref()))?;
    out.flush()?;
    let header_len = out.get_ref().len();
    out.serialize(row)?;
    let mut bytes = out
        .into_inner()
        .map_err(|e| csv::Error::from(e.into_error()))?;
    bytes.drain(..header_len);
    Ok(bytes)
}

/// A whole CSV file in memory: the header, then one record per row.
pub fn csv_bytes<S: AsRef<str>, R: Serialize>(
    header: &[S],
    rows: impl IntoIterator<Item = R>,
) -> Result<Vec<u8>, csv::Error> {
    let mut out = writer(Vec::new());
    out.write_record(header.iter().map(|c| c.as_ref()))?;
    for row in rows {
        out.serialize(row)?;
    }
    out.into_inner().map_err(|e| e.into_error().into())
}

/// Appends one row to `path`, writing `header` first when the file is new or empty.
///
/// A file that starts with another header (written by an older version, whose columns
/// differ) is not appended to: its rows would not line up with the new ones. It is set
/// aside, renamed to `STEM.old-K.EXT` with the first free `K`, and a new file is begun,
/// so nothing it holds is lost and a resumed run is not refused over a log file.
pub fn append_csv_row<S: AsRef<str>>(
    path: &Path,
    header: &[S],
    row: &impl Serialize,
) -> Result<(), ProcessError> {
    let row = encode_row(header, row).map_err(|e| write_error(path, e))?;
    let header_bytes =
        csv_bytes(header, std::iter::empty::<()>()).map_err(|e| write_error(path, e))?;
    let existing = match fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(ProcessError::read(path, e)),
    };
    let continues = !existing.is_empty() && existing.starts_with(&header_bytes);
    if !existing.is_empty() && !continues {
        let aside = set_aside_path(path);
        fs::rename(path, &aside).map_err(|e| ProcessError::write(&aside, e))?;
    }
    let bytes = match continues {
        true => row,
        false => [header_bytes, row].concat(),
    };
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| f.write_all(&bytes))
        .map_err(|e| ProcessError::write(path, e))
}

/// `dir/STEM.old-K.EXT` for the first `K` from 1 that names no file yet.
fn set_aside_path(path: &Path) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    (1..)
        .map(|k| path.with_file_name(format!("{stem}.old-{k}{ext}")))
        .find(|p| !p.exists())
        .expect("some K names no file")
}

/// A Markdown table of `header` and `rows` (GitHub's pipe table, columns padded to their
/// widest cell), ending in a newline.
pub fn markdown<S: AsRef<str>>(header: &[S], rows: &[Vec<String>]) -> String {
    let mut builder = tabled::builder::Builder::default();
    builder.push_record(header.iter().map(|h| h.as_ref().to_string()));
    for row in rows {
        builder.push_record(row.iter().cloned());
    }
    let mut table = builder.build();
    table.with(tabled::settings::Style::markdown());
    format!("{table}\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Row {
        update: u32,
        steps: u64,
        x: &'static str,
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pdc-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_resumed_csv_keeps_rows_by_the_named_column_and_refuses_another_layout() {
        let dir = dir("csv-resume");
        let path = dir.join("m.csv");
        fs::write(
            tmp_path(&path),
            "update,steps,x\n1,50,a\n2,100,b\n3,150,c\n",
        )
        .unwrap();
        let header = ["update", "steps", "x"];
        let mut w = CsvWriter::resume(path.clone(), &header, "steps", |s| s < 120).unwrap();
        w.write(&Row {
            update: 3,
            steps: 150,
            x: "C",
        })
        .unwrap();
        w.finish().unwrap();
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "update,steps,x\n1,50,a\n2,100,b\n3,150,C\n"
        );
        // Rows to keep under another header: an error naming both headers.
        let wider = ["update", "steps", "x", "y"];
        let Err(e) = CsvWriter::resume(path.clone(), &wider, "steps", |s| s < 120) else {
            panic!("another layout was continued")
        };
        assert!(e.to_string().contains("another header"), "{e}");
        // Nothing to keep: started anew under the new header.
        let w = CsvWriter::resume(path.clone(), &wider, "steps", |s| s < 10).unwrap();
        w.finish().unwrap();
        assert_eq!(fs::read_to_string(&path).unwrap(), "update,steps,x,y\n");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_row_is_visible_only_after_finish_and_must_fit_the_header() {
        let dir = dir("csv-write");
        let mut w = CsvWriter::create(dir.join("y.csv"), &["a", "b"]).unwrap();
        w.write(&(1u32, [2.5f32])).unwrap();
        assert!(!dir.join("y.csv").exists(), "not visible before finish");
        let Err(e) = w.write(&(1u32, 2u32, 3u32)) else {
            panic!("a row of three fields was written under two columns")
        };
        assert_eq!(e.exit_code(), 7, "{e}");
        w.finish().unwrap();
        assert_eq!(
            fs::read_to_string(dir.join("y.csv")).unwrap(),
            "a,b\n1,2.5\n"
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn whole_files_and_appended_rows_have_one_header() {
        let dir = dir("csv-append");
        let bytes = csv_bytes(&["name", "v"], [("a", 1.0f64), ("b,c", f64::NAN)]).unwrap();
        assert_eq!(
            String::from_utf8(bytes).unwrap(),
            "name,v\na,1.0\n\"b,c\",NaN\n"
        );
        let p = dir.join("log.csv");
        append_csv_row(&p, &["name", "code"], &("world", 0u8)).unwrap();
        append_csv_row(&p, &["name", "code"], &("agent-1", 3u8)).unwrap();
        assert_eq!(
            fs::read_to_string(&p).unwrap(),
            "name,code\nworld,0\nagent-1,3\n"
        );
        let (header, rows) = read_csv(&p).unwrap();
        assert_eq!(column(&header, &rows, "code"), Some(vec![0.0, 3.0]));
        assert!(append_csv_row(&p, &["name", "code"], &("x", 1u8, 2u8)).is_err());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_under_another_header_is_set_aside_not_appended_to() {
        let dir = dir("csv-append-header");
        let p = dir.join("starts.csv");
        append_csv_row(&p, &["time", "host"], &(1u64, "a")).unwrap();
        append_csv_row(&p, &["time", "host", "cpus"], &(2u64, "b", 4u8)).unwrap();
        append_csv_row(&p, &["time", "host", "cpus"], &(3u64, "b", 4u8)).unwrap();
        assert_eq!(
            fs::read_to_string(&p).unwrap(),
            "time,host,cpus\n2,b,4\n3,b,4\n"
        );
        assert_eq!(
            fs::read_to_string(dir.join("starts.old-1.csv")).unwrap(),
            "time,host\n1,a\n"
        );
        // A second change of header takes the next free name; the first stays.
        append_csv_row(&p, &["time"], &(4u64,)).unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "time\n4\n");
        assert_eq!(
            fs::read_to_string(dir.join("starts.old-2.csv")).unwrap(),
            "time,host,cpus\n2,b,4\n3,b,4\n"
        );
        assert!(dir.join("starts.old-1.csv").exists());
        // An old header that begins the new one ("time" of "time,x") is another header.
        append_csv_row(&p, &["time", "x"], &(5u64, 6u8)).unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "time,x\n5,6\n");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn markdown_tables_pad_columns_under_one_separator_line() {
        let rows = vec![
            vec!["multiwalker-3".to_string(), "1.5".to_string()],
            vec!["x".to_string(), "12.25".to_string()],
        ];
        let t = markdown(&["setting", "value"], &rows);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4, "{t}");
        assert!(
            lines[0].starts_with("| setting ") && lines[0].ends_with(" |"),
            "{t}"
        );
        assert!(lines[1].starts_with("|-") && !lines[1].contains(' '), "{t}");
        assert!(lines[2].contains("| multiwalker-3 | 1.5 "), "{t}");
        assert!(lines.iter().all(|l| l.len() == lines[0].len()), "{t}");
    }
}
