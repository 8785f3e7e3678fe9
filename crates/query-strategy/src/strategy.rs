//! Query strategies: which pair of items to ask about next.

use rand::rngs::StdRng;
use rand::Rng;

use datasets::{OfflineDataset, PreferencePair, PreferenceSet, Segment, WeightedSegment};
use pref_model::RewardModel;

use crate::error::{Error, Result};
use crate::teacher::Teacher;
use crate::weights::WeightScheme;

/// What a strategy sees when it chooses.
pub struct QueryContext<'a> {
    /// The offline dataset the items index into.
    pub dataset: &'a OfflineDataset,
    /// The candidate base segments.
    pub pool: &'a [Segment],
    /// Labels gathered so far.
    pub labels: &'a PreferenceSet,
    /// Every pair asked so far, answered or skipped: never to be asked again.
    pub asked: &'a [PreferencePair],
    /// The current reward model, for strategies that use one.
    pub model: Option<&'a dyn RewardModel>,
}

/// Chooses the next query.
pub trait QueryStrategy {
    /// Name recorded with every label, e.g. `uniform` or `uniform-weighted:clipped_gaussian`.
    fn name(&self) -> String;

    /// The next pair to ask, or `None` when every candidate pair has been asked.
    fn select(
        &mut self,
        ctx: &QueryContext<'_>,
        rng: &mut StdRng,
    ) -> Result<Option<PreferencePair>>;

    /// The score of the last chosen pair under the strategy's criterion (value difference,
    /// disagreement, Eq. 9), for the round's log; `None` for strategies without one.
    fn last_score(&self) -> Option<f64> {
        None
    }

    /// Scores of `pairs` under the strategy's criterion, higher asked first, or `None` for a
    /// strategy that draws uniformly. This is how a strategy chooses when only a fixed list
    /// of pairs can be answered (a [`crate::RecordedTeacher`] replaying human labels): see
    /// [`choose`]. The default refuses, so that a strategy whose criterion is not defined on
    /// a given list is never silently replaced by uniform draws.
    fn score_pairs(
        &mut self,
        ctx: &QueryContext<'_>,
        pairs: &[PreferencePair],
    ) -> Result<Option<Vec<f64>>> {
        let _ = (ctx, pairs);
        Err(Error::Pool(format!(
            "the `{}` strategy cannot choose among recorded pairs",
            self.name()
        )))
    }
}

/// The next query and its score: `strategy.select` over the pool, or, when the teacher can
/// answer only certain pairs ([`Teacher::answerable`]), the best of those not yet asked under
/// the strategy's [`QueryStrategy::score_pairs`] (ties to the earliest; uniform when the
/// strategy has no criterion). `None` when no pair is left. Both query loops choose here.
pub fn choose(
    strategy: &mut dyn QueryStrategy,
    ctx: &QueryContext<'_>,
    teacher: &dyn Teacher,
    rng: &mut StdRng,
) -> Result<Option<(PreferencePair, Option<f64>)>> {
    let Some(answerable) = teacher.answerable() else {
        let pair = strategy.select(ctx, rng)?;
        return Ok(pair.map(|p| (p, strategy.last_score())));
    };
    let mut remaining: Vec<PreferencePair> = answerable
        .iter()
        .filter(|p| !already_asked(ctx.asked, p))
        .cloned()
        .collect();
    if remaining.is_empty() {
        return Ok(None);
    }
    match strategy.score_pairs(ctx, &remaining)? {
        None => {
            let k = rng.random_range(0..remaining.len());
            Ok(Some((remaining.swap_remove(k), None)))
        }
        Some(scores) => {
            if scores.len() != remaining.len() {
                return Err(Error::Pool(format!(
                    "`{}` scored {} of {} recorded pairs",
                    strategy.name(),
                    scores.len(),
                    remaining.len()
                )));
            }
            let best = (0..scores.len())
                .rev()
                .max_by(|&a, &b| scores[a].total_cmp(&scores[b]))
                .unwrap_or(0);
            Ok(Some((remaining.swap_remove(best), Some(scores[best]))))
        }
    }
}

