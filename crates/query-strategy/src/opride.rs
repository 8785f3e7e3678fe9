//! OPRIDE's query selection (Algorithm 1) as three switchable modules, so every ablation is
//! a configuration: **RW** random temporal weights (Eq. 11), **OB** the optimistic bonus
//! `r̃_i = r_i + kσ` (Eq. 12), **VD** value-difference selection (Eq. 9 form by default, the
//! printed Eq. 13 as an option).
//!
//! VD is `O(M²·n)`: with `D_ij(x) = Ṽ_i(x) − Ṽ_j(x)` the best pair for members `(i, j)` is
//! `(argmax D_ij, argmin D_ij)`, so no `O(n²)` search over item pairs is needed. Per-step
//! rewards do not depend on the weights: the ensemble runs once per base segment per round
//! and every weighting reuses its rewards.

use rand::rngs::StdRng;
use rand::seq::index::sample;
use rand::Rng;
use serde::{Deserialize, Serialize};

use datasets::{PreferencePair, Segment, SegmentBatch, WeightedSegment};
use pref_model::RewardStats;

use crate::error::{Error, Result};
use crate::strategy::{already_asked, QueryContext, QueryStrategy};
use crate::weights::WeightScheme;

/// Which disagreement VD maximises over item pairs `(x¹, x²)` and member pairs `(i, j)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum VdForm {
    /// Eq. 9: `|(Ṽ_i(x¹) − Ṽ_j(x¹)) − (Ṽ_i(x²) − Ṽ_j(x²))|`, the members' disagreement about
    /// the pair's value difference (the default; see the book's paper notes on the typo).
    #[default]
    Eq9,
    /// Eq. 13 as printed: `|(Ṽ_i(x¹) − Ṽ_j(x²)) − (Ṽ_i(x²) − Ṽ_j(x¹))|`, which expands to a
    /// sum of the two members' margins rather than a disagreement.
    Eq13Printed,
}

/// The best item pair found by VD.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VdChoice {
    /// First item (index into the values).
    pub first: usize,
    /// Second item.
    pub second: usize,
    /// The member pair that disagrees most.
    pub members: (usize, usize),
    /// The disagreement score.
    pub score: f64,
}

/// Candidates kept per member pair and side; enough to skip already-asked pairs.
const TOP_K: usize = 16;

fn key(values: &[Vec<f64>], form: VdForm, i: usize, j: usize, x: usize) -> f64 {
    match form {
        VdForm::Eq9 => values[i][x] - values[j][x],
        VdForm::Eq13Printed => values[i][x] + values[j][x],
    }
}

/// VD selection over `values[member][item]`: the item pair and member pair with the largest
/// score, skipping pairs for which `excluded(x¹, x²)` holds (already asked) and identical
/// items. `O(M²·n)`. `None` when fewer than two items or every candidate is excluded.
pub fn value_difference_select(
    values: &[Vec<f64>],
    form: VdForm,
    excluded: impl Fn(usize, usize) -> bool,
) -> Option<VdChoice> {
    let m = values.len();
    let n = values.first().map_or(0, Vec::len);
    if n < 2 {
        return None;
    }
    let mut best: Option<VdChoice> = None;
    // With one member the disagreement is zero; Eq. 13's form still ranks margins.
    let member_pairs: Vec<(usize, usize)> = if m == 1 {
        vec![(0, 0)]
    } else {
        (0..m)
            .flat_map(|i| ((i + 1)..m).map(move |j| (i, j)))
            .collect()
    };
    for (i, j) in member_pairs {
        // Top-K largest and smallest keys in one pass.
        let mut hi: Vec<(f64, usize)> = Vec::with_capacity(TOP_K + 1);
        let mut lo: Vec<(f64, usize)> = Vec::with_capacity(TOP_K + 1);
        for x in 0..n {
            let k = key(values, form, i, j, x);
            if hi.len() < TOP_K || k > hi[hi.len() - 1].0 {
                let pos = hi.partition_point(|e| e.0 >= k);
                hi.insert(pos, (k, x));
                hi.truncate(TOP_K);
            }
            if lo.len() < TOP_K || k < lo[lo.len() - 1].0 {
                let pos = lo.partition_point(|e| e.0 <= k);
                lo.insert(pos, (k, x));
                lo.truncate(TOP_K);
            }
        }
        for &(kh, xh) in &hi {
            for &(kl, xl) in &lo {
                let score = kh - kl;
                if best.is_some_and(|b| score <= b.score) {
                    break;
                }
                if xh != xl && !excluded(xh, xl) {
                    best = Some(VdChoice {
                        first: xh,
                        second: xl,
                        members: (i, j),
                        score,
                    });
                    break;
                }
            }
        }
    }
    best
}

