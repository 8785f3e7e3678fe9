//! Implicit Q-Learning (Kostrikov, Nair & Levine 2021; the paper's Eq. 14–15 and Table 4),
//! with `K` independent agents trained in one process on stacked weights.
//!
//! One step of each agent, on its own minibatch of `batch_size` transitions:
//! - value: `L_V = E[L₂^τ(min(Q̄₁, Q̄₂)(s, a) − V(s))]`, `L₂^τ(u) = |τ − 1(u < 0)|·u²`;
//! - actor (AWR): `L_π = −E[min(exp(α·(Q̄(s, a) − V(s))), w_max) · log π(a | s)]`, with
//!   `π(· | s) = N(tanh(μ(s)), exp(log σ))` and a state-independent, clamped `log σ`;
//! - critic: `L_Q = E[Σᵢ (Qᵢ(s, a) − r − γ·(1 − d)·V(s′))²]`;
//! - Polyak update of the target critics with rate `target_update`.
//!
//! All three losses are computed from the networks as they were at the start of the step
//! (as CORL's PyTorch IQL does), so each step is one simultaneous gradient step.
//! Timeouts are not terminals: only `terminals` zero the bootstrap.

use std::fmt;
use std::path::{Path, PathBuf};

use rand::RngCore;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use datasets::OfflineDataset;
use nn_kernels::{Adam, AdamConfig, AdamState, MlpShape, MlpWorkspace, SplitMix64, StackedMlp};

use crate::algorithm::{OfflineAlgorithm, Policy};
use crate::checkpoint::{commit_latest, read_latest, save_tensors, write_atomic, TensorFile};
use crate::error::{Error, Result};
use crate::relabel::{ReturnRangeParams, RewardNormalization};

/// How the actor's learning rate evolves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ActorSchedule {
    /// Cosine decay from `actor_lr` to 0 over `steps` (the IQL paper's choice).
    #[default]
    Cosine,
    /// Constant `actor_lr`.
    Constant,
}

/// IQL's hyper-parameters; `Default` is the paper's Meta-World setting (Table 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IqlConfig {
    /// Expectile τ of the value loss.
    pub expectile: f32,
    /// Inverse temperature α of the advantage weights.
    pub temperature: f32,
    /// Discount γ.
    pub discount: f32,
    /// Polyak rate of the target critics.
    pub target_update: f32,
    /// Critic learning rate.
    pub critic_lr: f32,
    /// Value learning rate.
    pub value_lr: f32,
    /// Actor learning rate (start of the schedule).
    pub actor_lr: f32,
    /// Actor learning-rate schedule.
    pub actor_schedule: ActorSchedule,
    /// Transitions per minibatch, per agent.
    pub batch_size: usize,
    /// Hidden widths of every network (ReLU).
    pub hidden: Vec<usize>,
    /// Clip of the advantage weights exp(α·A).
    pub max_weight: f32,
    /// Lower clamp of the policy's log standard deviation.
    pub log_std_min: f32,
    /// Upper clamp of the policy's log standard deviation.
    pub log_std_max: f32,
    /// Length of the run the schedule is defined over.
    pub steps: u64,
    /// Reward normalisation applied to every reward column before training.
    pub reward_normalization: RewardNormalization,
    /// Parameters of [`RewardNormalization::ReturnRange`].
    pub return_range: ReturnRangeParams,
    /// Standardise observations with the dataset's mean and standard deviation.
    pub normalize_observations: bool,
    /// Seed from which every agent's seed is derived (unless given explicitly).
    pub seed: u64,
}

impl Default for IqlConfig {
    fn default() -> Self {
        Self {
            expectile: 0.7,
            temperature: 3.0,
            discount: 0.99,
            target_update: 5e-3,
            critic_lr: 3e-4,
            value_lr: 3e-4,
            actor_lr: 3e-4,
            actor_schedule: ActorSchedule::Cosine,
            batch_size: 256,
            hidden: vec![256, 256],
            max_weight: 100.0,
            log_std_min: -10.0,
            log_std_max: 2.0,
            steps: 1_000_000,
            reward_normalization: RewardNormalization::ReturnRange,
            return_range: ReturnRangeParams::default(),
            normalize_observations: false,
            seed: 0,
        }
    }
}

impl IqlConfig {
    /// The paper's Meta-World setting (τ 0.7, α 3, rewards scaled to a 500-step range).
    pub fn metaworld() -> Self {
        Self::default()
    }

    /// The PT code's AntMaze setting (τ 0.9, α 10, 1000-step range, shifted by −1).
    pub fn antmaze() -> Self {
        Self {
            expectile: 0.9,
            temperature: 10.0,
            return_range: ReturnRangeParams {
                scale: 1000.0,
                shift: -1.0,
            },
            ..Self::default()
        }
    }

