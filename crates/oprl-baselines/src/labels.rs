//! Recorded human labels as a cell's teacher (`--labels pt:DIR` / `--labels unirlhf:DIR`):
//! where each task's label files are, how long their segments are, and their import into a
//! [`PreferenceSet`] over the task's dataset. The queries are then answered from the labels
//! (a [`query_strategy::RecordedTeacher`]), the strategies choosing among the recorded pairs.
//!
//! The two layouts are those of the official releases:
//!
//! - **Preference Transformer** (`human_label/` of its repository): one folder per D4RL
//!   dataset, `DIR/antmaze-medium-play-v2/{indices_num1000, indices_2_num1000, label_human}`;
//!   segments of 100 steps (PT's `query_len` for AntMaze; `--segment-length` says otherwise);
//! - **Uni-RLHF** (its `crowdsource_human_labels/`): `DIR/<dataset>_human_labels/` with
//!   `human_label_…_num_<N>_len_<L>_…`, `indices_1_…`, `indices_2_…`; the segment length is
//!   the file name's `len_<L>`.
//!
//! - **pbrl** (`pbrl:FILE`): the project's own label file (a labelling session's
//!   `labels.json`), checked against the dataset's hash.
//!
//! The first two index segments by their start in `d4rl.qlearning_dataset`'s flat order of the D4RL
//! file: labels apply to the D4RL files, not to Minari's re-collected datasets.

use std::fmt;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use datasets::{ImportReport, OfflineDataset, PreferenceSet, UniRlhfLabels};

use crate::error::{Error, Result};

/// The Preference Transformer's query length for its AntMaze (and MuJoCo) human labels.
pub const PT_SEGMENT_LENGTH: usize = 100;

/// Which release's files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LabelFormat {
    /// The Preference Transformer's `indices_num*`, `indices_2_num*`, `label_human`.
    Pt,
    /// Uni-RLHF's `human_label_*`, `indices_1_*`, `indices_2_*`.
    Unirlhf,
    /// pbrl's own label file (`labels.json` of a labelling session or a run): one file, over
    /// the dataset whose hash it records.
    Pbrl,
}

/// A directory of recorded labels, one set per task.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelSource {
    /// The release's layout.
    pub format: LabelFormat,
    /// The root holding one label folder per dataset.
    pub dir: PathBuf,
}

/// A task's recorded labels, imported.
#[derive(Debug, Clone)]
pub struct RecordedLabels {
    /// The labels, in the files' order.
    pub labels: PreferenceSet,
    /// What the import did (skipped queries with their reasons).
    pub report: ImportReport,
    /// Their segment length.
    pub segment_length: usize,
    /// The folder they were read from.
    pub dir: PathBuf,
}

impl fmt::Display for LabelSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let tag = match self.format {
            LabelFormat::Pt => "pt",
            LabelFormat::Unirlhf => "unirlhf",
            LabelFormat::Pbrl => "pbrl",
        };
        write!(f, "{tag}:{}", self.dir.display())
    }
}

impl LabelSource {
    /// Parses `pt:DIR` or `unirlhf:DIR` (the directory is not checked here).
    pub fn parse(s: &str) -> Result<LabelSource> {
        let fail = |problem: String| Error::Config {
            config: "labels",
            field: "source",
            problem,
        };
        let (tag, dir) = s.split_once(':').ok_or_else(|| {
            fail(format!(
                "expected `pt:DIR`, `unirlhf:DIR` or `pbrl:FILE`, found `{s}` (no format \
                 before the path)"
            ))
        })?;
        let format = match tag {
            "pt" => LabelFormat::Pt,
            "unirlhf" | "uni-rlhf" => LabelFormat::Unirlhf,
            "pbrl" => LabelFormat::Pbrl,
            other => {
                return Err(fail(format!(
                    "unknown label format `{other}`; expected `pt`, `unirlhf` or `pbrl`"
                )))
            }
        };
        if dir.is_empty() {
            return Err(fail(format!("`{s}` names no directory")));
        }
        Ok(LabelSource {
            format,
            dir: PathBuf::from(dir),
        })
    }

    /// The folder holding the labels of dataset `name` (e.g. `antmaze-medium-play-v2`); a
    /// pbrl label file is the file itself, whatever the task.
    pub fn folder(&self, name: &str) -> PathBuf {
        match self.format {
            LabelFormat::Pt => self.dir.join(name),
            LabelFormat::Unirlhf => self.dir.join(format!("{name}_human_labels")),
            LabelFormat::Pbrl => self.dir.clone(),
        }
    }

    /// Whether labels for dataset `name` are there.
    pub fn has(&self, name: &str) -> bool {
        match self.format {
            LabelFormat::Pbrl => self.dir.is_file(),
            _ => self.folder(name).is_dir(),
        }
    }