/// VD's score of one given item pair `(a, b)`: the largest `|key_ij(a) − key_ij(b)|` over
/// member pairs, the quantity [`value_difference_select`] maximises over all pairs (how
/// OPRIDE ranks a fixed list of recorded pairs).
pub fn pair_value_difference(values: &[Vec<f64>], form: VdForm, a: usize, b: usize) -> f64 {
    let m = values.len();
    if m == 1 {
        return (key(values, form, 0, 0, a) - key(values, form, 0, 0, b)).abs();
    }
    (0..m)
        .flat_map(|i| ((i + 1)..m).map(move |j| (i, j)))
        .map(|(i, j)| (key(values, form, i, j, a) - key(values, form, i, j, b)).abs())
        .fold(0.0, f64::max)
}

/// The selection values `Ṽ_i(x) = Σ_h w_h r̃_i(s_h, a_h)` of every member `i` and pool item
/// `x`, from the members' per-step rewards of the base segments (`members[i]` laid out
/// `[bases, steps]`, as [`pref_model::EnsembleRewardModel::member_step_rewards`] returns
/// them). `rows[x]` is the base-segment row of item `x`; `optimism = Some(k)` adds `kσ` (OB).
///
/// With `centred`, each member's per-step rewards first have their mean over the base
/// segments' steps taken out, so that a constant offset `c_i` of member `i` adds nothing to
/// `Ṽ_i` (taken literally, it adds `c_i·Σ_h w_h`, and VD's max − min then picks the items
/// with the most extreme weight sums; see [`OprideConfig::centred`]). Bradley–Terry rewards
/// are defined only up to such an offset, so centring changes no preference the members
/// predict between equal-length unweighted segments.
pub fn selection_values(
    mut members: Vec<Vec<f32>>,
    steps: usize,
    rows: &[usize],
    items: &[(usize, Option<Vec<f32>>)],
    pool: &[Segment],
    optimism: Option<f32>,
    centred: bool,
) -> Vec<Vec<f64>> {
    if let Some(k) = optimism {
        let stats = RewardStats::from_members(&members);
        let bonus = pref_model::RewardAggregate::Optimistic { k };
        for r in &mut members {
            for (v, &s) in r.iter_mut().zip(&stats.std) {
                *v = bonus.combine(*v, s);
            }
        }
    }
    if centred {
        // The mean over the steps the base segments cover (padding beyond a segment's
        // length is not a step).
        let mut used: Vec<(usize, usize)> = items
            .iter()
            .zip(rows)
            .map(|((b, _), &row)| (row, pool[*b].length))
            .collect();
        used.sort_unstable();
        used.dedup();
        let count: usize = used.iter().map(|&(_, len)| len).sum();
        for r in &mut members {
            let sum: f64 = used
                .iter()
                .map(|&(row, len)| {
                    r[row * steps..row * steps + len]
                        .iter()
                        .map(|&v| f64::from(v))
                        .sum::<f64>()
                })
                .sum();
            let mean = (sum / count.max(1) as f64) as f32;
            for v in r.iter_mut() {
                *v -= mean;
            }
        }
    }
    members
        .iter()
        .map(|r| {
            items
                .iter()
                .zip(rows)
                .map(|((b, w), &row)| {
                    let start = row * steps;
                    let len = pool[*b].length;
                    let rewards = &r[start..start + len];
                    match w {
                        None => rewards.iter().map(|&v| f64::from(v)).sum(),
                        Some(w) => rewards
                            .iter()
                            .zip(w)
                            .map(|(&v, &w)| f64::from(v) * f64::from(w))
                            .sum(),
                    }
                })
                .collect()
        })
        .collect()
}