    /// The native point maze: the AntMaze setting (τ 0.9, α 10) with rewards min–max
    /// scaled to `[0, 1]` (the true sparse reward is already 0/1; learned rewards are
    /// brought to the same range). Measured on the u-maze and medium maze without goal
    /// termination: 100 with the 0/1 reward, 0 with it shifted to `r − 1`, 0 for behaviour
    /// cloning of the same data.
    pub fn maze() -> Self {
        Self {
            reward_normalization: RewardNormalization::MinMax,
            ..Self::antmaze()
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let fail = |field: &'static str, problem: String| {
            Err(Error::Config {
                config: "iql",
                field,
                problem,
            })
        };
        if !(self.expectile > 0.0 && self.expectile < 1.0) {
            return fail(
                "expectile",
                format!("must lie in (0, 1), found {}", self.expectile),
            );
        }
        if !(self.discount >= 0.0 && self.discount <= 1.0) {
            return fail(
                "discount",
                format!("must lie in [0, 1], found {}", self.discount),
            );
        }
        if !(self.target_update > 0.0 && self.target_update <= 1.0) {
            return fail(
                "target_update",
                format!("must lie in (0, 1], found {}", self.target_update),
            );
        }
        for (field, v) in [
            ("temperature", self.temperature),
            ("critic_lr", self.critic_lr),
            ("value_lr", self.value_lr),
            ("actor_lr", self.actor_lr),
            ("max_weight", self.max_weight),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return fail(field, format!("must be positive and finite, found {v}"));
            }
        }
        if self.batch_size == 0 {
            return fail("batch_size", "must be at least 1, found 0".into());
        }
        if self.hidden.contains(&0) {
            return fail(
                "hidden",
                format!("widths must be positive, found {:?}", self.hidden),
            );
        }
        if self.log_std_min >= self.log_std_max {
            return fail(
                "log_std_min",
                format!(
                    "must be below log_std_max ({} >= {})",
                    self.log_std_min, self.log_std_max
                ),
            );
        }
        if self.steps == 0 {
            return fail("steps", "must be at least 1, found 0".into());
        }
        Ok(())
    }
}

/// Where the rewards of the training data come from.
#[derive(Debug, Clone, Copy)]
pub enum RewardSource<'a> {
    /// The dataset's own reward column (True Reward).
    Dataset,
    /// One learned reward per transition, shared by all agents.
    Shared(&'a [f32]),
    /// One reward column per agent (e.g. one per ensemble member).
    PerAgent(&'a [Vec<f32>]),
}

/// Per-dimension observation standardisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Means.
    pub mean: Vec<f32>,
    /// Standard deviations (at least 1e-3).
    pub std: Vec<f32>,
}

impl ObsNorm {
    fn fit(obs: &[f32], dim: usize) -> Self {
        let n = (obs.len() / dim).max(1) as f64;
        let mut mean = vec![0.0f64; dim];
        for row in obs.chunks_exact(dim) {
            for (m, &x) in mean.iter_mut().zip(row) {
                *m += f64::from(x);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0.0f64; dim];
        for row in obs.chunks_exact(dim) {
            for ((v, &x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (f64::from(x) - m).powi(2);
            }
        }
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var
                .iter()
                .map(|&v| ((v / n).sqrt() as f32).max(1e-3))
                .collect(),
        }
    }

    /// Standardises `obs` (rows of the fitted width) in place.
    pub fn apply(&self, obs: &mut [f32]) {
        let dim = self.mean.len();
        for row in obs.chunks_exact_mut(dim) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        }
    }
}

/// Transitions ready for IQL: normalised rewards (one column per agent or shared), masks,
/// optionally standardised observations.
#[derive(Debug, Clone)]
pub struct IqlData {
    obs_dim: usize,
    act_dim: usize,
    observations: Vec<f32>,
    actions: Vec<f32>,
    next_observations: Vec<f32>,
    rewards: Vec<Vec<f32>>,
    not_done: Vec<f32>,
    obs_norm: Option<ObsNorm>,
    fingerprint: String,
}

