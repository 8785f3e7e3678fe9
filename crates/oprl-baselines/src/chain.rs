//! The didactic chain-MDP experiment of Appendix E (Fig. 2d, 7a, 7b, 10a, 10b): random
//! unweighted against random weighted queries, a linear Bradley–Terry reward fitted by
//! logistic regression, exact planning with the known dynamics, and the sub-optimality of
//! the planned policy under the true θ against the number of queries.

use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferenceSet, Segment, SegmentBatch, WeightedSegment};
use envs::{ChainConfig, ChainMdp};
use offline_rl::{ChainFeatures, PeviConfig, Truncation};
use pref_model::{
    LinearEnsemble, LinearEnsembleConfig, LinearRewardConfig, LinearRewardModel, PreferenceLearner,
    RewardModel,
};
use query_strategy::{
    run_query_loop, ExplorationConfig, OprideConfig, OprideStrategy, PairwiseExploration,
    QueryLoopConfig, QueryStrategy, RandomWeights, ScriptedTeacher, UniformStrategy, VdForm,
    WeightScheme,
};

use crate::error::{Error, Result};
use crate::seeds::derive;
use crate::workers::parallel_map;

/// One chain experiment: a chain shape, a number of instances, and the query arms compared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChainExperimentConfig {
    /// Shape of every instance.
    pub chain: ChainConfig,
    /// Instances averaged over (100 in the paper).
    pub instances: usize,
    /// Queries per instance; the curve has `max_queries + 1` points (0 queries included).
    pub max_queries: usize,
    /// Master seed; instance `i` is seeded `derive(seed, i)`.
    pub seed: u64,
    /// The weight scheme of each arm (`ones` is the unweighted arm).
    pub arms: Vec<WeightScheme>,
    /// The linear reward model and its fit.
    pub model: LinearRewardConfig,
    /// The scripted teacher.
    pub teacher: ScriptedTeacher,
    /// The point of the unweighted curve the weighted arms are measured against (64).
    pub reference_queries: usize,
    /// Active query strategies compared beside the random arms.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub strategies: Vec<ChainStrategy>,
}

/// An active query strategy on the chain MDP.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum ChainStrategy {
    /// OPRIDE's value-difference selection (Eq. 9) over `weightings` random weightings of
    /// every dataset trajectory, with a linear ensemble of `members` rewards drawn from the
    /// confidence set (its centre and boundary points).
    OprideVd {
        /// Weight distribution of the augmented pool.
        weights: WeightScheme,
        /// Weightings per trajectory (`L`).
        weightings: usize,
        /// Ensemble members `M`.
        members: usize,
    },
    /// Algorithm 2: PEVI-greedy policies of θ samples from the confidence set, the policy
    /// and θ pair maximising Eq. 9.
    Exploration {
        /// Weights of the queried trajectories.
        weights: WeightScheme,
        /// Random weightings per candidate trajectory.
        weightings: usize,
        /// θ samples per round.
        candidates: usize,
        /// PEVI's bonus scale β.
        pevi_beta: f64,
    },
}

impl ChainStrategy {
    /// OPRIDE-VD over clipped-Gaussian weighted trajectories, L = 10, M = 5.
    pub const OPRIDE_VD: ChainStrategy = ChainStrategy::OprideVd {
        weights: WeightScheme::ClippedGaussian,
        weightings: 10,
        members: 5,
    };

    /// Algorithm 2 with clipped-Gaussian weights, 4 weightings, 8 θ samples, β = 1.
    pub const EXPLORATION: ChainStrategy = ChainStrategy::Exploration {
        weights: WeightScheme::ClippedGaussian,
        weightings: 4,
        candidates: 8,
        pevi_beta: 1.0,
    };

    /// Display name.
    pub fn label(self) -> String {
        match self {
            ChainStrategy::OprideVd { weights, .. } => format!("OPRIDE-VD ({weights})"),
            ChainStrategy::Exploration { weights, .. } => format!("Algorithm 2 ({weights})"),
        }
    }