/// RW: how the augmented pool `D_aug` is built from the base segments.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomWeights {
    /// Weight distribution.
    pub scheme: WeightScheme,
    /// Weightings `L` per base segment.
    pub per_segment: usize,
    /// `|D_aug|` (10 000 in the paper): base segments are subsampled to fit. A candidate
    /// pool with fewer than `pool_size / per_segment` segments gives a smaller `D_aug` (the
    /// cell's selection diagnostics report the real size).
    pub pool_size: usize,
    /// Also put each chosen base segment's unweighted copy in `D_aug` (one reading of
    /// Eq. 11, whose augmented set extends the dataset's segments rather than replacing
    /// them). The copies count towards `pool_size`.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub unweighted_copy: bool,
}

impl Default for RandomWeights {
    fn default() -> Self {
        Self {
            scheme: WeightScheme::ClippedGaussian,
            per_segment: 10,
            pool_size: 10_000,
            unweighted_copy: false,
        }
    }
}

/// OPRIDE's selection modules; `None` switches a module off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OprideConfig {
    /// RW: random weights on the candidate segments.
    pub random_weights: Option<RandomWeights>,
    /// OB: the bonus coefficient k of `μ + kσ` in the selection values (0.1 in the paper).
    pub optimism: Option<f32>,
    /// VD: value-difference selection; off: uniform pairs from the (augmented) pool.
    pub value_difference: Option<VdForm>,
    /// Offset-invariant VD: each member's per-step rewards centred over the pool before
    /// `Ṽ` (see [`selection_values`]). Off in the paper's method as printed; with random
    /// weights, the literal form picks pairs by the members' reward offsets times the
    /// items' weight sums rather than by their disagreement.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub centred: bool,
}

impl Default for OprideConfig {
    fn default() -> Self {
        Self {
            random_weights: Some(RandomWeights::default()),
            optimism: Some(0.1),
            value_difference: Some(VdForm::Eq9),
            centred: false,
        }
    }
}

/// An item of `D_aug`: (base-segment index into the pool, weights; `None` is unweighted).
pub type AugmentedItem = (usize, Option<Vec<f32>>);

/// The OPRIDE query strategy.
#[derive(Debug, Clone)]
pub struct OprideStrategy {
    config: OprideConfig,
    /// `D_aug`, built from the pool on first use: (base segment index, weights).
    augmented: Option<Vec<(usize, Option<Vec<f32>>)>>,
    /// The last round's choice (for logging).
    last: Option<VdChoice>,
    /// Whether the note that RW does not apply to recorded pairs was logged.
    warned_recorded: bool,
}

impl OprideStrategy {
    /// A strategy with the given modules.
    pub fn new(config: OprideConfig) -> Result<Self> {
        if let Some(rw) = config.random_weights {
            if rw.per_segment == 0 || rw.pool_size < 2 {
                return Err(Error::Config {
                    config: "OPRIDE",
                    field: "random_weights",
                    problem: format!(
                        "per_segment must be >= 1 and pool_size >= 2, found {} / {}",
                        rw.per_segment, rw.pool_size
                    ),
                });
            }
        }
        if config
            .optimism
            .is_some_and(|k| !(k >= 0.0 && k.is_finite()))
        {
            return Err(Error::Config {
                config: "OPRIDE",
                field: "optimism",
                problem: format!("k must be finite and >= 0, found {:?}", config.optimism),
            });
        }
        Ok(Self {
            config,
            augmented: None,
            last: None,
            warned_recorded: false,
        })
    }

    /// The last round's VD choice.
    pub fn last_choice(&self) -> Option<VdChoice> {
        self.last
    }