impl IqlData {
    /// Builds the training data of `dataset` with rewards from `rewards`, normalised and
    /// standardised as `config` says.
    pub fn new(
        dataset: &OfflineDataset,
        rewards: RewardSource<'_>,
        config: &IqlConfig,
    ) -> Result<Self> {
        config.validate()?;
        if dataset.is_empty() {
            return Err(Error::Training(format!(
                "dataset `{}` has no transitions",
                dataset.metadata().source
            )));
        }
        let cols = dataset.columns();
        let raw: Vec<&[f32]> = match rewards {
            RewardSource::Dataset => vec![cols.rewards.as_deref().ok_or_else(|| {
                Error::Training(format!(
                    "dataset `{}` has no reward column; pass learned rewards instead",
                    dataset.metadata().source
                ))
            })?],
            RewardSource::Shared(r) => vec![r],
            RewardSource::PerAgent(cols) => {
                if cols.is_empty() {
                    return Err(Error::Training("PerAgent rewards: no columns given".into()));
                }
                cols.iter().map(Vec::as_slice).collect()
            }
        };
        let rewards = raw
            .iter()
            .map(|r| {
                config
                    .reward_normalization
                    .apply(dataset, r, config.return_range)
            })
            .collect::<Result<Vec<_>>>()?;
        let mut observations = cols.observations.clone();
        let mut next_observations = cols.next_observations.clone();
        let obs_norm = config.normalize_observations.then(|| {
            let norm = ObsNorm::fit(&observations, cols.obs_dim);
            norm.apply(&mut observations);
            norm.apply(&mut next_observations);
            norm
        });
        let mut fnv = datasets::Fnv1a::new();
        fnv.bytes(dataset.hash().as_bytes());
        for r in &rewards {
            for x in r {
                fnv.bytes(&x.to_le_bytes());
            }
        }
        let h = fnv.value();
        Ok(Self {
            obs_dim: cols.obs_dim,
            act_dim: cols.act_dim,
            observations,
            actions: cols.actions.clone(),
            next_observations,
            rewards,
            not_done: cols
                .terminals
                .iter()
                .map(|&t| if t { 0.0 } else { 1.0 })
                .collect(),
            obs_norm,
            fingerprint: format!("fnv1a64:{h:016x}"),
        })
    }

    /// Transitions.
    pub fn len(&self) -> usize {
        self.not_done.len()
    }

    /// Whether there are none (never, once built).
    pub fn is_empty(&self) -> bool {
        self.not_done.is_empty()
    }

    /// Reward columns (1 shared, or one per agent).
    pub fn reward_columns(&self) -> usize {
        self.rewards.len()
    }

    /// The normalised rewards of column `c`.
    pub fn rewards(&self, c: usize) -> &[f32] {
        &self.rewards[c]
    }

    /// A hash of the dataset and the normalised rewards (checked when resuming).
    pub fn fingerprint(&self) -> &str {
        &self.fingerprint
    }
}

/// Losses of one step, one entry per agent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IqlLosses {
    /// Expectile value loss.
    pub value: Vec<f32>,
    /// Critic loss (sum over the twin critics).
    pub critic: Vec<f32>,
    /// Advantage-weighted actor loss.
    pub actor: Vec<f32>,
    /// Mean advantage weight (≈ 1 means the actor is plain behaviour cloning).
    pub mean_weight: Vec<f32>,
}

impl fmt::Display for IqlLosses {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
        write!(
            f,
            "value {:.4} critic {:.4} actor {:.4} weight {:.3}",
            mean(&self.value),
            mean(&self.critic),
            mean(&self.actor),
            mean(&self.mean_weight)
        )
    }
}

/// The expectile loss `|τ − 1(u < 0)|·u²` of one residual and its derivative in `u`.
pub fn expectile_loss(u: f32, tau: f32) -> (f32, f32) {
    let w = if u < 0.0 { 1.0 - tau } else { tau };
    (w * u * u, 2.0 * w * u)
}

/// The AWR weight `min(exp(α·advantage), max_weight)`.
pub fn advantage_weight(advantage: f32, temperature: f32, max_weight: f32) -> f32 {
    (temperature * advantage).exp().min(max_weight)
}

const HALF_LN_2PI: f32 = 0.918_938_5;

/// The seed of agent `k` of a run seeded `seed` (SplitMix64 derivation).
pub fn agent_seed(seed: u64, k: usize) -> u64 {
    let mut r = SplitMix64::new(seed ^ (k as u64).wrapping_mul(0xd605_bbb5_8c8a_bbd9));
    r.next_u64()
}

/// Reusable per-step buffers of one agent.
#[derive(Debug, Clone)]
struct Buffers {
    obs: Vec<f32>,
    obs_act: Vec<f32>,
    next_obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    not_done: Vec<f32>,
    target_q: Vec<f32>,
    next_v: Vec<f32>,
    weights: Vec<f32>,
    ws_q: MlpWorkspace,
    ws_q_target: MlpWorkspace,
    ws_v: MlpWorkspace,
    ws_v_next: MlpWorkspace,
    ws_actor: MlpWorkspace,
    d_q: Vec<f32>,
    d_v: Vec<f32>,
    d_actor: Vec<f32>,
    d_log_std: Vec<f32>,
    g_q: Vec<f32>,
    g_v: Vec<f32>,
    g_actor: Vec<f32>,
}

