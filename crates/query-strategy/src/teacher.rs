//! Teachers: whoever answers "which of these two segments is better?".

use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use datasets::{LabelRecord, OfflineDataset, PreferenceLabel, PreferencePair};

use crate::error::{Error, Result};

/// A teacher's reply to one query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Answer {
    /// A preference label.
    Label(PreferenceLabel),
    /// The teacher declined to answer (the query still costs budget).
    Skip,
}

/// Answers preference queries.
pub trait Teacher {
    /// Name recorded with every label, e.g. `scripted`.
    fn name(&self) -> String;

    /// Answers one pair of items over `dataset`.
    fn answer(
        &mut self,
        dataset: &OfflineDataset,
        pair: &PreferencePair,
        rng: &mut StdRng,
    ) -> Result<Answer>;

    /// The only pairs this teacher can answer, when it cannot answer any pair (a
    /// [`crate::RecordedTeacher`] replaying a label file); strategies then choose among them
    /// ([`crate::choose`]). `None` (the default): any pair of the pool.
    fn answerable(&self) -> Option<&[PreferencePair]> {
        None
    }

    /// Called once an answer of this teacher is recorded: appended to the label set, and
    /// journalled and synced to disk when the loop has a journal. A person's answer is
    /// acknowledged here (a web page says "saved" only now). Not called for skips.
    fn on_recorded(&mut self, record: &LabelRecord) {
        let _ = record;
    }
}

/// The scripted oracle: compares the items' weighted true returns `Σ_h w_h r_h`; a tie when
/// they differ by at most `tie_threshold`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScriptedTeacher {
    /// Largest return difference answered as a tie (0: ties only on exact equality).
    pub tie_threshold: f64,
}

impl Default for ScriptedTeacher {
    fn default() -> Self {
        Self { tie_threshold: 0.0 }
    }
}

impl ScriptedTeacher {
    /// A scripted teacher with the given tie threshold (must be finite and non-negative).
    pub fn new(tie_threshold: f64) -> Result<Self> {
        if !(tie_threshold >= 0.0 && tie_threshold.is_finite()) {
            return Err(Error::Config {
                config: "scripted teacher",
                field: "tie_threshold",
                problem: format!("must be finite and >= 0, found {tie_threshold}"),
            });
        }
        Ok(Self { tie_threshold })
    }

    /// The label for two returns.
    pub fn label_for(&self, first: f64, second: f64) -> PreferenceLabel {
        let d = first - second;
        if d.abs() <= self.tie_threshold {
            PreferenceLabel::Tie
        } else if d > 0.0 {
            PreferenceLabel::First
        } else {
            PreferenceLabel::Second
        }
    }
}

impl Teacher for ScriptedTeacher {
    fn name(&self) -> String {
        "scripted".into()
    }

    fn answer(
        &mut self,
        dataset: &OfflineDataset,
        pair: &PreferencePair,
        _rng: &mut StdRng,
    ) -> Result<Answer> {
        let a = dataset.true_return(&pair.first, "the scripted teacher")?;
        let b = dataset.true_return(&pair.second, "the scripted teacher")?;
        Ok(Answer::Label(self.label_for(a, b)))
    }
}