    /// `D_aug` once the first selection has built it: (base-segment index, weights).
    pub fn augmented(&self) -> Option<&[AugmentedItem]> {
        self.augmented.as_deref()
    }

    /// The weight sums `Σ_h w_h` of `D_aug`'s items (a segment's length when unweighted),
    /// once built.
    pub fn augmented_weight_sums(&self, pool: &[Segment]) -> Option<Vec<f64>> {
        self.augmented().map(|aug| {
            aug.iter()
                .map(|(b, w)| {
                    w.as_ref().map_or(pool[*b].length as f64, |w| {
                        w.iter().map(|&v| f64::from(v)).sum()
                    })
                })
                .collect()
        })
    }

    /// `D_aug` for a pool of base segments: every base segment unweighted without RW; with RW,
    /// `pool_size / per_segment` base segments sampled without replacement (at most the
    /// pool), each with `per_segment` fresh weightings (with `unweighted_copy`, its
    /// unweighted copy and `per_segment − 1` weightings). Items are (base-segment index,
    /// weights).
    pub fn augmented_pool(
        &self,
        pool: &[Segment],
        rng: &mut StdRng,
    ) -> Vec<(usize, Option<Vec<f32>>)> {
        match self.config.random_weights {
            None => (0..pool.len()).map(|b| (b, None)).collect(),
            Some(rw) => {
                let bases = (rw.pool_size / rw.per_segment).clamp(1, pool.len());
                if bases * rw.per_segment < rw.pool_size {
                    tracing::warn!(
                        requested = rw.pool_size,
                        built = bases * rw.per_segment,
                        candidates = pool.len(),
                        "D_aug is smaller than configured: too few candidate segments"
                    );
                }
                let chosen = sample(rng, pool.len(), bases).into_vec();
                let mut out = Vec::with_capacity(bases * rw.per_segment);
                for b in chosen {
                    for l in 0..rw.per_segment {
                        let w = if rw.scheme.is_unweighted() || (rw.unweighted_copy && l == 0) {
                            None
                        } else {
                            Some(rw.scheme.sample(pool[b].length, rng))
                        };
                        out.push((b, w));
                    }
                }
                out
            }
        }
    }

    /// Members' selection values of `segments` (the distinct base segments, gathered once)
    /// for `items` (index into `segments`, weights), with OB and centring as configured.
    fn values_of(
        &self,
        ctx: &QueryContext<'_>,
        segments: &[Segment],
        items: &[(usize, Option<Vec<f32>>)],
    ) -> Result<Vec<Vec<f64>>> {
        let ensemble = ctx.model.and_then(|m| m.as_ensemble()).ok_or_else(|| {
            Error::Pool("value-difference selection needs an ensemble reward model".into())
        })?;
        let bases: Vec<WeightedSegment> = segments.iter().map(|&s| s.into()).collect();
        let batch = SegmentBatch::gather(ctx.dataset, &bases)?;
        let members = ensemble.member_step_rewards(&batch)?;
        let rows: Vec<usize> = items.iter().map(|x| x.0).collect();
        Ok(selection_values(
            members,
            batch.steps,
            &rows,
            items,
            segments,
            self.config.optimism,
            self.config.centred,
        ))
    }

    fn item(pool: &[Segment], x: &(usize, Option<Vec<f32>>)) -> WeightedSegment {
        WeightedSegment {
            segment: pool[x.0],
            weights: x.1.clone(),
        }
    }
}

impl QueryStrategy for OprideStrategy {
    fn name(&self) -> String {
        let c = &self.config;
        let mut parts = vec!["PT".to_string()];
        let mut mods = Vec::new();
        if c.optimism.is_some() {
            mods.push("OB");
        }
        if c.value_difference.is_some() {
            mods.push("VD");
        }
        if c.random_weights.is_some() {
            mods.push("RW");
        }
        if !mods.is_empty() {
            parts.push(format!("({})", mods.join(" + ")));
        }
        if c.value_difference == Some(VdForm::Eq13Printed) {
            parts.push("[eq13]".into());
        }
        if c.centred {
            parts.push("[centred]".into());
        }
        if c.random_weights.is_some_and(|rw| rw.unweighted_copy) {
            parts.push("[+unweighted]".into());
        }
        format!("opride:{}", parts.join(" "))
    }