/// One agent: twin critics (a 2-member stack sharing its input), their targets, value,
/// actor, optimisers, its own minibatch stream and buffers.
#[derive(Debug, Clone)]
struct Agent {
    q: StackedMlp,
    q_target: StackedMlp,
    v: StackedMlp,
    actor: StackedMlp,
    log_std: Vec<f32>,
    opt_q: Adam,
    opt_v: Adam,
    opt_actor: Adam,
    opt_log_std: Adam,
    rng: SplitMix64,
    buf: Buffers,
}

/// Losses of one agent's step.
#[derive(Debug, Clone, Copy, Default)]
struct AgentLosses {
    value: f32,
    critic: f32,
    actor: f32,
    mean_weight: f32,
}

impl Agent {
    fn new(config: &IqlConfig, od: usize, ad: usize, seed: u64) -> Self {
        let mut init = SplitMix64::new(seed);
        let q = StackedMlp::new(MlpShape::new(od + ad, &config.hidden, 1), 2, 2, &mut init);
        let v = StackedMlp::new(MlpShape::new(od, &config.hidden, 1), 1, 1, &mut init);
        let actor = StackedMlp::new(MlpShape::new(od, &config.hidden, ad), 1, 1, &mut init);
        let b = config.batch_size;
        let adam = AdamConfig::default();
        let buf = Buffers {
            obs: vec![0.0; b * od],
            obs_act: vec![0.0; b * (od + ad)],
            next_obs: vec![0.0; b * od],
            act: vec![0.0; b * ad],
            rew: vec![0.0; b],
            not_done: vec![0.0; b],
            target_q: vec![0.0; b],
            next_v: vec![0.0; b],
            weights: vec![0.0; b],
            ws_q: MlpWorkspace::new(&q, b),
            ws_q_target: MlpWorkspace::new(&q, b),
            ws_v: MlpWorkspace::new(&v, b),
            ws_v_next: MlpWorkspace::new(&v, b),
            ws_actor: MlpWorkspace::new(&actor, b),
            d_q: vec![0.0; 2 * b],
            d_v: vec![0.0; b],
            d_actor: vec![0.0; b * ad],
            d_log_std: vec![0.0; ad],
            g_q: vec![0.0; q.params().len()],
            g_v: vec![0.0; v.params().len()],
            g_actor: vec![0.0; actor.params().len()],
        };
        Self {
            opt_q: Adam::new(adam, q.params().len()),
            opt_v: Adam::new(adam, v.params().len()),
            opt_actor: Adam::new(adam, actor.params().len()),
            opt_log_std: Adam::new(adam, ad),
            q_target: q.clone(),
            q,
            v,
            actor,
            log_std: vec![0.0; ad],
            rng: SplitMix64::new(seed ^ 0x5bd1_e995_0000_0001),
            buf,
        }
    }

    /// Samples this agent's minibatch into its buffers with an index gather.
    fn gather(&mut self, data: &IqlData, rewards: &[f32], b: usize) {
        let (od, ad, n) = (data.obs_dim, data.act_dim, data.len());
        let buf = &mut self.buf;
        for r in 0..b {
            let i = self.rng.index(n);
            let o = &data.observations[i * od..(i + 1) * od];
            let a = &data.actions[i * ad..(i + 1) * ad];
            buf.obs[r * od..(r + 1) * od].copy_from_slice(o);
            buf.next_obs[r * od..(r + 1) * od]
                .copy_from_slice(&data.next_observations[i * od..(i + 1) * od]);
            let sa = &mut buf.obs_act[r * (od + ad)..(r + 1) * (od + ad)];
            sa[..od].copy_from_slice(o);
            sa[od..].copy_from_slice(a);
            buf.act[r * ad..(r + 1) * ad].copy_from_slice(a);
            buf.rew[r] = rewards[i];
            buf.not_done[r] = data.not_done[i];
        }
    }