    /// The weights its queries carry.
    pub fn weights(self) -> WeightScheme {
        match self {
            ChainStrategy::OprideVd { weights, .. }
            | ChainStrategy::Exploration { weights, .. } => weights,
        }
    }

    fn validate(self) -> Result<()> {
        let fail = |field: &'static str, problem: String| {
            Err(Error::Config {
                config: "chain strategy",
                field,
                problem,
            })
        };
        match self {
            ChainStrategy::OprideVd {
                weightings,
                members,
                ..
            } => {
                if weightings == 0 {
                    return fail("weightings", "must be at least 1, found 0".into());
                }
                if members < 2 {
                    return fail(
                        "members",
                        format!("VD needs at least 2 members, found {members}"),
                    );
                }
            }
            ChainStrategy::Exploration {
                weightings,
                candidates,
                pevi_beta,
                ..
            } => {
                if weightings == 0 {
                    return fail("weightings", "must be at least 1, found 0".into());
                }
                if candidates < 2 {
                    return fail(
                        "candidates",
                        format!("must be at least 2, found {candidates}"),
                    );
                }
                if !(pevi_beta >= 0.0 && pevi_beta.is_finite()) {
                    return fail(
                        "pevi_beta",
                        format!("must be finite and >= 0, found {pevi_beta}"),
                    );
                }
            }
        }
        Ok(())
    }
}

impl Default for ChainExperimentConfig {
    fn default() -> Self {
        Self {
            chain: ChainConfig::default(),
            instances: 100,
            max_queries: 100,
            seed: 0,
            arms: vec![WeightScheme::Ones, WeightScheme::ClippedGaussian],
            model: LinearRewardConfig::default(),
            teacher: ScriptedTeacher::default(),
            reference_queries: 64,
            strategies: Vec::new(),
        }
    }
}

impl ChainExperimentConfig {
    /// Checks every field; errors name the field and the value found.
    pub fn validate(&self) -> Result<()> {
        self.chain.validate()?;
        self.model.validate()?;
        ScriptedTeacher::new(self.teacher.tie_threshold)?;
        let fail = |field: &'static str, problem: String| Error::Config {
            config: "chain experiment",
            field,
            problem,
        };
        if self.instances == 0 {
            return Err(fail("instances", "must be at least 1, found 0".into()));
        }
        if self.max_queries == 0 {
            return Err(fail("max_queries", "must be at least 1, found 0".into()));
        }
        if self.arms.is_empty() {
            return Err(fail("arms", "must name at least one weight scheme".into()));
        }
        if let Some(dup) = self
            .arms
            .iter()
            .enumerate()
            .find(|(i, a)| self.arms[..*i].contains(a))
        {
            return Err(fail("arms", format!("lists {} twice", dup.1)));
        }
        for st in &self.strategies {
            st.validate()?;
        }
        if self.reference_queries == 0 || self.reference_queries > self.max_queries {
            return Err(fail(
                "reference_queries",
                format!(
                    "must be in 1..={} (max_queries), found {}",
                    self.max_queries, self.reference_queries
                ),
            ));
        }
        Ok(())
    }
}

/// Human-readable name of an arm.
pub fn arm_label(scheme: WeightScheme) -> String {
    if scheme.is_unweighted() {
        "unweighted".into()
    } else {
        format!("weighted ({scheme})")
    }
}

/// Aggregated curve of one arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmResult {
    /// The arm's weight scheme.
    pub scheme: WeightScheme,
    /// The active strategy (none: uniformly random pairs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<ChainStrategy>,
    /// Display name.
    pub label: String,
    /// Mean sub-optimality after `q` queries, `q = 0 ..= max_queries`.
    pub mean: Vec<f64>,
    /// Standard error of the mean.
    pub stderr: Vec<f64>,
    /// Instances whose candidate pairs ran out before `max_queries` (their curve stays at
    /// the last value: a repeated pair carries no new information).
    pub exhausted_instances: usize,
    /// Mean label accuracy of the final fit.
    pub final_fit_accuracy: f64,
}

