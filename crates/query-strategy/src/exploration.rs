//! The principled exploration of OPRIDE in linear MDPs (the paper's Algorithm 2).
//!
//! Each round: fit the confidence set `C_k` of Eq. 7 (projected MLE, `Σ_k`, `β_k`); stand
//! in for `C_k` by its centre and points on its boundary in random directions; compute the
//! PEVI-greedy policy of each sampled θ on the offline data (Algorithm 3), which stands in
//! for the near-optimal set Π_k of Eq. 8; pick the policy pair and θ pair with the largest
//! Eq. 9 value `(φ(w, τ₀) − φ(w, τ₁))ᵀ(θ_c − θ_d)`, over trajectories of the two policies
//! with random weights.
//!
//! Queries stay *in the dataset*: the trajectory of a policy is the dataset trajectory its
//! actions agree with at the most steps (PEVI's pessimism keeps greedy policies on the
//! data's support, where they agree at every step). When all sampled policies pick the same
//! trajectory the whole pool competes.

use nalgebra::DVector;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferencePair, SegmentBatch, WeightedSegment};
use offline_rl::{LinearFeatures, LinearTransition, PeviConfig, PeviData, Truncation};
use pref_model::{LinearRewardConfig, LinearRewardModel};

use crate::error::{Error, Result};
use crate::strategy::{already_asked, QueryContext, QueryStrategy};
use crate::weights::WeightScheme;

/// Settings of [`PairwiseExploration`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExplorationConfig {
    /// The linear reward model fitted to the labels.
    pub linear: LinearRewardConfig,
    /// Norm bound W of the projected MLE.
    pub bound: f64,
    /// Confidence level δ of `C_k`.
    pub delta: f64,
    /// θ samples per round: the centre and `candidates − 1` boundary points.
    pub candidates: usize,
    /// PEVI on the offline data.
    pub pevi: PeviConfig,
    /// Weights of the queried trajectories (`ones`: unweighted).
    pub weights: WeightScheme,
    /// Random weightings per candidate trajectory.
    pub weightings: usize,
}

impl Default for ExplorationConfig {
    fn default() -> Self {
        Self {
            linear: LinearRewardConfig::default(),
            bound: 100.0,
            delta: 0.1,
            candidates: 8,
            pevi: PeviConfig {
                lambda: 1.0,
                beta: 1.0,
                truncation: Truncation::None,
            },
            weights: WeightScheme::ClippedGaussian,
            weightings: 4,
        }
    }
}

/// What a round chose.
#[derive(Debug, Clone, PartialEq)]
pub struct ExplorationChoice {
    /// Pool indices of the two trajectories.
    pub trajectories: (usize, usize),
    /// Indices of the θ pair among the round's samples (0 = centre).
    pub thetas: (usize, usize),
    /// The Eq. 9 value of the pair.
    pub score: f64,
    /// Distinct trajectories the sampled PEVI policies picked.
    pub distinct_policies: usize,
}

/// Algorithm 2 as a [`QueryStrategy`].
#[derive(Debug, Clone)]
pub struct PairwiseExploration {
    config: ExplorationConfig,
    pevi: PeviData,
    last: Option<ExplorationChoice>,
}

impl PairwiseExploration {
    /// The strategy for `dataset`, whose transition `t` is `transitions[t]` of the linear
    /// MDP given by `features` (for the chain MDP: `ChainFeatures::dataset_transitions`).
    pub fn new(
        config: ExplorationConfig,
        features: &dyn LinearFeatures,
        transitions: Vec<LinearTransition>,
        dataset: &OfflineDataset,
    ) -> Result<Self> {
        let fail = |field: &'static str, problem: String| Error::Config {
            config: "pairwise exploration",
            field,
            problem,
        };
        if config.candidates < 2 {
            return Err(fail(
                "candidates",
                format!("must be at least 2, found {}", config.candidates),
            ));
        }
        if config.weightings == 0 {
            return Err(fail("weightings", "must be at least 1, found 0".into()));
        }
        if transitions.len() != dataset.len() {
            return Err(fail(
                "transitions",
                format!(
                    "one per dataset transition: expected {}, found {}",
                    dataset.len(),
                    transitions.len()
                ),
            ));
        }
        let pevi = PeviData::new(features, transitions, config.pevi.lambda)
            .map_err(|e| fail("pevi", e.to_string()))?;
        Ok(Self {
            config,
            pevi,
            last: None,
        })
    }

    /// The last round's choice.
    pub fn last_choice(&self) -> Option<&ExplorationChoice> {
        self.last.as_ref()
    }

    /// Index of the pool trajectory whose logged actions agree most with `actions[h][s]`.
    fn trajectory_of(&self, ctx: &QueryContext<'_>, actions: &[Vec<usize>]) -> Result<usize> {
        let tr = self.pevi.transitions();
        let mut best = (0, usize::MAX);
        for (i, seg) in ctx.pool.iter().enumerate() {
            let first = ctx.dataset.segment(seg)?.first_index();
            let agree = (first..first + seg.length)
                .filter(|&t| actions[tr[t].h][tr[t].s] == tr[t].a)
                .count();
            if best.1 == usize::MAX || agree > best.1 {
                best = (i, agree);
            }
        }
        Ok(best.0)
    }
}

