//! Preference pairs and versioned label sets.
//!
//! A label set is a JSON file:
//! ```json
//! { "format": "pbrl-preference-set", "version": 1, "labels": [ { ...one record... } ] }
//! ```
//! Every record carries its own provenance (dataset hash, segment length, teacher, strategy,
//! round, seed) so that labels can be pooled, audited and never applied to the wrong data.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::dataset::OfflineDataset;
use crate::error::{Error, Result};
use crate::segment::WeightedSegment;

/// Value of the `format` field of a label-set file.
pub const PREFERENCE_SET_FORMAT: &str = "pbrl-preference-set";
/// The label-set file version this build writes and reads.
pub const PREFERENCE_SET_VERSION: u32 = 1;

/// A teacher's answer to "which of the two segments is better?".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PreferenceLabel {
    /// The first segment is preferred.
    First,
    /// The second segment is preferred.
    Second,
    /// Neither is preferred.
    Tie,
}

impl PreferenceLabel {
    /// Probability that the first segment is preferred: 1, 0, or 0.5 for a tie (the target of
    /// the Bradley–Terry cross-entropy, Eq. 6).
    pub fn target(self) -> f64 {
        match self {
            PreferenceLabel::First => 1.0,
            PreferenceLabel::Second => 0.0,
            PreferenceLabel::Tie => 0.5,
        }
    }
}

/// Two query items to compare.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PreferencePair {
    /// First item.
    pub first: WeightedSegment,
    /// Second item.
    pub second: WeightedSegment,
}

/// One answered query with its provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelRecord {
    /// First item.
    pub first: WeightedSegment,
    /// Second item.
    pub second: WeightedSegment,
    /// The answer.
    pub label: PreferenceLabel,
    /// Hash of the dataset the segments index into.
    pub dataset_hash: String,
    /// Length of both segments.
    pub segment_length: usize,
    /// Who answered, e.g. `scripted`.
    pub teacher: String,
    /// Which strategy chose the pair, e.g. `uniform`.
    pub strategy: String,
    /// Query round (0-based) in which the pair was asked.
    pub round: usize,
    /// Seed of the run that asked.
    pub seed: u64,
}

impl LabelRecord {
    /// The pair this record answers.
    pub fn pair(&self) -> PreferencePair {
        PreferencePair {
            first: self.first.clone(),
            second: self.second.clone(),
        }
    }

    fn check(&self) -> std::result::Result<(), String> {
        for (name, item) in [("first", &self.first), ("second", &self.second)] {
            if item.segment.length != self.segment_length {
                return Err(format!(
                    "{name} segment has length {}, but segment_length is {}",
                    item.segment.length, self.segment_length
                ));
            }
            item.check().map_err(|e| format!("{name}: {e}"))?;
        }
        if self.segment_length == 0 {
            return Err("segment_length must be at least 1".into());
        }
        Ok(())
    }
}

/// An ordered collection of answered queries.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PreferenceSet {
    records: Vec<LabelRecord>,
}

#[derive(Serialize)]
struct FileOut<'a> {
    format: &'static str,
    version: u32,
    labels: &'a [LabelRecord],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileIn {
    format: String,
    version: u32,
    labels: Vec<serde_json::Value>,
}

