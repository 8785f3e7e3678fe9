//! PEVI (pessimistic value iteration, the paper's Algorithm 3; Jin, Yang & Wang 2021) and
//! pessimistic policy evaluation (PPE, Algorithm 4) for linear MDPs, on nalgebra.
//!
//! For `h = H−1 … 0` (0-based steps):
//! `Λ_h = λI + Σ_τ φ_τ φ_τᵀ`, `ŵ_h = Λ_h⁻¹ Σ_τ φ_τ (r_τ + V̂_{h+1}(s′_τ))`,
//! `Γ_h(s, a) = β·(φ(s, a)ᵀ Λ_h⁻¹ φ(s, a))^½`,
//! `Q̂_h(s, a) = clip(φᵀŵ_h − Γ_h, lo_h, hi_h)` (the paper's `min{·, H − h + 1}⁺` for
//! rewards in `[0, 1]`), `V̂_h(s) = max_a Q̂_h(s, a)` (PEVI) or `Q̂_h(s, π_h(s))` (PPE).
//!
//! The Gram matrices depend on the data only, not on the rewards, so [`PeviData`] factors
//! them once and [`PeviData::solve`] runs for any number of reward vectors (Algorithm 2
//! solves one per sampled reward parameter).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use envs::chain::ChainMdp;
use envs::tabular::TabularPolicy;

use crate::error::{Error, Result};

/// A feature map `φ_h(s, a) ∈ R^d` over finitely many states per step and actions.
pub trait LinearFeatures {
    /// Feature dimension `d`.
    fn dim(&self) -> usize;
    /// Steps `H`.
    fn horizon(&self) -> usize;
    /// States at step `h`.
    fn states(&self, h: usize) -> usize;
    /// Actions.
    fn actions(&self) -> usize;
    /// Writes `φ_h(s, a)` into `out` (length `dim()`).
    fn feature(&self, h: usize, s: usize, a: usize, out: &mut [f64]);
}

/// One logged transition: at step `h`, state `s`, action `a`, reaching state `next` of step
/// `h + 1` (`None` at the last step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinearTransition {
    /// Step.
    pub h: usize,
    /// State index at step `h`.
    pub s: usize,
    /// Action.
    pub a: usize,
    /// State index at step `h + 1`.
    pub next: Option<usize>,
}

/// How the pessimistic Q-values are clipped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum Truncation {
    /// `[0, H − h]` (0-based `h`): the paper's choice, for rewards in `[0, 1]`.
    #[default]
    UnitRewards,
    /// `[(H − h)·min, (H − h)·max]` for rewards known to lie in `[min, max]`.
    RewardRange {
        /// Smallest possible reward.
        min: f64,
        /// Largest possible reward.
        max: f64,
    },
    /// No clipping.
    None,
}

/// PEVI's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PeviConfig {
    /// Ridge regulariser λ.
    pub lambda: f64,
    /// Bonus scale β (0: plain least-squares value iteration).
    pub beta: f64,
    /// Clipping of the Q-values.
    pub truncation: Truncation,
}

impl Default for PeviConfig {
    fn default() -> Self {
        Self {
            lambda: 1.0,
            beta: 1.0,
            truncation: Truncation::UnitRewards,
        }
    }
}

/// The pessimistic estimates of one solve.
#[derive(Debug, Clone, PartialEq)]
pub struct PeviSolution {
    /// `Q̂_h(s, a)`, indexed `[h][s][a]`.
    pub q: Vec<Vec<Vec<f64>>>,
    /// `V̂_h(s)`, indexed `[h][s]`.
    pub v: Vec<Vec<f64>>,
    /// The greedy action at every step and state, `[h][s]` (all `H` steps).
    pub actions: Vec<Vec<usize>>,
    /// The ridge weights `ŵ_h`.
    pub weights: Vec<DVector<f64>>,
}

