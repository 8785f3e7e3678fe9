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
    let mut rng = StdRng::seed_from_u64(schedule.seed);
    // owner[i] = Some(k): label i trains member k only; None: every member.
    let mut owner: Vec<Option<usize>> = Vec::new();
    let mut asked: Vec<PreferencePair> = Vec::new();
    let mut summary = QueryLoopSummary {
        asked: 0,
        labelled: 0,
        exhausted: false,
    };
    let teacher_name = teacher.name();
    let mut ask = |pair: PreferencePair,
                   strategy: &str,
                   who: Option<usize>,
                   labels: &mut PreferenceSet,
                   owner: &mut Vec<Option<usize>>,
                   asked: &mut Vec<PreferencePair>,
                   summary: &mut QueryLoopSummary,
                   rng: &mut StdRng|
     -> Result<()> {
        let answer = teacher.answer(dataset, &pair, rng)?;
        summary.asked += 1;
        if let Answer::Label(label) = answer {
            let round = summary.asked - 1;
            labels.push(make_record(
                dataset,
                &pair,
                label,
                &teacher_name,
                strategy,
                round,
                schedule.seed,
            ))?;
            owner.push(who);
            summary.labelled += 1;
        }
        asked.push(pair);
        Ok(())
    };
    let weights = |owner: &[Option<usize>]| -> Vec<Vec<f32>> {
        (0..members)
            .map(|k| {
                owner
                    .iter()
                    .map(|o| if o.is_none_or(|o| o == k) { 1.0 } else { 0.0 })
                    .collect()
            })
            .collect()
    };
    let mut uniform = UniformStrategy::unweighted();
    for k in 0..members {
        for _ in 0..schedule.initial_per_member {
            let ctx = QueryContext {
                dataset,
                pool,
                labels,
                asked: &asked,
                model: None,
            };
            let Some(pair) = uniform.select(&ctx, &mut rng)? else {
                summary.exhausted = true;
                return Ok(summary);
            };
            ask(
                pair,
                "oprl:initial",
                Some(k),
                labels,
                &mut owner,
                &mut asked,
                &mut summary,
                &mut rng,
            )?;
        }
    }
    model.fit_members(dataset, labels, &weights(&owner))?;
    let mut active = schedule.disagreement;
    let name = active.name();
    for round in 0..schedule.active_rounds {
        for _ in 0..schedule.per_round {
            let ctx = QueryContext {
                dataset,
                pool,
                labels,
                asked: &asked,
                model: Some(&*model),
            };
            let Some(pair) = active.select(&ctx, &mut rng)? else {
                summary.exhausted = true;
                return Ok(summary);
            };
            ask(
                pair,
                &name,
                None,
                labels,
                &mut owner,
                &mut asked,
                &mut summary,
                &mut rng,
            )?;
        }
        let fit = model.fit_members(dataset, labels, &weights(&owner))?;
        tracing::info!(
            round,
            labels = labels.len(),
            accuracy = fit.accuracy,
            "OPRL active round"
        );
    }
    Ok(summary)
}