/// How a weighted arm compares with the unweighted one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// The weighted arm.
    pub scheme: WeightScheme,
    /// Its display name.
    pub label: String,
    /// Unweighted mean sub-optimality at `reference_queries`.
    pub unweighted_at_reference: f64,
    /// This arm's mean sub-optimality at `reference_queries`.
    pub weighted_at_reference: f64,
    /// Fewest queries at which this arm's mean is at most `unweighted_at_reference`
    /// (None: not reached within `max_queries`).
    pub queries_to_match: Option<usize>,
    /// `reference_queries / queries_to_match`: how many times fewer queries it needs.
    pub query_savings: Option<f64>,
}

/// The results of one chain experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainResults {
    /// The validated configuration that produced them.
    pub config: ChainExperimentConfig,
    /// Mean optimal value `V*(s₁)` over instances (a scale for the sub-optimality).
    pub mean_optimal_value: f64,
    /// Mean sub-optimality of the uniformly random policy (another scale).
    pub mean_random_policy_suboptimality: f64,
    /// One curve per arm, in config order.
    pub arms: Vec<ArmResult>,
    /// Weighted arms against the unweighted arm (empty without an unweighted arm).
    pub comparisons: Vec<Comparison>,
}

struct InstanceResult {
    optimal_value: f64,
    random_suboptimality: f64,
    /// Per arm: the curve, whether the pool ran out, the final fit accuracy.
    arms: Vec<(Vec<f64>, bool, f64)>,
}

fn arm_seed(instance_seed: u64, scheme: WeightScheme) -> u64 {
    let tag = WeightScheme::ALL
        .iter()
        .position(|&s| s == scheme)
        .unwrap_or(0) as u64;
    derive(instance_seed, 1 + tag)
}

fn run_instance(config: &ChainExperimentConfig, index: usize) -> Result<InstanceResult> {
    let instance_seed = derive(config.seed, index as u64);
    let mdp = ChainMdp::generate(config.chain, instance_seed)?;
    let dataset = mdp.dataset()?;
    let pool = mdp.trajectories();
    let all_states: Vec<WeightedSegment> =
        pool.iter().copied().map(WeightedSegment::from).collect();
    let state_batch = SegmentBatch::gather(&dataset, &all_states)?;
    let true_rewards = mdp.true_rewards();
    let optimal_value =
        envs::tabular::initial_value(&mdp, &envs::tabular::plan(&mdp, &true_rewards).1);
    // The uniformly random policy's value: each later step is a uniformly random row.
    let n = config.chain.rows as f64;
    let random_value = true_rewards[0].iter().sum::<f64>() / n
        + true_rewards[1..]
            .iter()
            .map(|row| row.iter().sum::<f64>() / n)
            .sum::<f64>();

    let suboptimality_of = |model: &dyn RewardModel| -> Result<f64> {
        let r = model.step_rewards(&state_batch)?;
        let estimated = mdp.rewards_from_dataset_layout(&r)?;
        Ok(mdp.suboptimality(&mdp.plan(&estimated)))
    };
    let arm_run = ArmRun {
        dataset: &dataset,
        pool: &pool,
        config,
        evaluate: &suboptimality_of,
    };

    let mut arms = Vec::with_capacity(config.arms.len() + config.strategies.len());
    for &scheme in &config.arms {
        let mut model =
            LinearRewardModel::new(config.model.clone(), dataset.obs_dim(), dataset.act_dim())?;
        arms.push(arm_run.run(
            &mut UniformStrategy::weighted(scheme),
            &mut model,
            arm_seed(instance_seed, scheme),
        )?);
    }
    for (i, &st) in config.strategies.iter().enumerate() {
        let seed = derive(instance_seed, 100 + i as u64);
        arms.push(match st {
            ChainStrategy::OprideVd {
                weights,
                weightings,
                members,
            } => {
                let mut strategy = OprideStrategy::new(OprideConfig {
                    random_weights: Some(RandomWeights {
                        scheme: weights,
                        per_segment: weightings,
                        pool_size: pool.len() * weightings,
                        unweighted_copy: false,
                    }),
                    optimism: None,
                    value_difference: Some(VdForm::Eq9),
                    centred: false,
                })?;
                let mut model = LinearEnsemble::new(
                    LinearEnsembleConfig {
                        linear: config.model.clone(),
                        members,
                        seed,
                        ..LinearEnsembleConfig::default()
                    },
                    dataset.obs_dim(),
                    dataset.act_dim(),
                )?;
                // The ensemble needs a fit before the first round (0 labels: the prior).
                model.fit(&dataset, &PreferenceSet::new())?;
                arm_run.run(&mut strategy, &mut model, seed)?
            }
            ChainStrategy::Exploration {
                weights,
                weightings,
                candidates,
                pevi_beta,
            } => {
                let features = ChainFeatures::new(&mdp);
                let mut strategy = PairwiseExploration::new(
                    ExplorationConfig {
                        linear: config.model.clone(),
                        candidates,
                        weights,
                        weightings,
                        pevi: PeviConfig {
                            lambda: 1.0,
                            beta: pevi_beta,
                            truncation: Truncation::None,
                        },
                        ..ExplorationConfig::default()
                    },
                    &features,
                    features.dataset_transitions(),
                    &dataset,
                )?;
                let mut model = LinearRewardModel::new(
                    config.model.clone(),
                    dataset.obs_dim(),
                    dataset.act_dim(),
                )?;
                arm_run.run(&mut strategy, &mut model, seed)?
            }
        });
    }
    Ok(InstanceResult {
        optimal_value,
        random_suboptimality: optimal_value - random_value,
        arms,
    })
}