impl PreferenceSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a record after checking its internal consistency.
    pub fn push(&mut self, record: LabelRecord) -> Result<()> {
        record.check().map_err(|problem| Error::InvalidEntry {
            source_name: "<memory>".into(),
            entry: self.records.len(),
            problem,
        })?;
        self.records.push(record);
        Ok(())
    }

    /// The records, in the order they were asked.
    pub fn records(&self) -> &[LabelRecord] {
        &self.records
    }

    /// Number of labels.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// True when there are no labels.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Checks that every record refers to `dataset`: same hash, segments in range.
    pub fn validate_for(&self, dataset: &OfflineDataset) -> Result<()> {
        self.validate_named(dataset, "<memory>")
    }

    fn validate_named(&self, dataset: &OfflineDataset, source_name: &str) -> Result<()> {
        for (entry, r) in self.records.iter().enumerate() {
            let fail = |problem: String| Error::InvalidEntry {
                source_name: source_name.to_string(),
                entry,
                problem,
            };
            if r.dataset_hash != dataset.hash() {
                return Err(fail(format!(
                    "dataset_hash {} does not match the dataset's hash {}",
                    r.dataset_hash,
                    dataset.hash()
                )));
            }
            for (name, item) in [("first", &r.first), ("second", &r.second)] {
                dataset
                    .check_segment(&item.segment)
                    .map_err(|e| fail(format!("{name}: {e}")))?;
            }
        }
        Ok(())
    }

    /// The JSON text of the file format.
    pub fn to_json(&self) -> String {
        let out = FileOut {
            format: PREFERENCE_SET_FORMAT,
            version: PREFERENCE_SET_VERSION,
            labels: &self.records,
        };
        // Serialising plain structs of numbers and strings cannot fail.
        serde_json::to_string_pretty(&out).unwrap_or_default()
    }

    /// Parses the JSON text of the file format; `source_name` appears in errors.
    pub fn from_json(text: &str, source_name: &Path) -> Result<Self> {
        let parse = |message: String| Error::Parse {
            path: source_name.to_path_buf(),
            message,
        };
        // Read the envelope first so that a version mismatch is reported as such, not as an
        // unknown field of some entry.
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| parse(e.to_string()))?;
        if let Some(v) = value.get("version").and_then(serde_json::Value::as_u64) {
            if v != u64::from(PREFERENCE_SET_VERSION) {
                return Err(Error::Version {
                    path: source_name.to_path_buf(),
                    expected: PREFERENCE_SET_VERSION,
                    found: u32::try_from(v).unwrap_or(u32::MAX),
                });
            }
        }
        let file: FileIn = serde_json::from_value(value).map_err(|e| parse(e.to_string()))?;
        if file.version != PREFERENCE_SET_VERSION {
            return Err(Error::Version {
                path: source_name.to_path_buf(),
                expected: PREFERENCE_SET_VERSION,
                found: file.version,
            });
        }
        if file.format != PREFERENCE_SET_FORMAT {
            return Err(parse(format!(
                "field `format` is {:?}, expected {PREFERENCE_SET_FORMAT:?}",
                file.format
            )));
        }
        let name = source_name.display().to_string();
        let mut records = Vec::with_capacity(file.labels.len());
        for (entry, v) in file.labels.into_iter().enumerate() {
            let fail = |problem: String| Error::InvalidEntry {
                source_name: name.clone(),
                entry,
                problem,
            };
            let record: LabelRecord = serde_json::from_value(v).map_err(|e| fail(e.to_string()))?;
            record.check().map_err(fail)?;
            records.push(record);
        }
        Ok(Self { records })
    }

    /// Reads a label-set file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_json(&text, path)
    }

    /// Reads a label-set file and checks it against the dataset it labels.
    pub fn load_for(path: impl AsRef<Path>, dataset: &OfflineDataset) -> Result<Self> {
        let path = path.as_ref();
        let set = Self::load(path)?;
        set.validate_named(dataset, &path.display().to_string())?;
        Ok(set)
    }

    /// Writes the file atomically (temporary file, fsync, rename): an interrupted save never
    /// leaves a half-written label set behind.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let tmp = path.with_extension("json.tmp");
        let write = || -> std::io::Result<()> {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(self.to_json().as_bytes())?;
            f.write_all(b"\n")?;
            f.sync_all()?;
            std::fs::rename(&tmp, path)
        };
        write().map_err(|e| Error::io(path, e))
    }
}

impl<'a> IntoIterator for &'a PreferenceSet {
    type Item = &'a LabelRecord;
    type IntoIter = std::slice::Iter<'a, LabelRecord>;
    fn into_iter(self) -> Self::IntoIter {
        self.records.iter()
    }
}