    /// One IQL step of this agent (see the module docs for the three losses).
    fn step(
        &mut self,
        data: &IqlData,
        rewards: &[f32],
        cfg: &IqlConfig,
        actor_lr: f32,
    ) -> AgentLosses {
        let (ad, b) = (data.act_dim, cfg.batch_size);
        self.gather(data, rewards, b);
        let inv_b = 1.0 / b as f32;
        let buf = &mut self.buf;
        let mut out = AgentLosses::default();

        // Targets from the networks as they are before this step.
        self.q_target.forward(&buf.obs_act, &mut buf.ws_q_target);
        let tq = buf.ws_q_target.output(&self.q_target);
        for (r, t) in buf.target_q.iter_mut().enumerate() {
            *t = tq[r].min(tq[b + r]);
        }
        self.v.forward(&buf.next_obs, &mut buf.ws_v_next);
        buf.next_v.copy_from_slice(buf.ws_v_next.output(&self.v));
        self.v.forward(&buf.obs, &mut buf.ws_v);

        // Value (expectile) loss and the advantage weights.
        {
            let v = buf.ws_v.output(&self.v);
            for r in 0..b {
                let u = buf.target_q[r] - v[r];
                let (l, dl) = expectile_loss(u, cfg.expectile);
                out.value += l * inv_b;
                buf.d_v[r] = -dl * inv_b;
                let w = advantage_weight(u, cfg.temperature, cfg.max_weight);
                buf.weights[r] = w;
                out.mean_weight += w * inv_b;
            }
        }
        self.v
            .backward(&buf.obs, &mut buf.ws_v, &buf.d_v, &mut buf.g_v);

        // Actor: advantage-weighted log-likelihood of the dataset actions.
        self.actor.forward(&buf.obs, &mut buf.ws_actor);
        {
            let pre = buf.ws_actor.output(&self.actor);
            buf.d_log_std.fill(0.0);
            let ls = &self.log_std;
            for r in 0..b {
                let w = buf.weights[r] * inv_b;
                let mut logp = 0.0;
                for j in 0..ad {
                    let l = ls[j].clamp(cfg.log_std_min, cfg.log_std_max);
                    let inv_var = (-2.0 * l).exp();
                    let mean = pre[r * ad + j].tanh();
                    let diff = buf.act[r * ad + j] - mean;
                    logp += -0.5 * diff * diff * inv_var - l - HALF_LN_2PI;
                    buf.d_actor[r * ad + j] = -w * diff * inv_var * (1.0 - mean * mean);
                    if ls[j] > cfg.log_std_min && ls[j] < cfg.log_std_max {
                        buf.d_log_std[j] += -w * (diff * diff * inv_var - 1.0);
                    }
                }
                out.actor -= w * logp;
            }
        }
        self.actor
            .backward(&buf.obs, &mut buf.ws_actor, &buf.d_actor, &mut buf.g_actor);

        // Critic: regression of both critics onto r + γ·(1 − d)·V(s′).
        self.q.forward(&buf.obs_act, &mut buf.ws_q);
        {
            let q = buf.ws_q.output(&self.q);
            for r in 0..b {
                let y = buf.rew[r] + cfg.discount * buf.not_done[r] * buf.next_v[r];
                for c in 0..2 {
                    let diff = q[c * b + r] - y;
                    out.critic += diff * diff * inv_b;
                    buf.d_q[c * b + r] = 2.0 * diff * inv_b;
                }
            }
        }
        self.q
            .backward(&buf.obs_act, &mut buf.ws_q, &buf.d_q, &mut buf.g_q);

        self.opt_v.step(self.v.params_mut(), &buf.g_v, cfg.value_lr);
        self.opt_actor
            .step(self.actor.params_mut(), &buf.g_actor, actor_lr);
        self.opt_log_std
            .step(&mut self.log_std, &buf.d_log_std, actor_lr);
        self.opt_q
            .step(self.q.params_mut(), &buf.g_q, cfg.critic_lr);
        self.q_target.polyak_from(&self.q, cfg.target_update);
        out
    }
}

/// `K` independent IQL agents trained together.
///
/// Each agent owns its networks, optimiser state, minibatch stream and buffers, so a run of
/// `K` agents equals `K` separate runs with the same seeds. On the CPU the agents step one
/// after another on one thread (measured here: interleaving the members of a stacked batch
/// layer by layer was 13% *slower*, as each agent's activations fall out of L2 before its
/// backward pass), or spread over a pool of threads with [`Iql::set_threads`], which is
/// where a batched run beats `K` sequential runs.
#[derive(Debug)]
pub struct Iql {
    config: IqlConfig,
    data: IqlData,
    agent_seeds: Vec<u64>,
    agents: Vec<Agent>,
    step: u64,
    threads: usize,
}

impl Iql {
    /// `agents` agents with seeds derived from `config.seed`.
    pub fn new(config: IqlConfig, data: IqlData, agents: usize) -> Result<Self> {
        let seeds = (0..agents).map(|k| agent_seed(config.seed, k)).collect();
        Self::with_seeds(config, data, seeds)
    }

    /// One agent per seed in `agent_seeds`: agent `k`'s initial weights and minibatch
    /// stream depend on its seed alone, so a batched run equals separate runs with the
    /// same seeds. With per-agent rewards, agent `k` trains on column `k`.
    pub fn with_seeds(config: IqlConfig, data: IqlData, agent_seeds: Vec<u64>) -> Result<Self> {
        config.validate()?;
        let k = agent_seeds.len();
        if k == 0 {
            return Err(Error::Config {
                config: "iql",
                field: "agents",
                problem: "at least one agent is needed, found 0".into(),
            });
        }
        if data.rewards.len() != 1 && data.rewards.len() != k {
            return Err(Error::Training(format!(
                "{} reward columns for {k} agents: give one shared column or one per agent",
                data.rewards.len()
            )));
        }
        let agents = agent_seeds
            .iter()
            .map(|&s| Agent::new(&config, data.obs_dim, data.act_dim, s))
            .collect();
        Ok(Self {
            config,
            data,
            agent_seeds,
            agents,
            step: 0,
            threads: 1,
        })
    }