impl PeviSolution {
    /// The greedy policy as a [`TabularPolicy`] (its rows are the non-final steps, as the
    /// layered-MDP planners use it).
    pub fn policy(&self) -> TabularPolicy {
        let h = self.actions.len();
        TabularPolicy::from_table(self.actions[..h.saturating_sub(1)].to_vec())
    }
}

/// The data side of PEVI: transitions grouped by step, with `Λ_h⁻¹` factored once.
#[derive(Debug, Clone)]
pub struct PeviData {
    dim: usize,
    horizon: usize,
    states: Vec<usize>,
    actions: usize,
    /// Features of every `(h, s, a)`, `[h][s·A + a]`.
    table: Vec<Vec<DVector<f64>>>,
    /// `Λ_h⁻¹`.
    lambda_inv: Vec<DMatrix<f64>>,
    /// Bonus norms `‖φ(s, a)‖_{Λ_h⁻¹}`, `[h][s·A + a]`.
    bonus_norm: Vec<Vec<f64>>,
    transitions: Vec<LinearTransition>,
    lambda: f64,
}

impl PeviData {
    /// Groups `transitions` by step and factors the regularised Gram matrices.
    pub fn new<F: LinearFeatures + ?Sized>(
        features: &F,
        transitions: Vec<LinearTransition>,
        lambda: f64,
    ) -> Result<Self> {
        let (d, horizon, actions) = (features.dim(), features.horizon(), features.actions());
        if !(lambda > 0.0 && lambda.is_finite()) {
            return Err(Error::Config {
                config: "pevi",
                field: "lambda",
                problem: format!("must be positive and finite, found {lambda}"),
            });
        }
        let states: Vec<usize> = (0..horizon).map(|h| features.states(h)).collect();
        for (i, t) in transitions.iter().enumerate() {
            let bad = |what: String| {
                Err(Error::Training(format!(
                    "PEVI transition {i} ({t:?}): {what}"
                )))
            };
            if t.h >= horizon {
                return bad(format!("step {} outside horizon {horizon}", t.h));
            }
            if t.s >= states[t.h] || t.a >= actions {
                return bad(format!(
                    "state must be < {} and action < {actions}",
                    states[t.h]
                ));
            }
            match t.next {
                Some(n) if t.h + 1 >= horizon || n >= states[t.h + 1] => {
                    return bad("next state outside the next step".into())
                }
                None if t.h + 1 < horizon => {
                    return bad("missing next state before the last step".into())
                }
                _ => {}
            }
        }
        let mut buf = vec![0.0; d];
        let table: Vec<Vec<DVector<f64>>> = (0..horizon)
            .map(|h| {
                (0..states[h] * actions)
                    .map(|i| {
                        features.feature(h, i / actions, i % actions, &mut buf);
                        DVector::from_column_slice(&buf)
                    })
                    .collect()
            })
            .collect();
        let mut lambda_inv = Vec::with_capacity(horizon);
        for h in 0..horizon {
            let mut gram = DMatrix::<f64>::identity(d, d) * lambda;
            for t in transitions.iter().filter(|t| t.h == h) {
                let phi = &table[h][t.s * actions + t.a];
                gram.ger(1.0, phi, phi, 1.0);
            }
            let inv = gram
                .cholesky()
                .ok_or_else(|| {
                    Error::Training(format!(
                        "PEVI: Gram matrix of step {h} is not positive definite"
                    ))
                })?
                .inverse();
            lambda_inv.push(inv);
        }
        let bonus_norm = (0..horizon)
            .map(|h| {
                table[h]
                    .iter()
                    .map(|phi| (phi.dot(&(&lambda_inv[h] * phi))).max(0.0).sqrt())
                    .collect()
            })
            .collect();
        Ok(Self {
            dim: d,
            horizon,
            states,
            actions,
            table,
            lambda_inv,
            bonus_norm,
            transitions,
            lambda,
        })
    }

