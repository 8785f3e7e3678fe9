//! Labels given before the run: a [`RecordedTeacher`] replays a label file (the Preference
//! Transformer's or Uni-RLHF's human labels, imported with `datasets::import_pt_labels` /
//! `import_unirlhf_labels`). It can answer only the pairs it holds, so the strategies choose
//! among those ([`crate::choose`]): a budget of 10 takes the 10 recorded pairs the strategy
//! ranks first, which is how an active strategy is run on a fixed human-labelled pool.

use std::collections::HashMap;

use rand::rngs::StdRng;

use datasets::{
    OfflineDataset, PreferenceLabel, PreferencePair, PreferenceSet, Segment, WeightedSegment,
};

use crate::error::{Error, Result};
use crate::teacher::{Answer, Teacher};

/// What [`RecordedTeacher::new`] did with the records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RecordedSummary {
    /// Distinct pairs it can answer.
    pub pairs: usize,
    /// Records that repeat a pair already held with the same answer (kept once).
    pub repeated: usize,
    /// Records that repeat a pair with a different answer: the pair answers as a tie, the
    /// labellers' disagreement being the honest answer.
    pub conflicting: usize,
}

/// A teacher that answers from recorded labels.
#[derive(Debug, Clone)]
pub struct RecordedTeacher {
    name: String,
    pairs: Vec<PreferencePair>,
    answers: HashMap<(ItemKey, ItemKey), PreferenceLabel>,
    summary: RecordedSummary,
}

/// An item as a hashable, ordered key: its segment and its weights' bits (`None`: none).
type ItemKey = (Segment, Option<Vec<u32>>);

fn item_key(item: &WeightedSegment) -> ItemKey {
    (
        item.segment,
        item.weights
            .as_ref()
            .map(|w| w.iter().map(|x| x.to_bits()).collect()),
    )
}

/// The pair's key in a canonical order, and whether the pair was in the other order.
fn pair_key(first: &WeightedSegment, second: &WeightedSegment) -> ((ItemKey, ItemKey), bool) {
    let (a, b) = (item_key(first), item_key(second));
    if a <= b {
        ((a, b), false)
    } else {
        ((b, a), true)
    }
}

fn flipped(label: PreferenceLabel) -> PreferenceLabel {
    match label {
        PreferenceLabel::First => PreferenceLabel::Second,
        PreferenceLabel::Second => PreferenceLabel::First,
        PreferenceLabel::Tie => PreferenceLabel::Tie,
    }
}

impl RecordedTeacher {
    /// A teacher answering the pairs of `labels` as they were answered, recorded under the
    /// labels' own teacher name (e.g. `imported:pt-human`). A pair recorded in both orders
    /// is one pair; a pair recorded twice with different answers answers as a tie.
    pub fn new(labels: &PreferenceSet) -> Result<Self> {
        let records = labels.records();
        let Some(first) = records.first() else {
            return Err(Error::Pool("the recorded label set is empty".into()));
        };
        let mut teacher = Self {
            name: first.teacher.clone(),
            pairs: Vec::new(),
            answers: HashMap::new(),
            summary: RecordedSummary::default(),
        };
        for r in records {
            let (key, swapped) = pair_key(&r.first, &r.second);
            let label = if swapped { flipped(r.label) } else { r.label };
            match teacher.answers.get_mut(&key) {
                None => {
                    teacher.answers.insert(key, label);
                    teacher.pairs.push(r.pair());
                }
                Some(held) if *held == label => teacher.summary.repeated += 1,
                Some(held) => {
                    if *held != PreferenceLabel::Tie {
                        teacher.summary.conflicting += 1;
                    }
                    *held = PreferenceLabel::Tie;
                }
            }
        }
        teacher.summary.pairs = teacher.pairs.len();
        Ok(teacher)
    }

    /// How the records were taken in.
    pub fn summary(&self) -> RecordedSummary {
        self.summary
    }

    /// The recorded answer for `pair` (in either order), if it holds one.
    pub fn lookup(&self, pair: &PreferencePair) -> Option<PreferenceLabel> {
        let (key, swapped) = pair_key(&pair.first, &pair.second);
        let label = *self.answers.get(&key)?;
        Some(if swapped { flipped(label) } else { label })
    }
}

impl Teacher for RecordedTeacher {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn answer(
        &mut self,
        _dataset: &OfflineDataset,
        pair: &PreferencePair,
        _rng: &mut StdRng,
    ) -> Result<Answer> {
        self.lookup(pair).map(Answer::Label).ok_or_else(|| {
            Error::Pool(format!(
                "the pair ({}, {}) is not among the {} recorded pairs; a recorded teacher \
                 answers only those (choose with `query_strategy::choose`)",
                pair.first.segment,
                pair.second.segment,
                self.pairs.len()
            ))
        })
    }

    fn answerable(&self) -> Option<&[PreferencePair]> {
        Some(&self.pairs)
    }
}