    /// Steps the agents on `threads` threads (1, the default: on the calling thread).
    /// Results are identical for any thread count.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    #[cfg(test)]
    pub(crate) fn data_for_tests(&self) -> IqlData {
        self.data.clone()
    }

    /// Every trained parameter of agent `k` by network (the target critics excluded: they
    /// follow by Polyak averaging, not by gradient).
    #[cfg(test)]
    pub(crate) fn trained_parameters_for_tests(&self, k: usize) -> Vec<(&'static str, Vec<f32>)> {
        let a = &self.agents[k];
        vec![
            ("twin critics", a.q.params().to_vec()),
            ("value", a.v.params().to_vec()),
            ("actor", a.actor.params().to_vec()),
            ("log_std", a.log_std.clone()),
        ]
    }

    /// The configuration.
    pub fn config(&self) -> &IqlConfig {
        &self.config
    }

    /// The agents' seeds.
    pub fn agent_seeds(&self) -> &[u64] {
        &self.agent_seeds
    }

    /// Value estimates `V(s)` of agent `k` on raw observations (`rows × obs_dim`).
    pub fn values(&self, k: usize, observations: &[f32], rows: usize) -> Vec<f32> {
        let mut x = observations.to_vec();
        if let Some(n) = &self.data.obs_norm {
            n.apply(&mut x);
        }
        self.agents[k].v.forward_member(0, &x, rows)
    }

    /// `n` steps of every agent, with agents spread over the threads and no
    /// synchronisation between steps: a thread takes any agent that is free, runs a chunk
    /// of its steps and moves on, so `K` agents keep both cores busy even when `K` is odd.
    fn run_steps(&mut self, n: u64) -> Result<Vec<AgentLosses>> {
        const CHUNK: u64 = 16;
        let (data, cfg, step0) = (&self.data, &self.config, self.step);
        let shared = data.rewards.len() == 1;
        let run = |k: usize, agent: &mut Agent, from: u64, to: u64| {
            let rewards = &data.rewards[if shared { 0 } else { k }];
            let mut last = AgentLosses::default();
            for t in from..to {
                last = agent.step(data, rewards, cfg, actor_lr(cfg, step0 + t));
            }
            last
        };
        let threads = self.threads.min(self.agents.len());
        let per_agent: Vec<AgentLosses> = if threads <= 1 {
            self.agents
                .iter_mut()
                .enumerate()
                .map(|(k, a)| run(k, a, 0, n))
                .collect()
        } else {
            let slots: Vec<std::sync::Mutex<(&mut Agent, u64, AgentLosses)>> = self
                .agents
                .iter_mut()
                .map(|a| std::sync::Mutex::new((a, 0, AgentLosses::default())))
                .collect();
            let remaining = std::sync::atomic::AtomicUsize::new(slots.len());
            std::thread::scope(|scope| {
                for _ in 0..threads {
                    scope.spawn(|| {
                        while remaining.load(std::sync::atomic::Ordering::Acquire) > 0 {
                            let mut worked = false;
                            for (k, slot) in slots.iter().enumerate() {
                                let Ok(mut guard) = slot.try_lock() else {
                                    continue;
                                };
                                let (agent, done, last) = &mut *guard;
                                if *done >= n {
                                    continue;
                                }
                                let to = (*done + CHUNK).min(n);
                                *last = run(k, agent, *done, to);
                                *done = to;
                                worked = true;
                                if to == n {
                                    remaining.fetch_sub(1, std::sync::atomic::Ordering::AcqRel);
                                }
                            }
                            if !worked {
                                std::thread::yield_now();
                            }
                        }
                    });
                }
            });
            slots
                .into_iter()
                .map(|m| m.into_inner().map_or_else(|p| p.into_inner().2, |g| g.2))
                .collect()
        };
        self.step += n;
        Ok(per_agent)
    }
}

/// Learning rate of the actor at step `step`.
fn actor_lr(cfg: &IqlConfig, step: u64) -> f32 {
    match cfg.actor_schedule {
        ActorSchedule::Constant => cfg.actor_lr,
        ActorSchedule::Cosine => {
            let t = (step as f64 / cfg.steps as f64).min(1.0);
            (f64::from(cfg.actor_lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())) as f32
        }
    }
}

