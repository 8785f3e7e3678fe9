//! The didactic chain MDP of the paper's Appendix E.
//!
//! `N·H` states `s_h^j` (row `j`, step `h`) and `N` actions; action `a_j` moves to
//! `s_{h+1}^j` from any state of step `h`. Rewards live on states, `r(s) = φ(s)ᵀθ`, with
//! `φ(s) ~ N(0, I_d)` drawn once per instance and `θ ~ N(0, I_d)`. The dataset holds the `N`
//! trajectories that each repeat one action (row `i` from start to end): they cover every
//! state and never intersect. Episodes start in a uniformly random state of step 0 (the
//! dataset's start states); because transitions ignore the current state, the
//! sub-optimality of a policy does not depend on that choice.

use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use datasets::{DatasetBuilder, OfflineDataset, Segment, Transition};

use crate::error::{Error, Result};
use crate::tabular::{self, LayeredMdp, StateRewards, TabularPolicy};

/// Shape of a chain instance. Defaults are the paper's (`N = 16`, `H = 32`, `d = 16`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ChainConfig {
    /// Number of rows and of actions, `N`.
    pub rows: usize,
    /// Horizon `H` (states per row).
    pub horizon: usize,
    /// Feature dimension `d`.
    pub feature_dim: usize,
}

impl Default for ChainConfig {
    fn default() -> Self {
        Self {
            rows: 16,
            horizon: 32,
            feature_dim: 16,
        }
    }
}

impl ChainConfig {
    /// Checks the ranges: at least two rows, two steps and one feature.
    pub fn validate(&self) -> Result<()> {
        let check = |field: &'static str, value: usize, min: usize| {
            if value < min {
                Err(Error::Config {
                    config: "chain",
                    field,
                    problem: format!("must be at least {min}, found {value}"),
                })
            } else {
                Ok(())
            }
        };
        check("rows", self.rows, 2)?;
        check("horizon", self.horizon, 2)?;
        check("feature_dim", self.feature_dim, 1)?;
        Ok(())
    }
}

/// One sampled chain instance: features and the true reward parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainMdp {
    config: ChainConfig,
    seed: u64,
    /// `[H, N, d]` features.
    features: Vec<f32>,
    /// `[d]` true reward parameter.
    theta: Vec<f32>,
}

impl ChainMdp {
    /// Samples an instance from `seed`.
    pub fn generate(config: ChainConfig, seed: u64) -> Result<Self> {
        config.validate()?;
        let mut rng = StdRng::seed_from_u64(seed);
        let n = config.horizon * config.rows * config.feature_dim;
        let features: Vec<f32> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
        let theta: Vec<f32> = (0..config.feature_dim)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        Ok(Self {
            config,
            seed,
            features,
            theta,
        })
    }

    /// The instance's shape.
    pub fn config(&self) -> ChainConfig {
        self.config
    }

    /// The true reward parameter θ.
    pub fn theta(&self) -> &[f32] {
        &self.theta
    }

    /// Feature vector φ(s_h^j).
    pub fn feature(&self, h: usize, j: usize) -> &[f32] {
        let d = self.config.feature_dim;
        let i = (h * self.config.rows + j) * d;
        &self.features[i..i + d]
    }

    /// State rewards `φ(s_h^j)ᵀθ` for any parameter `theta` (length `d`).
    pub fn rewards_for(&self, theta: &[f64]) -> Result<StateRewards> {
        if theta.len() != self.config.feature_dim {
            return Err(Error::Shape {
                what: "chain reward parameter",
                expected: self.config.feature_dim,
                shape: format!("[{}]", self.config.feature_dim),
                found: theta.len(),
            });
        }
        Ok((0..self.config.horizon)
            .map(|h| {
                (0..self.config.rows)
                    .map(|j| {
                        self.feature(h, j)
                            .iter()
                            .zip(theta)
                            .map(|(&f, &t)| f64::from(f) * t)
                            .sum()
                    })
                    .collect()
            })
            .collect())
    }

    /// The true state rewards `φ(s)ᵀθ`.
    pub fn true_rewards(&self) -> StateRewards {
        let theta: Vec<f64> = self.theta.iter().map(|&t| f64::from(t)).collect();
        // The length matches by construction.
        self.rewards_for(&theta).unwrap_or_default()
    }

    /// Converts `[N, H]`-shaped per-step values of the dataset's episodes (episode `i` is row
    /// `i`) into state rewards `[H][N]`.
    pub fn rewards_from_dataset_layout(&self, per_episode_step: &[f32]) -> Result<StateRewards> {
        let (n, h_max) = (self.config.rows, self.config.horizon);
        if per_episode_step.len() != n * h_max {
            return Err(Error::Shape {
                what: "chain per-step rewards",
                expected: n * h_max,
                shape: format!("[{n} episodes, {h_max} steps]"),
                found: per_episode_step.len(),
            });
        }
        Ok((0..h_max)
            .map(|h| {
                (0..n)
                    .map(|j| f64::from(per_episode_step[j * h_max + h]))
                    .collect()
            })
            .collect())
    }