/// What every arm of one instance shares: data, pool, config and the evaluation.
struct ArmRun<'a> {
    dataset: &'a OfflineDataset,
    pool: &'a [Segment],
    config: &'a ChainExperimentConfig,
    evaluate: &'a dyn Fn(&dyn RewardModel) -> Result<f64>,
}

impl ArmRun<'_> {
    /// The query loop of one arm: its sub-optimality curve, whether the pool ran out, the
    /// final fit accuracy.
    fn run<M: PreferenceLearner>(
        &self,
        strategy: &mut dyn QueryStrategy,
        model: &mut M,
        seed: u64,
    ) -> Result<(Vec<f64>, bool, f64)> {
        let config = self.config;
        let mut curve = Vec::with_capacity(config.max_queries + 1);
        curve.push((self.evaluate)(&*model)?);
        let mut labels = PreferenceSet::new();
        let mut accuracy = 1.0;
        let summary = run_query_loop(
            self.dataset,
            self.pool,
            strategy,
            &mut config.teacher.clone(),
            model,
            &mut labels,
            &QueryLoopConfig {
                budget: config.max_queries,
                seed,
                ..QueryLoopConfig::default()
            },
            |round, model| {
                if let Some(fit) = &round.fit {
                    accuracy = fit.accuracy;
                }
                curve.push((self.evaluate)(model)?);
                Ok(())
            },
        )?;
        let last = curve.last().copied().unwrap_or(0.0);
        curve.resize(config.max_queries + 1, last);
        Ok((curve, summary.exhausted, accuracy))
    }
}

fn mean_and_stderr(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let v: Vec<f64> = values.collect();
    let (mean, _, se) = crate::stats::mean_std_se(&v);
    (mean, se)
}