    /// The transitions, in the order rewards are given.
    pub fn transitions(&self) -> &[LinearTransition] {
        &self.transitions
    }

    /// The regulariser λ.
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// `‖φ_h(s, a)‖_{Λ_h⁻¹}`: the data's uncertainty about `(h, s, a)`.
    pub fn uncertainty(&self, h: usize, s: usize, a: usize) -> f64 {
        self.bonus_norm[h][s * self.actions + a]
    }

    /// PEVI (Algorithm 3): the pessimistic greedy policy for one reward per transition.
    pub fn solve(&self, rewards: &[f64], config: &PeviConfig) -> Result<PeviSolution> {
        self.backward(rewards, config, None)
    }

    /// PPE (Algorithm 4): pessimistic values of the fixed policy `actions[h][s]` (all `H`
    /// steps).
    pub fn evaluate(
        &self,
        actions: &[Vec<usize>],
        rewards: &[f64],
        config: &PeviConfig,
    ) -> Result<PeviSolution> {
        if actions.len() != self.horizon
            || actions
                .iter()
                .zip(&self.states)
                .any(|(row, &n)| row.len() != n)
            || actions.iter().flatten().any(|&a| a >= self.actions)
        {
            return Err(Error::Training(format!(
                "PPE: the policy must give an action < {} for every state of all {} steps",
                self.actions, self.horizon
            )));
        }
        self.backward(rewards, config, Some(actions))
    }

    fn backward(
        &self,
        rewards: &[f64],
        config: &PeviConfig,
        fixed: Option<&[Vec<usize>]>,
    ) -> Result<PeviSolution> {
        if rewards.len() != self.transitions.len() {
            return Err(Error::Training(format!(
                "PEVI: expected {} rewards (one per transition), found {}",
                self.transitions.len(),
                rewards.len()
            )));
        }
        if let Some(i) = rewards.iter().position(|r| !r.is_finite()) {
            return Err(Error::Training(format!(
                "PEVI: reward {i} is {}",
                rewards[i]
            )));
        }
        let (hn, na) = (self.horizon, self.actions);
        let mut q: Vec<Vec<Vec<f64>>> = self
            .states
            .iter()
            .map(|&n| vec![vec![0.0; na]; n])
            .collect();
        let mut v: Vec<Vec<f64>> = self.states.iter().map(|&n| vec![0.0; n]).collect();
        let mut actions: Vec<Vec<usize>> = self.states.iter().map(|&n| vec![0; n]).collect();
        let mut weights = vec![DVector::zeros(self.dim); hn];
        for h in (0..hn).rev() {
            let mut b = DVector::<f64>::zeros(self.dim);
            for (t, &r) in self
                .transitions
                .iter()
                .zip(rewards)
                .filter(|(t, _)| t.h == h)
            {
                let next_v = t.next.map_or(0.0, |n| v[h + 1][n]);
                b.axpy(r + next_v, &self.table[h][t.s * na + t.a], 1.0);
            }
            let w = &self.lambda_inv[h] * b;
            let remaining = (hn - h) as f64;
            let (lo, hi) = match config.truncation {
                Truncation::UnitRewards => (0.0, remaining),
                Truncation::RewardRange { min, max } => (remaining * min, remaining * max),
                Truncation::None => (f64::NEG_INFINITY, f64::INFINITY),
            };
            for s in 0..self.states[h] {
                for a in 0..na {
                    let i = s * na + a;
                    let raw = self.table[h][i].dot(&w) - config.beta * self.bonus_norm[h][i];
                    q[h][s][a] = raw.clamp(lo, hi);
                }
                let a = match fixed {
                    Some(pi) => pi[h][s],
                    None => argmax(&q[h][s]),
                };
                actions[h][s] = a;
                v[h][s] = q[h][s][a];
            }
            weights[h] = w;
        }
        Ok(PeviSolution {
            q,
            v,
            actions,
            weights,
        })
    }
}

