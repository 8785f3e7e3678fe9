//! OPRL's active queries: among random candidate pairs, the one the ensemble members disagree
//! about most, by the variance of their predicted preference probabilities or by the
//! information gain (mutual information between the label and the member).

use rand::rngs::StdRng;
use rand::Rng;
use serde::{Deserialize, Serialize};

use datasets::{PreferencePair, WeightedSegment};
use pref_model::member_preference_probabilities;

use crate::error::{Error, Result};
use crate::strategy::{already_asked, QueryContext, QueryStrategy};
use crate::weights::WeightScheme;

/// How disagreement is measured for one pair, from the members' `P(first ≻ second)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Disagreement {
    /// Variance of the members' probabilities (OPRL's default).
    #[default]
    Variance,
    /// `H(mean p) − mean H(p_i)`: the information the label carries about the member.
    InformationGain,
}

fn entropy(p: f64) -> f64 {
    let p = p.clamp(1e-12, 1.0 - 1e-12);
    -(p * p.ln() + (1.0 - p) * (1.0 - p).ln())
}

impl Disagreement {
    /// The score of one pair given every member's probability.
    pub fn score(self, probs: &[f64]) -> f64 {
        let m = probs.len().max(1) as f64;
        let mean = probs.iter().sum::<f64>() / m;
        match self {
            Disagreement::Variance => {
                probs.iter().map(|p| (p - mean) * (p - mean)).sum::<f64>() / m
            }
            Disagreement::InformationGain => {
                entropy(mean) - probs.iter().map(|&p| entropy(p)).sum::<f64>() / m
            }
        }
    }
}

/// Disagreement-based selection over `candidates` random pairs per round.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisagreementStrategy {
    /// The measure.
    pub measure: Disagreement,
    /// Random candidate pairs scored per round.
    pub candidates: usize,
    /// Weights of the candidate items (`ones`: unweighted, as OPRL).
    pub scheme: WeightScheme,
    /// The last chosen pair's score (not configuration).
    #[serde(skip)]
    pub last_score: Option<f64>,
}

impl Default for DisagreementStrategy {
    fn default() -> Self {
        Self {
            measure: Disagreement::Variance,
            candidates: 1000,
            scheme: WeightScheme::Ones,
            last_score: None,
        }
    }
}

impl DisagreementStrategy {
    /// The disagreement of the ensemble's members about each pair.
    fn scores(&self, ctx: &QueryContext<'_>, pairs: &[PreferencePair]) -> Result<Vec<f64>> {
        let ensemble = ctx.model.and_then(|m| m.as_ensemble()).ok_or_else(|| {
            Error::Pool("disagreement selection needs an ensemble reward model".into())
        })?;
        let probs = member_preference_probabilities(ensemble, ctx.dataset, pairs)?;
        Ok((0..pairs.len())
            .map(|k| {
                self.measure
                    .score(&probs.iter().map(|m| m[k]).collect::<Vec<_>>())
            })
            .collect())
    }
}

impl QueryStrategy for DisagreementStrategy {
    fn name(&self) -> String {
        match self.measure {
            Disagreement::Variance => "disagreement:variance".into(),
            Disagreement::InformationGain => "disagreement:information_gain".into(),
        }
    }

    fn last_score(&self) -> Option<f64> {
        self.last_score
    }

    fn score_pairs(
        &mut self,
        ctx: &QueryContext<'_>,
        pairs: &[PreferencePair],
    ) -> Result<Option<Vec<f64>>> {
        self.scores(ctx, pairs).map(Some)
    }

    fn select(
        &mut self,
        ctx: &QueryContext<'_>,
        rng: &mut StdRng,
    ) -> Result<Option<PreferencePair>> {
        let pool = ctx.pool;
        if pool.len() < 2 || self.candidates == 0 {
            return Err(Error::Pool(format!(
                "needs at least 2 candidate segments and 1 candidate pair, found {} / {}",
                pool.len(),
                self.candidates
            )));
        }
        let item = |s, rng: &mut StdRng| -> Result<WeightedSegment> {
            if self.scheme.is_unweighted() {
                Ok(WeightedSegment::unweighted(s))
            } else {
                Ok(WeightedSegment::weighted(
                    s,
                    self.scheme.sample(s.length, rng),
                )?)
            }
        };
        let mut pairs = Vec::with_capacity(self.candidates);
        for _ in 0..self.candidates * 4 {
            if pairs.len() == self.candidates {
                break;
            }
            let a = rng.random_range(0..pool.len());
            let mut b = rng.random_range(0..pool.len() - 1);
            if b >= a {
                b += 1;
            }
            let p = PreferencePair {
                first: item(pool[a], rng)?,
                second: item(pool[b], rng)?,
            };
            if !already_asked(ctx.asked, &p) && !already_asked(&pairs, &p) {
                pairs.push(p);
            }
        }
        if pairs.is_empty() {
            return Ok(None);
        }
        let scores = self.scores(ctx, &pairs)?;
        let best = (0..pairs.len())
            .max_by(|&a, &b| scores[a].total_cmp(&scores[b]))
            .unwrap_or(0);
        tracing::info!(
            score = scores[best],
            candidates = pairs.len(),
            "disagreement choice"
        );
        self.last_score = Some(scores[best]);
        Ok(Some(pairs.swap_remove(best)))
    }
}