impl QueryStrategy for PairwiseExploration {
    fn name(&self) -> String {
        format!("linear-exploration:{}", self.config.weights)
    }

    fn last_score(&self) -> Option<f64> {
        self.last.as_ref().map(|c| c.score)
    }

    fn select(
        &mut self,
        ctx: &QueryContext<'_>,
        rng: &mut StdRng,
    ) -> Result<Option<PreferencePair>> {
        crate::strategy::check_pool(ctx.pool)?;
        let mut model = LinearRewardModel::new(
            self.config.linear.clone(),
            ctx.dataset.obs_dim(),
            ctx.dataset.act_dim(),
        )?;
        let set = model.confidence_set(
            ctx.dataset,
            ctx.labels,
            self.config.bound,
            self.config.delta,
        )?;
        let d = model.dim();
        let mut thetas = vec![set.center.clone()];
        for _ in 1..self.config.candidates {
            let u = DVector::from_iterator(d, (0..d).map(|_| StandardNormal.sample(&mut *rng)));
            thetas.push(set.boundary_point(&u)?);
        }
        // The PEVI-greedy policy of each θ, and the dataset trajectory it follows.
        let mut picked = Vec::with_capacity(thetas.len());
        for theta in &thetas {
            model.set_theta(theta.clone())?;
            let rewards = model.transition_rewards(ctx.dataset)?;
            let sol = self
                .pevi
                .solve(&rewards, &self.config.pevi)
                .map_err(|e| Error::Pool(format!("PEVI: {e}")))?;
            picked.push(self.trajectory_of(ctx, &sol.actions)?);
        }
        let mut distinct = picked.clone();
        distinct.sort_unstable();
        distinct.dedup();
        let distinct_policies = distinct.len();
        let candidates: Vec<usize> = if distinct.len() >= 2 {
            distinct
        } else {
            (0..ctx.pool.len()).collect()
        };
        // Weighted items of the candidate trajectories and their value under every θ.
        let mut items = Vec::with_capacity(candidates.len() * self.config.weightings);
        for &c in &candidates {
            let seg = ctx.pool[c];
            for _ in 0..self.config.weightings {
                items.push(if self.config.weights.is_unweighted() {
                    WeightedSegment::unweighted(seg)
                } else {
                    WeightedSegment::weighted(seg, self.config.weights.sample(seg.length, rng))?
                });
            }
        }
        let batch = SegmentBatch::gather(ctx.dataset, &items)?;
        let phi = model.trajectory_features(&batch)?;
        let values: Vec<Vec<f64>> = thetas
            .iter()
            .map(|t| phi.tr_mul(t).iter().copied().collect())
            .collect();
        let per = self.config.weightings;
        let mut best: Option<(usize, usize, usize, usize, f64)> = None;
        for j in 0..items.len() {
            for k in (j + 1)..items.len() {
                if j / per == k / per {
                    continue;
                }
                let (mut hi, mut lo) = ((0, f64::NEG_INFINITY), (0, f64::INFINITY));
                for (m, v) in values.iter().enumerate() {
                    let diff = v[j] - v[k];
                    if diff > hi.1 {
                        hi = (m, diff);
                    }
                    if diff < lo.1 {
                        lo = (m, diff);
                    }
                }
                let score = hi.1 - lo.1;
                if best.is_none_or(|b| score > b.4) {
                    let pair = PreferencePair {
                        first: items[j].clone(),
                        second: items[k].clone(),
                    };
                    if !already_asked(ctx.asked, &pair) {
                        best = Some((j, k, hi.0, lo.0, score));
                    }
                }
            }
        }
        let Some((j, k, c, dd, score)) = best else {
            self.last = None;
            return Ok(None);
        };
        let choice = ExplorationChoice {
            trajectories: (candidates[j / per], candidates[k / per]),
            thetas: (c, dd),
            score,
            distinct_policies,
        };
        tracing::info!(
            score,
            first = choice.trajectories.0,
            second = choice.trajectories.1,
            distinct_policies,
            labels = ctx.labels.len(),
            "linear exploration choice"
        );
        self.last = Some(choice);
        Ok(Some(PreferencePair {
            first: items[j].clone(),
            second: items[k].clone(),
        }))
    }
}
