//! The query loop, once for every strategy: select → ask → record → retrain, with budget
//! accounting.

use rand::rngs::StdRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use datasets::{LabelJournal, LabelRecord, OfflineDataset, PreferencePair, PreferenceSet, Segment};
use pref_model::{FitReport, PreferenceLearner};

use crate::error::{Error, Result};
use crate::strategy::{QueryContext, QueryStrategy};
use crate::teacher::{Answer, Teacher};

/// How much the reward model trains after each answer (Appendix H: 10 000 × c steps before
/// the c-th query).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum RetrainSchedule {
    /// Keep the step count the model was configured with.
    ModelDefault,
    /// `steps_per_label × c` steps for the fit on `c` labels.
    PerLabel {
        /// Steps per label so far.
        steps_per_label: usize,
    },
}

impl RetrainSchedule {
    /// The paper's schedule: 10 000 steps per label.
    pub const PAPER: RetrainSchedule = RetrainSchedule::PerLabel {
        steps_per_label: 10_000,
    };

    /// A reduced schedule, 200 steps per label (the default of a `QueryLoop`; the
    /// experiment scales set their own).
    pub const REDUCED: RetrainSchedule = RetrainSchedule::PerLabel {
        steps_per_label: 200,
    };

    /// Steps for the fit on `labels` labels (`None`: the model's own setting).
    pub fn steps(self, labels: usize) -> Option<usize> {
        match self {
            RetrainSchedule::ModelDefault => None,
            RetrainSchedule::PerLabel { steps_per_label } => Some(steps_per_label * labels.max(1)),
        }
    }
}

impl Default for RetrainSchedule {
    fn default() -> Self {
        Self::REDUCED
    }
}

/// Budget, seed and retraining of one query loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QueryLoopConfig {
    /// Queries to ask in all (answered or skipped): the paper's K.
    pub budget: usize,
    /// Seed of the loop's random stream (strategy and teacher draws).
    pub seed: u64,
    /// Training steps of each refit (models with a step budget only).
    pub retrain: RetrainSchedule,
    /// Continue each refit from the current weights (true) or re-initialise first.
    pub warm_start: bool,
}

impl Default for QueryLoopConfig {
    fn default() -> Self {
        Self {
            budget: 10,
            seed: 0,
            retrain: RetrainSchedule::default(),
            warm_start: true,
        }
    }
}

/// What happened in one round; handed to the observer after the model was retrained.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryRound {
    /// Round index (0-based): the number of queries asked before this one.
    pub round: usize,
    /// The pair asked.
    pub pair: PreferencePair,
    /// The teacher's answer.
    pub answer: Answer,
    /// The fit after this round's label (None when the teacher skipped).
    pub fit: Option<FitReport>,
}

/// How a loop ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueryLoopSummary {
    /// Queries asked (budget spent).
    pub asked: usize,
    /// Labels gained (asked minus skipped).
    pub labelled: usize,
    /// True when the strategy ran out of new pairs before the budget was spent.
    pub exhausted: bool,
}

/// Runs the rounds `labels.len() .. config.budget` (labels already present count as spent
/// budget, so a resumed session continues where it stopped): the strategy picks a pair from
/// `pool`, the teacher answers, the label (with its provenance) is appended to `labels`, the
/// model is refitted on all labels, and `observe` sees the round and the refitted model.
#[allow(clippy::too_many_arguments)]
pub fn run_query_loop<M, F>(
    dataset: &OfflineDataset,
    pool: &[Segment],
    strategy: &mut dyn QueryStrategy,
    teacher: &mut dyn Teacher,
    model: &mut M,
    labels: &mut PreferenceSet,
    config: &QueryLoopConfig,
    observe: F,
) -> Result<QueryLoopSummary>
where
    M: PreferenceLearner,
    F: FnMut(&QueryRound, &M) -> std::result::Result<(), Box<dyn std::error::Error + Send + Sync>>,
{
    run_query_loop_journaled(
        dataset, pool, strategy, teacher, model, labels, None, config, observe,
    )
}