impl OfflineAlgorithm for Iql {
    type Policy = IqlPolicy;
    type Metrics = IqlLosses;

    fn step(&mut self) -> Result<IqlLosses> {
        self.steps(1)
    }

    fn steps(&mut self, n: u64) -> Result<IqlLosses> {
        if n == 0 {
            return Err(Error::Training("IQL: asked for 0 steps".into()));
        }
        let per_agent = self.run_steps(n)?;
        let losses = IqlLosses {
            value: per_agent.iter().map(|l| l.value).collect(),
            critic: per_agent.iter().map(|l| l.critic).collect(),
            actor: per_agent.iter().map(|l| l.actor).collect(),
            mean_weight: per_agent.iter().map(|l| l.mean_weight).collect(),
        };
        if losses.critic.iter().any(|l| !l.is_finite()) {
            return Err(Error::Training(format!(
                "IQL diverged by step {}: critic loss {:?} (check the reward scale)",
                self.step, losses.critic
            )));
        }
        Ok(losses)
    }

    fn steps_done(&self) -> u64 {
        self.step
    }

    fn agents(&self) -> usize {
        self.agents.len()
    }

    fn policy(&self, agent: usize) -> IqlPolicy {
        let a = &self.agents[agent];
        IqlPolicy {
            actor: a.actor.clone(),
            log_std: a
                .log_std
                .iter()
                .map(|l| l.clamp(self.config.log_std_min, self.config.log_std_max))
                .collect(),
            obs_norm: self.data.obs_norm.clone(),
            obs_dim: self.data.obs_dim,
        }
    }

    fn save_checkpoint(&self, dir: &Path) -> Result<PathBuf> {
        std::fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let previous = read_latest(dir)?;
        let name = format!("ckpt-{:010}", self.step);
        let mut tensors: Vec<(String, &[f32])> = Vec::new();
        for (k, a) in self.agents.iter().enumerate() {
            for (n, t) in [
                ("q", a.q.params()),
                ("q_target", a.q_target.params()),
                ("v", a.v.params()),
                ("actor", a.actor.params()),
                ("log_std", a.log_std.as_slice()),
            ] {
                tensors.push((format!("agent{k}.{n}"), t));
            }
            for (n, o) in [
                ("q", &a.opt_q),
                ("v", &a.opt_v),
                ("actor", &a.opt_actor),
                ("log_std", &a.opt_log_std),
            ] {
                tensors.push((format!("agent{k}.adam.{n}.m"), &o.state().m));
                tensors.push((format!("agent{k}.adam.{n}.v"), &o.state().v));
            }
        }
        let named: Vec<(&str, &[f32])> = tensors.iter().map(|(n, t)| (n.as_str(), *t)).collect();
        save_tensors(&dir.join(format!("{name}.safetensors")), &named)?;
        let meta = CheckpointMeta {
            format: CHECKPOINT_FORMAT.into(),
            version: 1,
            step: self.step,
            config: self.config.clone(),
            agent_seeds: self.agent_seeds.clone(),
            rng_states: self.agents.iter().map(|a| a.rng.state()).collect(),
            adam_steps: self.agents.iter().map(|a| a.opt_q.state().t).collect(),
            data_fingerprint: self.data.fingerprint.clone(),
            obs_dim: self.data.obs_dim,
            act_dim: self.data.act_dim,
        };
        let json = serde_json::to_vec_pretty(&meta).map_err(|e| Error::Checkpoint {
            path: dir.to_path_buf(),
            problem: e.to_string(),
        })?;
        write_atomic(&dir.join(format!("{name}.json")), &json)?;
        commit_latest(dir, &name, previous.as_deref())?;
        Ok(dir.join(name))
    }
}

const CHECKPOINT_FORMAT: &str = "pbrl-iql-checkpoint";

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointMeta {
    format: String,
    version: u32,
    step: u64,
    config: IqlConfig,
    agent_seeds: Vec<u64>,
    rng_states: Vec<u64>,
    /// Optimiser step count of each agent (its four optimisers step together).
    adam_steps: Vec<u64>,
    data_fingerprint: String,
    obs_dim: usize,
    act_dim: usize,
}