    /// The segment length of dataset `name`'s labels: `requested` when given (a Uni-RLHF
    /// file name that says otherwise is an error at import), else what the release uses.
    pub fn segment_length(&self, name: &str, requested: Option<usize>) -> Result<usize> {
        let folder = self.folder(name);
        match self.format {
            LabelFormat::Pt => Ok(requested.unwrap_or(PT_SEGMENT_LENGTH)),
            LabelFormat::Pbrl => {
                let set = PreferenceSet::load(&self.dir)?;
                let named = set.records().first().map(|r| r.segment_length);
                match (named, requested) {
                    (Some(n), Some(r)) if n != r => Err(Error::Config {
                        config: "labels",
                        field: "segment_length",
                        problem: format!(
                            "{} holds segments of {n} steps, but {r} was asked for",
                            self.dir.display()
                        ),
                    }),
                    (Some(n), _) => Ok(n),
                    (None, _) => Err(Error::Config {
                        config: "labels",
                        field: "file",
                        problem: format!("{} holds no labels", self.dir.display()),
                    }),
                }
            }
            LabelFormat::Unirlhf if requested.is_some() => Ok(requested.unwrap_or_default()),
            LabelFormat::Unirlhf => {
                let named = datasets::unirlhf_segment_length(&folder, UniRlhfLabels::Human)?;
                named.ok_or_else(|| Error::Config {
                    config: "labels",
                    field: "segment_length",
                    problem: format!(
                        "{}: the label file name carries no `len_<n>`; give the segment \
                         length with --segment-length",
                        folder.display()
                    ),
                })
            }
        }
    }

    /// Imports dataset `name`'s labels over `dataset` (segments of `requested` steps when
    /// given, else the release's length). Queries whose segments cross an episode end in
    /// the flat order are skipped and listed in the report; none left is an error.
    pub fn import(
        &self,
        name: &str,
        dataset: &OfflineDataset,
        requested: Option<usize>,
    ) -> Result<RecordedLabels> {
        let dir = self.folder(name);
        if !self.has(name) {
            return Err(Error::Config {
                config: "labels",
                field: "dir",
                problem: format!(
                    "no labels for {name} under {} (looked for {})",
                    self.dir.display(),
                    dir.display()
                ),
            });
        }
        let segment_length = self.segment_length(name, requested)?;
        let indexing = datasets::FlatIndexing::QlearningDataset;
        let (labels, report) = match self.format {
            LabelFormat::Pt => datasets::import_pt_labels(&dir, dataset, segment_length, indexing)?,
            LabelFormat::Unirlhf => datasets::import_unirlhf_labels(
                &dir,
                dataset,
                segment_length,
                UniRlhfLabels::Human,
                indexing,
            )?,
            LabelFormat::Pbrl => {
                let set = PreferenceSet::load_for(&dir, dataset)?;
                let report = ImportReport {
                    queries: set.len(),
                    imported: set.len(),
                    ties: set
                        .records()
                        .iter()
                        .filter(|r| r.label == datasets::PreferenceLabel::Tie)
                        .count(),
                    skipped: Vec::new(),
                };
                (set, report)
            }
        };
        if labels.is_empty() {
            return Err(Error::Config {
                config: "labels",
                field: "dir",
                problem: format!(
                    "{}: none of its {} queries maps onto segments of {name} ({} skipped; \
                     the first: {})",
                    dir.display(),
                    report.queries,
                    report.skipped.len(),
                    report
                        .skipped
                        .first()
                        .map(|(i, why)| format!("query {i}: {why}"))
                        .unwrap_or_default()
                ),
            });
        }
        Ok(RecordedLabels {
            labels,
            report,
            segment_length,
            dir,
        })
    }
}

/// The absolute form of `source`, its directory checked (cells computed elsewhere, a
/// cluster's array tasks, must find it).
pub fn absolute(source: &LabelSource) -> Result<LabelSource> {
    let dir = std::fs::canonicalize(&source.dir).map_err(|e| Error::Config {
        config: "labels",
        field: "dir",
        problem: format!("{}: {e}", source.dir.display()),
    })?;
    let expected_dir = source.format != LabelFormat::Pbrl;
    if dir.is_dir() != expected_dir {
        return Err(Error::Config {
            config: "labels",
            field: "dir",
            problem: format!(
                "{}: not a {}",
                source.dir.display(),
                if expected_dir {
                    "directory"
                } else {
                    "label file"
                }
            ),
        });
    }
    Ok(LabelSource {
        format: source.format,
        dir,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn sources_parse_and_name_their_folders() {
        let pt = LabelSource::parse("pt:/data/human_label").unwrap();
        assert_eq!(pt.format, LabelFormat::Pt);
        assert_eq!(
            pt.folder("antmaze-medium-play-v2"),
            Path::new("/data/human_label/antmaze-medium-play-v2")
        );
        assert_eq!(pt.to_string(), "pt:/data/human_label");
        let u = LabelSource::parse("unirlhf:labels").unwrap();
        assert_eq!(
            u.folder("antmaze-umaze-v2"),
            Path::new("labels/antmaze-umaze-v2_human_labels")
        );
        for bad in ["labels", "csv:/x", "pt:"] {
            let e = LabelSource::parse(bad).unwrap_err().to_string();
            assert!(e.contains("labels"), "{bad}: {e}");
        }
        assert_eq!(pt.segment_length("x", None).unwrap(), PT_SEGMENT_LENGTH);
        assert_eq!(pt.segment_length("x", Some(50)).unwrap(), 50);
    }
}
