//! OPRL's query schedule (Shin et al. 2023, as the paper runs it): every ensemble member is
//! first trained on one random query of its own, then a few active rounds pick the pair the
//! members disagree about most and train every member on it: 7 + 3 = 10 queries by default.

use rand::rngs::StdRng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferencePair, PreferenceSet, Segment};
use pref_model::EnsembleLearner;

use crate::disagreement::DisagreementStrategy;
use crate::error::{Error, Result};
use crate::query_loop::{make_record, QueryLoopSummary};
use crate::strategy::{QueryContext, QueryStrategy, UniformStrategy};
use crate::teacher::{Answer, Teacher};

/// The schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OprlSchedule {
    /// Random queries of its own per member before the active rounds (1).
    pub initial_per_member: usize,
    /// Active rounds (3).
    pub active_rounds: usize,
    /// Queries per active round (1).
    pub per_round: usize,
    /// How active queries are chosen.
    pub disagreement: DisagreementStrategy,
    /// Seed of the schedule's random stream.
    pub seed: u64,
}

impl Default for OprlSchedule {
    fn default() -> Self {
        Self {
            initial_per_member: 1,
            active_rounds: 3,
            per_round: 1,
            disagreement: DisagreementStrategy::default(),
            seed: 0,
        }
    }
}

impl OprlSchedule {
    /// Queries the schedule spends with `members` members.
    pub fn budget(&self, members: usize) -> usize {
        members * self.initial_per_member + self.active_rounds * self.per_round
    }
}

/// Runs the schedule on an ensemble `model` with empty `labels`; returns the budget spent.
/// Member `k` trains on its own initial labels and on every active label.
pub fn run_oprl<M: EnsembleLearner>(
    dataset: &OfflineDataset,
    pool: &[Segment],
    model: &mut M,
    teacher: &mut dyn Teacher,
    labels: &mut PreferenceSet,
    schedule: &OprlSchedule,
) -> Result<QueryLoopSummary> {
    if !labels.is_empty() {
        return Err(Error::Pool(
            "the OPRL schedule starts from an empty label set".into(),
        ));
    }
    let members = model.members();
    let mut run = Run {
        rng: StdRng::seed_from_u64(schedule.seed),
        owner: Vec::new(),
        asked: Vec::new(),
        summary: QueryLoopSummary {
            asked: 0,
            labelled: 0,
            exhausted: false,
        },
        teacher_name: teacher.name(),
        seed: schedule.seed,
    };
    let mut uniform = UniformStrategy::unweighted();
    for k in 0..members {
        for _ in 0..schedule.initial_per_member {
            if !run.query(dataset, pool, &mut uniform, None, teacher, labels, Some(k))? {
                return Ok(run.summary);
            }
        }
    }
    model.fit_members(dataset, labels, &run.weights(members))?;
    let mut active = schedule.disagreement;
    for round in 0..schedule.active_rounds {
        for _ in 0..schedule.per_round {
            if !run.query(
                dataset,
                pool,
                &mut active,
                Some(&*model),
                teacher,
                labels,
                None,
            )? {
                return Ok(run.summary);
            }
        }
        let fit = model.fit_members(dataset, labels, &run.weights(members))?;
        tracing::info!(
            round,
            labels = labels.len(),
            accuracy = fit.accuracy,
            "OPRL active round"
        );
    }
    Ok(run.summary)
}

/// The schedule's state between queries.
struct Run {
    rng: StdRng,
    /// `owner[i] = Some(k)`: label `i` trains member `k` only; `None`: every member.
    owner: Vec<Option<usize>>,
    asked: Vec<PreferencePair>,
    summary: QueryLoopSummary,
    teacher_name: String,
    seed: u64,
}

impl Run {
    /// One query chosen by `strategy`, answered and recorded for member `who` (or all);
    /// false when the strategy has no new pair.
    #[allow(clippy::too_many_arguments)]
    fn query(
        &mut self,
        dataset: &OfflineDataset,
        pool: &[Segment],
        strategy: &mut dyn QueryStrategy,
        model: Option<&dyn pref_model::RewardModel>,
        teacher: &mut dyn Teacher,
        labels: &mut PreferenceSet,
        who: Option<usize>,
    ) -> Result<bool> {
        let ctx = QueryContext {
            dataset,
            pool,
            labels,
            asked: &self.asked,
            model,
        };
        let Some((pair, _)) = crate::strategy::choose(strategy, &ctx, teacher, &mut self.rng)?
        else {
            self.summary.exhausted = true;
            return Ok(false);
        };
        let answer = teacher.answer(dataset, &pair, &mut self.rng)?;
        self.summary.asked += 1;
        if let Answer::Label(label) = answer {
            let name = if who.is_some() {
                "oprl:initial".to_string()
            } else {
                strategy.name()
            };
            let round = self.summary.asked - 1;
            let record = make_record(
                dataset,
                &pair,
                label,
                &self.teacher_name,
                &name,
                round,
                self.seed,
            );
            teacher.on_recorded(&record);
            labels.push(record)?;
            self.owner.push(who);
            self.summary.labelled += 1;
        }
        self.asked.push(pair);
        Ok(true)
    }

    /// `weights[k][i]`: 1 when label `i` trains member `k`.
    fn weights(&self, members: usize) -> Vec<Vec<f32>> {
        (0..members)
            .map(|k| {
                self.owner
                    .iter()
                    .map(|o| if o.is_none_or(|o| o == k) { 1.0 } else { 0.0 })
                    .collect()
            })
            .collect()
    }
}