impl Iql {
    /// Resumes the latest checkpoint in `dir` on `data` (which must be the data it was
    /// trained on: the dataset and normalised rewards are checked by fingerprint). The
    /// resumed run continues bit-identically.
    pub fn resume(dir: &Path, data: IqlData) -> Result<Self> {
        let name = read_latest(dir)?.ok_or_else(|| Error::Checkpoint {
            path: dir.to_path_buf(),
            problem: "no `latest` file: not a checkpoint directory".into(),
        })?;
        let json_path = dir.join(format!("{name}.json"));
        let text = std::fs::read_to_string(&json_path).map_err(|source| Error::Io {
            path: json_path.clone(),
            source,
        })?;
        let fail = |problem: String| Error::Checkpoint {
            path: json_path.clone(),
            problem,
        };
        let meta: CheckpointMeta =
            serde_json::from_str(&text).map_err(|e| fail(format!("not an IQL checkpoint: {e}")))?;
        if meta.format != CHECKPOINT_FORMAT || meta.version != 1 {
            return Err(fail(format!(
                "expected format `{CHECKPOINT_FORMAT}` version 1, found `{}` version {}",
                meta.format, meta.version
            )));
        }
        if meta.data_fingerprint != data.fingerprint {
            return Err(fail(format!(
                "trained on data {} but resumed on {}: same dataset and rewards are needed",
                meta.data_fingerprint, data.fingerprint
            )));
        }
        let k = meta.agent_seeds.len();
        if meta.rng_states.len() != k || meta.adam_steps.len() != k {
            return Err(fail(format!(
                "{} RNG states and {} optimiser step counts for {k} agents",
                meta.rng_states.len(),
                meta.adam_steps.len()
            )));
        }
        let mut iql = Self::with_seeds(meta.config, data, meta.agent_seeds)?;
        let file = TensorFile::load(&dir.join(format!("{name}.safetensors")))?;
        let adam = AdamConfig::default();
        for (k, a) in iql.agents.iter_mut().enumerate() {
            let net = |net: &StackedMlp, n: &str| -> Result<StackedMlp> {
                let p = file.get(&format!("agent{k}.{n}"), net.params().len())?;
                StackedMlp::from_params(net.shape().clone(), net.members(), net.input_group(), p)
                    .map_err(|e| fail(e.to_string()))
            };
            a.q = net(&a.q, "q")?;
            a.q_target = net(&a.q_target, "q_target")?;
            a.v = net(&a.v, "v")?;
            a.actor = net(&a.actor, "actor")?;
            a.log_std = file.get(&format!("agent{k}.log_std"), a.log_std.len())?;
            let t = meta.adam_steps[k];
            let opt = |n: &str, len: usize| -> Result<Adam> {
                Ok(Adam::from_state(
                    adam,
                    AdamState {
                        t,
                        m: file.get(&format!("agent{k}.adam.{n}.m"), len)?,
                        v: file.get(&format!("agent{k}.adam.{n}.v"), len)?,
                    },
                ))
            };
            a.opt_q = opt("q", a.q.params().len())?;
            a.opt_v = opt("v", a.v.params().len())?;
            a.opt_actor = opt("actor", a.actor.params().len())?;
            a.opt_log_std = opt("log_std", a.log_std.len())?;
            a.rng = SplitMix64::new(meta.rng_states[k]);
        }
        iql.step = meta.step;
        Ok(iql)
    }
}

/// A learned IQL policy: `N(tanh(μ(s)), σ)`; the deterministic action is `tanh(μ(s))`.
#[derive(Debug, Clone)]
pub struct IqlPolicy {
    actor: StackedMlp,
    log_std: Vec<f32>,
    obs_norm: Option<ObsNorm>,
    obs_dim: usize,
}

impl IqlPolicy {
    /// Deterministic actions for `rows` observations at once (`rows × obs_dim`).
    pub fn act_batch(&self, observations: &[f32], rows: usize) -> Result<Vec<f32>> {
        if observations.len() != rows * self.obs_dim {
            return Err(envs::Error::Shape {
                what: "policy observations",
                expected: rows * self.obs_dim,
                shape: format!("[{rows}, {}]", self.obs_dim),
                found: observations.len(),
            }
            .into());
        }
        let mut x = observations.to_vec();
        if let Some(n) = &self.obs_norm {
            n.apply(&mut x);
        }
        let mut out = self.actor.forward_member(0, &x, rows);
        out.iter_mut().for_each(|a| *a = a.tanh());
        Ok(out)
    }
}

impl Policy for IqlPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.log_std.len()
    }

    fn act(&self, observation: &[f32]) -> envs::Result<Vec<f32>> {
        envs::policy::check_observation(self, observation)?;
        let mut x = observation.to_vec();
        if let Some(n) = &self.obs_norm {
            n.apply(&mut x);
        }
        let mut out = self.actor.forward_member(0, &x, 1);
        out.iter_mut().for_each(|a| *a = a.tanh());
        Ok(out)
    }

    fn sample(&self, observation: &[f32], rng: &mut dyn RngCore) -> envs::Result<Vec<f32>> {
        let mut a = self.act(observation)?;
        for (x, l) in a.iter_mut().zip(&self.log_std) {
            let eps: f32 = StandardNormal.sample(rng);
            *x = (*x + l.exp() * eps).clamp(-1.0, 1.0);
        }
        Ok(a)
    }
}