/// Runs the experiment on `threads` worker threads (0: one per core). The result depends
/// only on the configuration, never on the thread count.
pub fn run_chain_experiment(
    config: &ChainExperimentConfig,
    threads: usize,
) -> Result<ChainResults> {
    config.validate()?;
    let instances = parallel_map(config.instances, threads, |i| run_instance(config, i))?;
    let n = instances.len() as f64;
    let specs: Vec<(WeightScheme, Option<ChainStrategy>)> = config
        .arms
        .iter()
        .map(|&s| (s, None))
        .chain(config.strategies.iter().map(|&st| (st.weights(), Some(st))))
        .collect();
    let arms: Vec<ArmResult> = specs
        .iter()
        .enumerate()
        .map(|(a, &(scheme, strategy))| {
            let (mean, stderr) = (0..=config.max_queries)
                .map(|q| mean_and_stderr(instances.iter().map(|inst| inst.arms[a].0[q])))
                .unzip();
            ArmResult {
                scheme,
                strategy,
                label: strategy.map_or_else(|| arm_label(scheme), ChainStrategy::label),
                mean,
                stderr,
                exhausted_instances: instances.iter().filter(|inst| inst.arms[a].1).count(),
                final_fit_accuracy: instances.iter().map(|inst| inst.arms[a].2).sum::<f64>() / n,
            }
        })
        .collect();
    let comparisons = compare(&arms, config.reference_queries);
    Ok(ChainResults {
        config: config.clone(),
        mean_optimal_value: instances.iter().map(|i| i.optimal_value).sum::<f64>() / n,
        mean_random_policy_suboptimality: instances
            .iter()
            .map(|i| i.random_suboptimality)
            .sum::<f64>()
            / n,
        arms,
        comparisons,
    })
}

fn compare(arms: &[ArmResult], reference: usize) -> Vec<Comparison> {
    let is_base = |a: &ArmResult| a.scheme.is_unweighted() && a.strategy.is_none();
    let Some(base) = arms.iter().find(|a| is_base(a)) else {
        return Vec::new();
    };
    let target = base.mean[reference];
    arms.iter()
        .filter(|a| !is_base(a))
        .map(|a| {
            let queries_to_match = a.mean.iter().position(|&m| m <= target);
            Comparison {
                scheme: a.scheme,
                label: a.label.clone(),
                unweighted_at_reference: target,
                weighted_at_reference: a.mean[reference],
                queries_to_match,
                query_savings: queries_to_match
                    .filter(|&q| q > 0)
                    .map(|q| reference as f64 / q as f64),
            }
        })
        .collect()
}

/// The chain-MDP figures of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ChainFigure {
    /// Fig. 2d: unweighted vs clipped-Gaussian weighted queries, d = 16, N = 16, H = 32.
    #[serde(rename = "2d")]
    Fig2d,
    /// Fig. 7a: the same comparison for d ∈ {4, 8, 16, 32, 64}.
    #[serde(rename = "7a")]
    Fig7a,
    /// Fig. 7b: the same comparison for N ∈ {4, 8, 16, 32, 64}.
    #[serde(rename = "7b")]
    Fig7b,
    /// Fig. 10a: clipped vs unclipped Gaussian weights (unweighted for reference).
    #[serde(rename = "10a")]
    Fig10a,
    /// Fig. 10b: every weight scheme.
    #[serde(rename = "10b")]
    Fig10b,
    /// Principled exploration: OPRIDE-VD and Algorithm 2 beside the random arms.
    #[serde(rename = "explore")]
    Explore,
}

impl ChainFigure {
    /// Every figure, in paper order.
    pub const ALL: [ChainFigure; 6] = [
        ChainFigure::Fig2d,
        ChainFigure::Fig7a,
        ChainFigure::Fig7b,
        ChainFigure::Fig10a,
        ChainFigure::Fig10b,
        ChainFigure::Explore,
    ];