fn argmax(xs: &[f64]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}

/// The chain MDP as a linear MDP: `φ_h(s_h^j, a) = [φ(s_h^j); e_a]`. The first block
/// carries the state reward `φ(s)ᵀθ`, the one-hot second block the deterministic transition
/// to row `a`, so `Q_h(s, a) = φ(s)ᵀθ + V_{h+1}(s_{h+1}^a)` is linear in it.
#[derive(Debug, Clone, Copy)]
pub struct ChainFeatures<'a> {
    mdp: &'a ChainMdp,
}

impl<'a> ChainFeatures<'a> {
    /// The feature map of `mdp`.
    pub fn new(mdp: &'a ChainMdp) -> Self {
        Self { mdp }
    }

    /// The reward of each transition under state-reward parameter `theta` (length `d`):
    /// `φ(s_τ)ᵀθ`.
    pub fn rewards(&self, transitions: &[LinearTransition], theta: &[f64]) -> Vec<f64> {
        transitions
            .iter()
            .map(|t| {
                self.mdp
                    .feature(t.h, t.s)
                    .iter()
                    .zip(theta)
                    .map(|(&f, &w)| f64::from(f) * w)
                    .sum()
            })
            .collect()
    }

    /// The dataset's transitions: row `i` takes action `a_i` at every step.
    pub fn dataset_transitions(&self) -> Vec<LinearTransition> {
        let c = self.mdp.config();
        (0..c.rows)
            .flat_map(|i| {
                (0..c.horizon).map(move |h| LinearTransition {
                    h,
                    s: i,
                    a: i,
                    next: (h + 1 < c.horizon).then_some(i),
                })
            })
            .collect()
    }
}