    fn last_score(&self) -> Option<f64> {
        self.last.map(|c| c.score)
    }

    /// VD's score of each recorded pair as it was recorded: RW does not apply (a recorded
    /// label answers the comparison that was asked, not a reweighted one), OB and centring
    /// do. Without VD the choice is uniform.
    fn score_pairs(
        &mut self,
        ctx: &QueryContext<'_>,
        pairs: &[PreferencePair],
    ) -> Result<Option<Vec<f64>>> {
        let Some(form) = self.config.value_difference else {
            return Ok(None);
        };
        if self.config.random_weights.is_some() && !self.warned_recorded {
            tracing::warn!(
                "OPRIDE on recorded labels: RW is not applied (the labels answer the \
                 comparisons that were recorded); OB and VD choose among the recorded pairs"
            );
            self.warned_recorded = true;
        }
        let mut segments: Vec<Segment> = pairs
            .iter()
            .flat_map(|p| [p.first.segment, p.second.segment])
            .collect();
        segments.sort_unstable();
        segments.dedup();
        let index = |s: &Segment| segments.binary_search(s).unwrap_or(0);
        let items: Vec<(usize, Option<Vec<f32>>)> = pairs
            .iter()
            .flat_map(|p| {
                [
                    (index(&p.first.segment), p.first.weights.clone()),
                    (index(&p.second.segment), p.second.weights.clone()),
                ]
            })
            .collect();
        let values = self.values_of(ctx, &segments, &items)?;
        Ok(Some(
            (0..pairs.len())
                .map(|k| pair_value_difference(&values, form, 2 * k, 2 * k + 1))
                .collect(),
        ))
    }

    fn select(
        &mut self,
        ctx: &QueryContext<'_>,
        rng: &mut StdRng,
    ) -> Result<Option<PreferencePair>> {
        crate::strategy::check_pool(ctx.pool)?;
        if self.augmented.is_none() {
            self.augmented = Some(self.augmented_pool(ctx.pool, rng));
        }
        let aug = self.augmented.as_deref().unwrap_or_default();
        let pool = ctx.pool;
        let pair_of = |a: usize, b: usize| PreferencePair {
            first: Self::item(pool, &aug[a]),
            second: Self::item(pool, &aug[b]),
        };
        let Some(form) = self.config.value_difference else {
            // Uniform pairs from the (augmented) pool.
            for _ in 0..64 {
                let a = rng.random_range(0..aug.len());
                let b = rng.random_range(0..aug.len());
                if a != b {
                    let p = pair_of(a, b);
                    if p.first != p.second && !already_asked(ctx.asked, &p) {
                        return Ok(Some(p));
                    }
                }
            }
            return Ok(None);
        };
        // Reward inference once per base segment used by the pool.
        let mut bases: Vec<usize> = aug.iter().map(|x| x.0).collect();
        bases.sort_unstable();
        bases.dedup();
        let segments: Vec<Segment> = bases.iter().map(|&b| pool[b]).collect();
        let items: Vec<(usize, Option<Vec<f32>>)> = aug
            .iter()
            .map(|(b, w)| (bases.binary_search(b).unwrap_or(0), w.clone()))
            .collect();
        let values = self.values_of(ctx, &segments, &items)?;
        let choice = value_difference_select(&values, form, |a, b| {
            let p = pair_of(a, b);
            p.first == p.second || already_asked(ctx.asked, &p)
        });
        self.last = choice;
        if let Some(c) = choice {
            tracing::info!(score = c.score, members = ?c.members, first = c.first, second = c.second, "OPRIDE VD choice");
        }
        Ok(choice.map(|c| pair_of(c.first, c.second)))
    }
}
