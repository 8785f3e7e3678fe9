//! The label journal: an append-only JSON-lines file to which every answer is written and
//! synced the moment it is given, so an interrupted labelling session loses nothing and
//! resumes where it stopped.
//!
//! Line 1 is a header `{"format": "pbrl-label-journal", "version": 1, "dataset_hash": ...}`;
//! every further line is one [`LabelRecord`]. A line cut short by a crash (no trailing
//! newline) is the only damage a kill can do; opening the journal drops it, with a warning,
//! and every complete line before it is kept.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dataset::OfflineDataset;
use crate::error::{Error, Result};
use crate::preference::{LabelRecord, PreferenceSet};

/// Value of the header's `format` field.
pub const JOURNAL_FORMAT: &str = "pbrl-label-journal";
/// The journal version this build writes and reads.
pub const JOURNAL_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    format: String,
    version: u32,
    dataset_hash: String,
}

/// An open label journal.
#[derive(Debug)]
pub struct LabelJournal {
    path: PathBuf,
    file: File,
}

impl LabelJournal {
    /// Opens (or creates) the journal at `path` for labels of `dataset` and returns it with
    /// the labels it already holds, validated against the dataset.
    pub fn open(path: impl AsRef<Path>, dataset: &OfflineDataset) -> Result<(Self, PreferenceSet)> {
        let path = path.as_ref().to_path_buf();
        let name = path.display().to_string();
        let io = |e| Error::io(&path, e);
        let mut labels = PreferenceSet::new();
        if path.exists() {
            let reader = BufReader::new(File::open(&path).map_err(io)?);
            let mut raw = Vec::new();
            let mut reader = reader;
            let mut line_no = 0usize;
            let mut good_len = 0u64;
            loop {
                raw.clear();
                let n = reader.read_until(b'\n', &mut raw).map_err(io)?;
                if n == 0 {
                    break;
                }
                if raw.last() != Some(&b'\n') {
                    tracing::warn!(journal = %name, line = line_no + 1, "dropping a line cut short by an interruption");
                    break;
                }
                let text = String::from_utf8_lossy(&raw);
                if line_no == 0 {
                    let h: Header = crate::json::from_str(&text).map_err(|e| Error::Parse {
                        path: path.clone(),
                        message: format!("journal header: {e}"),
                    })?;
                    if h.format != JOURNAL_FORMAT || h.version != JOURNAL_VERSION {
                        return Err(Error::Parse {
                            path: path.clone(),
                            message: format!(
                                "journal header declares {:?} version {}, expected {JOURNAL_FORMAT:?} version {JOURNAL_VERSION}",
                                h.format, h.version
                            ),
                        });
                    }
                    if h.dataset_hash != dataset.hash() {
                        return Err(Error::InvalidEntry {
                            source_name: name.clone(),
                            entry: 0,
                            problem: format!(
                                "journal is for dataset {}, not {}",
                                h.dataset_hash,
                                dataset.hash()
                            ),
                        });
                    }
                } else {
                    let record: LabelRecord =
                        crate::json::from_str(&text).map_err(|problem| Error::InvalidEntry {
                            source_name: name.clone(),
                            entry: line_no - 1,
                            problem,
                        })?;
                    labels.push(record).map_err(|e| match e {
                        Error::InvalidEntry { problem, .. } => Error::InvalidEntry {
                            source_name: name.clone(),
                            entry: line_no - 1,
                            problem,
                        },
                        other => other,
                    })?;
                }
                good_len += n as u64;
                line_no += 1;
            }
            labels.validate_for(dataset)?;
            let file = OpenOptions::new().write(true).open(&path).map_err(io)?;
            // Cut a torn tail so the next append starts on a fresh line.
            file.set_len(good_len).map_err(io)?;
            let mut journal = Self {
                path: path.clone(),
                file,
            };
            if line_no == 0 {
                journal.write_header(dataset)?;
            }
            use std::io::Seek;
            journal.file.seek(std::io::SeekFrom::End(0)).map_err(io)?;
            Ok((journal, labels))
        } else {
            let file = OpenOptions::new()
                .create_new(true)
                .write(true)
                .open(&path)
                .map_err(io)?;
            let mut journal = Self {
                path: path.clone(),
                file,
            };
            journal.write_header(dataset)?;
            Ok((journal, labels))
        }
    }

    fn write_header(&mut self, dataset: &OfflineDataset) -> Result<()> {
        let header = Header {
            format: JOURNAL_FORMAT.into(),
            version: JOURNAL_VERSION,
            dataset_hash: dataset.hash().into(),
        };
        let line = serde_json::to_string(&header).unwrap_or_default();
        self.write_line(&line)
    }

    fn write_line(&mut self, line: &str) -> Result<()> {
        let mut buf = Vec::with_capacity(line.len() + 1);
        buf.extend_from_slice(line.as_bytes());
        buf.push(b'\n');
        self.file
            .write_all(&buf)
            .and_then(|()| self.file.sync_data())
            .map_err(|e| Error::io(&self.path, e))
    }

    /// Appends one answered query and syncs it to disk before returning.
    pub fn append(&mut self, record: &LabelRecord) -> Result<()> {
        let line = serde_json::to_string(record).unwrap_or_default();
        self.write_line(&line)
    }

    /// The journal's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}