impl LinearFeatures for ChainFeatures<'_> {
    fn dim(&self) -> usize {
        let c = self.mdp.config();
        c.feature_dim + c.rows
    }
    fn horizon(&self) -> usize {
        self.mdp.config().horizon
    }
    fn states(&self, _h: usize) -> usize {
        self.mdp.config().rows
    }
    fn actions(&self) -> usize {
        self.mdp.config().rows
    }
    fn feature(&self, h: usize, s: usize, a: usize, out: &mut [f64]) {
        let d = self.mdp.config().feature_dim;
        for (o, &f) in out[..d].iter_mut().zip(self.mdp.feature(h, s)) {
            *o = f64::from(f);
        }
        out[d..].fill(0.0);
        out[d + a] = 1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::chain::ChainConfig;
    use envs::tabular::{evaluate, initial_value, plan};
    use nn_kernels::SplitMix64;

    fn chain() -> ChainMdp {
        ChainMdp::generate(
            ChainConfig {
                rows: 4,
                horizon: 6,
                feature_dim: 3,
            },
            7,
        )
        .unwrap()
    }

    /// Random-action trajectories: every (state, action) direction is covered many times.
    fn covering(mdp: &ChainMdp, episodes: usize) -> Vec<LinearTransition> {
        let c = mdp.config();
        let mut rng = SplitMix64::new(3);
        let mut out = Vec::new();
        for _ in 0..episodes {
            let mut s = rng.index(c.rows);
            for h in 0..c.horizon {
                let a = rng.index(c.rows);
                let next = (h + 1 < c.horizon).then_some(a);
                out.push(LinearTransition { h, s, a, next });
                s = a;
            }
        }
        out
    }

    fn theta(mdp: &ChainMdp) -> Vec<f64> {
        mdp.theta().iter().map(|&t| f64::from(t)).collect()
    }

    #[test]
    fn pevi_recovers_the_optimal_policy_when_the_data_covers_it() {
        let mdp = chain();
        let f = ChainFeatures::new(&mdp);
        let data = PeviData::new(&f, covering(&mdp, 400), 1e-3).unwrap();
        let rewards = f.rewards(data.transitions(), &theta(&mdp));
        let config = PeviConfig {
            lambda: 1e-3,
            beta: 0.1,
            truncation: Truncation::None,
        };
        let sol = data.solve(&rewards, &config).unwrap();
        let policy = sol.policy();
        assert!(
            mdp.suboptimality(&policy) < 1e-9,
            "{}",
            mdp.suboptimality(&policy)
        );
        // Pessimism: the estimate never exceeds the policy's true value.
        let true_v = evaluate(&mdp, &policy, &mdp.true_rewards());
        for s in 0..4 {
            assert!(
                sol.v[0][s] <= true_v[0][s] + 1e-9,
                "{} > {}",
                sol.v[0][s],
                true_v[0][s]
            );
            assert!(sol.v[0][s] > true_v[0][s] - 1.0, "bonus too loose");
        }
        let (_, optimal) = plan(&mdp, &mdp.true_rewards());
        assert!((initial_value(&mdp, &optimal) - initial_value(&mdp, &true_v)).abs() < 1e-9);
    }

    #[test]
    fn ppe_lower_bounds_a_fixed_policy_and_a_larger_beta_is_more_pessimistic() {
        let mdp = chain();
        let f = ChainFeatures::new(&mdp);
        let data = PeviData::new(&f, covering(&mdp, 50), 1.0).unwrap();
        let rewards = f.rewards(data.transitions(), &theta(&mdp));
        // Stay in the current row: the dataset's behaviour on the chain.
        let stay: Vec<Vec<usize>> = (0..6).map(|_| (0..4).collect()).collect();
        let truth = evaluate(
            &mdp,
            &TabularPolicy::from_table(stay[..5].to_vec()),
            &mdp.true_rewards(),
        );
        let mut last = f64::INFINITY;
        for beta in [0.5, 1.0, 2.0] {
            let config = PeviConfig {
                lambda: 1.0,
                beta,
                truncation: Truncation::None,
            };
            let est = data.evaluate(&stay, &rewards, &config).unwrap();
            let v0: f64 = est.v[0].iter().sum();
            assert!(v0 < last);
            last = v0;
            if beta >= 1.0 {
                for s in 0..4 {
                    assert!(
                        est.v[0][s] <= truth[0][s],
                        "beta {beta}: {} > {}",
                        est.v[0][s],
                        truth[0][s]
                    );
                }
            }
        }
    }

    #[test]
    fn the_bonus_is_large_where_the_data_is_thin_and_truncation_clips() {
        let mdp = chain();
        let f = ChainFeatures::new(&mdp);
        let data = PeviData::new(&f, f.dataset_transitions(), 1.0).unwrap();
        // Row data only: action a_j is seen in row j alone, so switching rows is uncertain.
        assert!(data.uncertainty(2, 0, 0) < data.uncertainty(2, 0, 3));
        let rewards = vec![1.0; data.transitions().len()];
        let sol = data.solve(&rewards, &PeviConfig::default()).unwrap();
        for h in 0..6 {
            for s in 0..4 {
                assert!(sol.q[h][s]
                    .iter()
                    .all(|&q| (0.0..=(6 - h) as f64).contains(&q)));
            }
        }
    }

    #[test]
    fn malformed_inputs_are_errors() {
        let mdp = chain();
        let f = ChainFeatures::new(&mdp);
        let bad = vec![LinearTransition {
            h: 9,
            s: 0,
            a: 0,
            next: None,
        }];
        assert!(PeviData::new(&f, bad, 1.0)
            .unwrap_err()
            .to_string()
            .contains("outside horizon"));
        let data = PeviData::new(&f, f.dataset_transitions(), 1.0).unwrap();
        let err = data.solve(&[1.0], &PeviConfig::default()).unwrap_err();
        assert!(err.to_string().contains("expected 24 rewards"), "{err}");
        assert!(PeviData::new(&f, vec![], 0.0).is_err());
    }
}