    /// The offline dataset: `N` episodes, episode `i` takes action `a_i` at every step and
    /// stays in row `i`. Observations are the features φ(s); actions are one-hot; rewards
    /// are the true rewards; the last step is a timeout (finite horizon), never a terminal.
    pub fn dataset(&self) -> Result<OfflineDataset> {
        let ChainConfig {
            rows,
            horizon,
            feature_dim,
        } = self.config;
        let rewards = self.true_rewards();
        let mut b = DatasetBuilder::new(feature_dim, rows, true);
        let zeros = vec![0.0_f32; feature_dim];
        for i in 0..rows {
            let mut action = vec![0.0_f32; rows];
            action[i] = 1.0;
            for (h, row) in rewards.iter().enumerate() {
                let last = h + 1 == horizon;
                b.push(Transition {
                    observation: self.feature(h, i),
                    action: &action,
                    next_observation: if last { &zeros } else { self.feature(h + 1, i) },
                    reward: Some(row[i] as f32),
                    terminal: false,
                    timeout: last,
                })?;
            }
            b.end_episode();
        }
        let recipe =
            serde_json::json!({ "generator": "chain", "config": self.config, "seed": self.seed });
        Ok(b.finish("chain-mdp", recipe)?)
    }

    /// The dataset's trajectories as whole-episode segments (episode `i` = row `i`).
    pub fn trajectories(&self) -> Vec<Segment> {
        (0..self.config.rows)
            .map(|i| Segment::new(i, 0, self.config.horizon))
            .collect()
    }

    /// The optimal policy for `rewards` (exact backward induction with the known dynamics).
    pub fn plan(&self, rewards: &StateRewards) -> TabularPolicy {
        tabular::plan(self, rewards).0
    }

    /// Sub-optimality `V*(s₁) − V^π(s₁)` of `policy` under the true θ.
    pub fn suboptimality(&self, policy: &TabularPolicy) -> f64 {
        tabular::suboptimality(self, policy, &self.true_rewards())
    }
}

impl LayeredMdp for ChainMdp {
    fn horizon(&self) -> usize {
        self.config.horizon
    }
    fn states(&self, _h: usize) -> usize {
        self.config.rows
    }
    fn actions(&self) -> usize {
        self.config.rows
    }
    fn next(&self, _h: usize, _s: usize, a: usize) -> usize {
        a
    }
    fn initial_states(&self) -> Vec<usize> {
        (0..self.config.rows).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tabular::{evaluate, initial_value};

    fn small() -> ChainMdp {
        ChainMdp::generate(
            ChainConfig {
                rows: 3,
                horizon: 4,
                feature_dim: 2,
            },
            7,
        )
        .unwrap()
    }

    #[test]
    fn dataset_covers_every_state_once_and_trajectories_never_intersect() {
        let mdp = ChainMdp::generate(ChainConfig::default(), 1).unwrap();
        let ds = mdp.dataset().unwrap();
        let (n, h_max) = (16, 32);
        assert_eq!(ds.num_episodes(), n);
        let mut visits = vec![vec![0usize; n]; h_max];
        for (i, seg) in mdp.trajectories().iter().enumerate() {
            let view = ds.segment(seg).unwrap();
            for h in 0..h_max {
                // Identify the state by its feature vector.
                let j = (0..n)
                    .find(|&j| view.observation(h) == mdp.feature(h, j))
                    .expect("every observation is a state feature");
                assert_eq!(j, i, "trajectory {i} leaves its row at step {h}");
                visits[h][j] += 1;
                // The action is a_i, one-hot.
                assert_eq!(view.action(h).iter().position(|&a| a == 1.0), Some(i));
            }
            assert!(view.timeouts()[h_max - 1] && !view.terminals().iter().any(|&t| t));
        }
        assert!(
            visits.iter().flatten().all(|&v| v == 1),
            "each state visited exactly once"
        );
    }

    #[test]
    fn planning_matches_brute_force_on_small_instances() {
        for seed in 0..20 {
            let mdp = ChainMdp::generate(
                ChainConfig {
                    rows: 3,
                    horizon: 4,
                    feature_dim: 2,
                },
                seed,
            )
            .unwrap();
            let r = mdp.true_rewards();
            let (policy, values) = tabular::plan(&mdp, &r);
            for start in 0..3 {
                // Enumerate all 3^3 action sequences from this start.
                let mut best = f64::NEG_INFINITY;
                for code in 0..27usize {
                    let (mut s, mut ret, mut c) = (start, r[0][start], code);
                    for h in 0..3 {
                        let a = c % 3;
                        c /= 3;
                        s = mdp.next(h, s, a);
                        ret += r[h + 1][s];
                    }
                    best = best.max(ret);
                }
                assert!((values[0][start] - best).abs() < 1e-9);
                let v_pi = evaluate(&mdp, &policy, &r);
                assert!((v_pi[0][start] - best).abs() < 1e-9);
            }
            assert!(mdp.suboptimality(&policy).abs() < 1e-9);
        }
    }

    #[test]
    fn a_bad_policy_has_positive_suboptimality() {
        let mdp = small();
        let r = mdp.true_rewards();
        let neg: StateRewards = r
            .iter()
            .map(|row| row.iter().map(|v| -v).collect())
            .collect();
        let worst = mdp.plan(&neg);
        let (_, opt) = tabular::plan(&mdp, &r);
        let gap = mdp.suboptimality(&worst);
        assert!(gap > 0.0);
        assert!(
            (gap - (initial_value(&mdp, &opt) - initial_value(&mdp, &evaluate(&mdp, &worst, &r))))
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn generation_is_seeded_and_configs_are_checked() {
        assert_eq!(small(), small());
        assert_eq!(
            small().dataset().unwrap().hash(),
            small().dataset().unwrap().hash()
        );
        let e = ChainMdp::generate(
            ChainConfig {
                rows: 1,
                ..ChainConfig::default()
            },
            0,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`rows`") && e.contains("found 1"), "{e}");
    }
}
