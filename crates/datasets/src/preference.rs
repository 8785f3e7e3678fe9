//! Preference pairs and versioned label sets.
//!
//! A label set is a JSON file:
//! ```json
//! { "format": "pbrl-preference-set", "version": 1, "labels": [ { ...one record... } ] }
//! ```
//! Every record carries its own provenance (dataset hash, segment length, teacher, strategy,
//! round, seed) so that labels can be pooled, audited and never applied to the wrong data.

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
        let file: FileIn = crate::json::from_value(value).map_err(parse)?;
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
            let record: LabelRecord = crate::json::from_value(v).map_err(fail)?;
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
        crate::atomic::write_atomic(path, (self.to_json() + "\n").as_bytes())
            .map_err(|e| Error::io(path, e))
    }
}

impl<'a> IntoIterator for &'a PreferenceSet {
    type Item = &'a LabelRecord;
    type IntoIter = std::slice::Iter<'a, LabelRecord>;
    fn into_iter(self) -> Self::IntoIter {
        self.records.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::Segment;
    use crate::testing::tiny;
    use std::path::PathBuf;

    fn record(ds: &OfflineDataset) -> LabelRecord {
        LabelRecord {
            first: WeightedSegment::weighted(Segment::new(0, 0, 2), vec![0.5, -1.0]).unwrap(),
            second: WeightedSegment::unweighted(Segment::new(1, 2, 2)),
            label: PreferenceLabel::Second,
            dataset_hash: ds.hash().into(),
            segment_length: 2,
            teacher: "scripted".into(),
            strategy: "uniform".into(),
            round: 0,
            seed: 42,
        }
    }

    fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn round_trips_through_a_file() {
        let ds = tiny();
        let mut set = PreferenceSet::new();
        set.push(record(&ds)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("labels.json");
        set.save(&path).unwrap();
        assert_eq!(PreferenceSet::load_for(&path, &ds).unwrap(), set);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("\"version\": 1") && text.contains("\"weights\""));
    }

    #[test]
    fn malformed_files_fail_naming_file_entry_and_problem() {
        let ds = tiny();
        let mut set = PreferenceSet::new();
        set.push(record(&ds)).unwrap();
        set.push(record(&ds)).unwrap();
        let good = set.to_json();
        let dir = tempfile::tempdir().unwrap();

        let p = write(
            &dir,
            "v2.json",
            &good.replace("\"version\": 1", "\"version\": 2"),
        );
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("v2.json") && e.contains("unsupported preference-set version 2"),
            "{e}"
        );

        let p = write(
            &dir,
            "unknown.json",
            &good.replacen("\"round\": 0", "\"round\": 0, \"colour\": 3", 2),
        );
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("unknown.json")
                && e.contains("entry 0")
                && e.contains("unknown field `colour`"),
            "{e}"
        );

        // A wrong type names the field inside the entry.
        let p = write(
            &dir,
            "type.json",
            &good.replacen("\"round\": 0", "\"round\": \"zero\"", 1),
        );
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("type.json")
                && e.contains("entry 0")
                && e.contains("at round: invalid type"),
            "{e}"
        );

        // Entry 1's first segment points at episode 7 of a 2-episode dataset.
        let mut bad = set.clone();
        bad.records[1].first.segment.episode = 7;
        let p = write(&dir, "range.json", &bad.to_json());
        let e = PreferenceSet::load_for(&p, &ds).unwrap_err().to_string();
        assert!(
            e.contains("range.json")
                && e.contains("entry 1")
                && e.contains("episode index 7 out of range"),
            "{e}"
        );

        // Entry 1 starts too late in its episode.
        let mut bad = set.clone();
        bad.records[1].second.segment.start = 3;
        let p = write(&dir, "late.json", &bad.to_json());
        let e = PreferenceSet::load_for(&p, &ds).unwrap_err().to_string();
        assert!(
            e.contains("entry 1") && e.contains("episode length 4"),
            "{e}"
        );

        // Weights shorter than the segment.
        let mut bad = set.clone();
        bad.records[0].first.weights = Some(vec![1.0]);
        let p = write(&dir, "weights.json", &bad.to_json());
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("entry 0") && e.contains("expected 2 weights") && e.contains("found 1"),
            "{e}"
        );

        // A segment whose length disagrees with segment_length.
        let mut bad = set.clone();
        bad.records[1].segment_length = 3;
        let p = write(&dir, "length.json", &bad.to_json());
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("entry 1") && e.contains("segment_length is 3"),
            "{e}"
        );

        // Labels for another dataset.
        let mut bad = set.clone();
        bad.records[0].dataset_hash = "fnv1a64:0000000000000000".into();
        let p = write(&dir, "hash.json", &bad.to_json());
        let e = PreferenceSet::load_for(&p, &ds).unwrap_err().to_string();
        assert!(e.contains("entry 0") && e.contains("does not match"), "{e}");

        let p = write(&dir, "broken.json", "{ \"format\": ");
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(e.contains("broken.json") && e.contains("line 1"), "{e}");

        let p = write(
            &dir,
            "label.json",
            &good.replacen("\"label\": \"second\"", "\"label\": \"worse\"", 1),
        );
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("entry 0") && e.contains("unknown variant `worse`"),
            "{e}"
        );

        // An unknown field inside a segment item.
        let p = write(
            &dir,
            "item.json",
            &good.replacen("\"episode\": 1", "\"episode\": 1, \"epsiode\": 2", 1),
        );
        let e = PreferenceSet::load(&p).unwrap_err().to_string();
        assert!(e.contains("entry 0") && e.contains("epsiode"), "{e}");

        let missing = dir.path().join("missing.json");
        let e = PreferenceSet::load(&missing).unwrap_err().to_string();
        assert!(e.contains("missing.json"), "{e}");
    }
}