    /// The paper's name, e.g. `2d`.
    pub fn id(self) -> &'static str {
        match self {
            ChainFigure::Fig2d => "2d",
            ChainFigure::Fig7a => "7a",
            ChainFigure::Fig7b => "7b",
            ChainFigure::Fig10a => "10a",
            ChainFigure::Fig10b => "10b",
            ChainFigure::Explore => "explore",
        }
    }

    /// What the figure shows.
    pub fn title(self) -> &'static str {
        match self {
            ChainFigure::Fig2d => "Fig. 2d: random weighted vs unweighted queries",
            ChainFigure::Fig7a => "Fig. 7a: varying the feature dimension d",
            ChainFigure::Fig7b => "Fig. 7b: varying the number of trajectories N",
            ChainFigure::Fig10a => "Fig. 10a: clipped vs unclipped Gaussian weights",
            ChainFigure::Fig10b => "Fig. 10b: weight distributions",
            ChainFigure::Explore => {
                "Principled exploration: OPRIDE-VD and Algorithm 2 vs random queries"
            }
        }
    }

    /// The experiments of the figure, one per panel, derived from `base` (whose chain shape,
    /// instances, queries, seed and model are kept; the figure sets what it varies).
    pub fn panels(self, base: &ChainExperimentConfig) -> Vec<(String, ChainExperimentConfig)> {
        use WeightScheme::*;
        let with = |chain: ChainConfig, arms: Vec<WeightScheme>| ChainExperimentConfig {
            chain,
            arms,
            strategies: Vec::new(),
            ..base.clone()
        };
        let both = vec![Ones, ClippedGaussian];
        let sweep = [4, 8, 16, 32, 64];
        match self {
            ChainFigure::Fig2d => vec![(chain_label(base.chain), with(base.chain, both))],
            ChainFigure::Fig7a => sweep
                .iter()
                .map(|&d| {
                    let c = ChainConfig {
                        feature_dim: d,
                        ..base.chain
                    };
                    (format!("d = {d}"), with(c, both.clone()))
                })
                .collect(),
            ChainFigure::Fig7b => sweep
                .iter()
                .map(|&n| {
                    let c = ChainConfig {
                        rows: n,
                        ..base.chain
                    };
                    (format!("N = {n}"), with(c, both.clone()))
                })
                .collect(),
            ChainFigure::Fig10a => vec![(
                chain_label(base.chain),
                with(base.chain, vec![Ones, ClippedGaussian, Gaussian]),
            )],
            ChainFigure::Fig10b => vec![(
                chain_label(base.chain),
                with(
                    base.chain,
                    vec![Ones, ClippedGaussian, Gaussian, Uniform, Rademacher],
                ),
            )],
            ChainFigure::Explore => vec![(
                chain_label(base.chain),
                ChainExperimentConfig {
                    strategies: vec![ChainStrategy::OPRIDE_VD, ChainStrategy::EXPLORATION],
                    ..with(base.chain, both)
                },
            )],
        }
    }
}

impl std::str::FromStr for ChainFigure {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let s = s.trim_start_matches("fig").trim_start_matches('.');
        ChainFigure::ALL
            .into_iter()
            .find(|f| f.id().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                let ids: Vec<&str> = ChainFigure::ALL.iter().map(|f| f.id()).collect();
                format!(
                    "unknown chain figure {s:?}; expected one of {}",
                    ids.join(", ")
                )
            })
    }
}

fn chain_label(c: ChainConfig) -> String {
    format!("d = {}, N = {}, H = {}", c.feature_dim, c.rows, c.horizon)
}

/// One panel of a figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Panel {
    /// Panel title, e.g. `d = 32`.
    pub label: String,
    /// The experiment behind it.
    pub results: ChainResults,
}

/// All panels of one figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FigureResults {
    /// Which figure.
    pub figure: ChainFigure,
    /// Its title.
    pub title: String,
    /// The panels, in order.
    pub panels: Vec<Panel>,
}

/// Runs every panel of `figure` from `base`.
pub fn run_chain_figure(
    figure: ChainFigure,
    base: &ChainExperimentConfig,
    threads: usize,
) -> Result<FigureResults> {
    let panels = figure
        .panels(base)
        .into_iter()
        .map(|(label, config)| {
            let results = run_chain_experiment(&config, threads)?;
            tracing::info!(figure = figure.id(), panel = %label, "chain panel done");
            Ok(Panel { label, results })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(FigureResults {
        figure,
        title: figure.title().to_string(),
        panels,
    })
}