/// The candidate pool must hold at least two segments to form a pair.
pub(crate) fn check_pool(pool: &[Segment]) -> Result<()> {
    if pool.len() < 2 {
        return Err(Error::Pool(format!(
            "needs at least 2 candidate segments, found {}",
            pool.len()
        )));
    }
    Ok(())
}

/// True when `pair` (in either order) is among `asked`.
pub fn already_asked(asked: &[PreferencePair], pair: &PreferencePair) -> bool {
    asked.iter().any(|p| {
        (p.first == pair.first && p.second == pair.second)
            || (p.first == pair.second && p.second == pair.first)
    })
}

/// Uniformly random pairs of distinct pool segments, unweighted (PT's queries) or with
/// random weights drawn fresh for every item (the chain MDP's weighted queries).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UniformStrategy {
    scheme: WeightScheme,
}

impl UniformStrategy {
    /// Unweighted uniform queries.
    pub fn unweighted() -> Self {
        Self {
            scheme: WeightScheme::Ones,
        }
    }

    /// Uniform pairs with weights drawn from `scheme` (`Ones` is the unweighted strategy).
    pub fn weighted(scheme: WeightScheme) -> Self {
        Self { scheme }
    }

    /// The weight scheme.
    pub fn scheme(&self) -> WeightScheme {
        self.scheme
    }

    fn item(&self, segment: Segment, rng: &mut StdRng) -> Result<WeightedSegment> {
        if self.scheme.is_unweighted() {
            Ok(WeightedSegment::unweighted(segment))
        } else {
            Ok(WeightedSegment::weighted(
                segment,
                self.scheme.sample(segment.length, rng),
            )?)
        }
    }

    fn random_pair(&self, pool: &[Segment], rng: &mut StdRng) -> (Segment, Segment) {
        let i = rng.random_range(0..pool.len());
        let mut j = rng.random_range(0..pool.len() - 1);
        if j >= i {
            j += 1;
        }
        (pool[i], pool[j])
    }
}

/// Rejection tries before enumerating the remaining unweighted pairs.
const REJECTION_TRIES: usize = 64;

impl QueryStrategy for UniformStrategy {
    fn name(&self) -> String {
        if self.scheme.is_unweighted() {
            "uniform".into()
        } else {
            format!("uniform-weighted:{}", self.scheme)
        }
    }

    fn score_pairs(
        &mut self,
        _ctx: &QueryContext<'_>,
        _pairs: &[PreferencePair],
    ) -> Result<Option<Vec<f64>>> {
        Ok(None)
    }

    fn select(
        &mut self,
        ctx: &QueryContext<'_>,
        rng: &mut StdRng,
    ) -> Result<Option<PreferencePair>> {
        let pool = ctx.pool;
        check_pool(pool)?;
        for _ in 0..REJECTION_TRIES {
            let (a, b) = self.random_pair(pool, rng);
            let pair = PreferencePair {
                first: self.item(a, rng)?,
                second: self.item(b, rng)?,
            };
            if !already_asked(ctx.asked, &pair) {
                return Ok(Some(pair));
            }
        }
        if !self.scheme.is_unweighted() {
            // Only discrete weights on very short segments can repeat this often: treat the
            // pool as exhausted rather than loop.
            return Ok(None);
        }
        // The unweighted pool is running dry: enumerate what is left, draw uniformly.
        let mut remaining = Vec::new();
        for i in 0..pool.len() {
            for j in (i + 1)..pool.len() {
                let pair = PreferencePair {
                    first: WeightedSegment::unweighted(pool[i]),
                    second: WeightedSegment::unweighted(pool[j]),
                };
                if !already_asked(ctx.asked, &pair) {
                    remaining.push(pair);
                }
            }
        }
        if remaining.is_empty() {
            return Ok(None);
        }
        let k = rng.random_range(0..remaining.len());
        let mut pair = remaining.swap_remove(k);
        if rng.random_bool(0.5) {
            std::mem::swap(&mut pair.first, &mut pair.second);
        }
        Ok(Some(pair))
    }
}