/// [`run_query_loop`] that also appends every answer to a [`LabelJournal`] (synced to disk)
/// the moment it is given, before the model is refitted. Open the journal with
/// [`LabelJournal::open`], pass the labels it returns, and an interrupted session resumes
/// where it stopped: the model is first fitted to the labels already given (the interrupted
/// session's model is gone), then the remaining rounds run. Skipped queries are not
/// journaled.
#[allow(clippy::too_many_arguments)]
pub fn run_query_loop_journaled<M, F>(
    dataset: &OfflineDataset,
    pool: &[Segment],
    strategy: &mut dyn QueryStrategy,
    teacher: &mut dyn Teacher,
    model: &mut M,
    labels: &mut PreferenceSet,
    mut journal: Option<&mut LabelJournal>,
    config: &QueryLoopConfig,
    mut observe: F,
) -> Result<QueryLoopSummary>
where
    M: PreferenceLearner,
    F: FnMut(&QueryRound, &M) -> std::result::Result<(), Box<dyn std::error::Error + Send + Sync>>,
{
    // A resumed session continues with a fresh stream rather than replaying the first one.
    let start = labels.len() as u64;
    let mut rng = StdRng::seed_from_u64(datasets::seed::keyed(
        config.seed,
        start,
        datasets::seed::GOLDEN_GAMMA,
    ));
    let mut asked: Vec<PreferencePair> = labels.records().iter().map(LabelRecord::pair).collect();
    let (strategy_name, teacher_name) = (strategy.name(), teacher.name());
    let mut summary = QueryLoopSummary {
        asked: 0,
        labelled: 0,
        exhausted: false,
    };
    if !labels.is_empty() {
        // A resumed session: the model the interrupted one had trained is gone, so fit it to
        // the labels already given before choosing the next query (and so that a session
        // resumed after its last answer still ends with a trained model).
        if let Some(steps) = config.retrain.steps(labels.len()) {
            model.set_training_steps(steps);
        }
        let fit = model.fit(dataset, labels)?;
        tracing::info!(
            labels = labels.len(),
            accuracy = fit.accuracy,
            loss = fit.loss,
            "resumed: model fitted to the labels already given"
        );
    }
    for round in labels.len()..config.budget {
        let ctx = QueryContext {
            dataset,
            pool,
            labels,
            asked: &asked,
            model: Some(&*model),
        };
        let Some((pair, score)) = crate::strategy::choose(strategy, &ctx, teacher, &mut rng)?
        else {
            summary.exhausted = true;
            tracing::info!(round, strategy = %strategy_name, "candidate pairs exhausted");
            break;
        };
        let answer = teacher.answer(dataset, &pair, &mut rng)?;
        summary.asked += 1;
        asked.push(pair.clone());
        let fit = match answer {
            Answer::Skip => None,
            Answer::Label(label) => {
                let record = make_record(
                    dataset,
                    &pair,
                    label,
                    &teacher_name,
                    &strategy_name,
                    round,
                    config.seed,
                );
                if let Some(j) = journal.as_deref_mut() {
                    j.append(&record)?;
                }
                teacher.on_recorded(&record);
                labels.push(record)?;
                summary.labelled += 1;
                if let Some(steps) = config.retrain.steps(labels.len()) {
                    model.set_training_steps(steps);
                }
                if !config.warm_start {
                    model.reinitialize()?;
                }
                Some(model.fit(dataset, labels)?)
            }
        };
        tracing::info!(
            round,
            first = %pair.first.segment,
            second = %pair.second.segment,
            score,
            ?answer,
            accuracy = fit.as_ref().map(|f| f.accuracy),
            loss = fit.as_ref().map(|f| f.loss),
            labels = labels.len(),
            "query round"
        );
        let event = QueryRound {
            round,
            pair,
            answer,
            fit,
        };
        observe(&event, model).map_err(Error::Observer)?;
    }
    Ok(summary)
}

/// The label record of one answered query, with its provenance.
pub(crate) fn make_record(
    dataset: &OfflineDataset,
    pair: &PreferencePair,
    label: datasets::PreferenceLabel,
    teacher: &str,
    strategy: &str,
    round: usize,
    seed: u64,
) -> LabelRecord {
    LabelRecord {
        segment_length: pair.first.len(),
        first: pair.first.clone(),
        second: pair.second.clone(),
        label,
        dataset_hash: dataset.hash().to_string(),
        teacher: teacher.to_string(),
        strategy: strategy.to_string(),
        round,
        seed,
    }
}
