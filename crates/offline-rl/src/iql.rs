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

fn fnv(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h ^= u64::from(b);
        *h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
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
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        fnv(&mut h, dataset.hash().as_bytes());
        for r in &rewards {
            for x in r {
                fnv(&mut h, &x.to_le_bytes());
            }
        }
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

/// Reusable per-step buffers.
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

/// `K` IQL agents trained together on stacked weights.
#[derive(Debug, Clone)]
pub struct Iql {
    config: IqlConfig,
    data: IqlData,
    agent_seeds: Vec<u64>,
    /// Twin critics: members `2k`, `2k + 1` belong to agent `k` and share its input.
    q: StackedMlp,
    q_target: StackedMlp,
    v: StackedMlp,
    actor: StackedMlp,
    log_std: Vec<f32>,
    opt_q: Adam,
    opt_v: Adam,
    opt_actor: Adam,
    opt_log_std: Adam,
    rngs: Vec<SplitMix64>,
    step: u64,
    threads: usize,
    buf: Buffers,
}

/// The seed of agent `k` of a run seeded `seed` (SplitMix64 derivation).
pub fn agent_seed(seed: u64, k: usize) -> u64 {
    let mut r = SplitMix64::new(seed ^ (k as u64).wrapping_mul(0xd605_bbb5_8c8a_bbd9));
    r.next_u64()
}

fn stack(nets: Vec<StackedMlp>, group: usize) -> StackedMlp {
    let shape = nets[0].shape().clone();
    let members = nets.iter().map(StackedMlp::members).sum();
    let params = nets
        .iter()
        .flat_map(|n| n.params().iter().copied())
        .collect();
    StackedMlp::from_params(shape, members, group, params)
        .unwrap_or_else(|e| panic!("stacking networks of one shape: {e}"))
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
        let (od, ad) = (data.obs_dim, data.act_dim);
        let q_shape = MlpShape::new(od + ad, &config.hidden, 1);
        let v_shape = MlpShape::new(od, &config.hidden, 1);
        let a_shape = MlpShape::new(od, &config.hidden, ad);
        let (mut qs, mut vs, mut actors) = (Vec::new(), Vec::new(), Vec::new());
        for &s in &agent_seeds {
            let mut init = SplitMix64::new(s);
            qs.push(StackedMlp::new(q_shape.clone(), 2, 2, &mut init));
            vs.push(StackedMlp::new(v_shape.clone(), 1, 1, &mut init));
            actors.push(StackedMlp::new(a_shape.clone(), 1, 1, &mut init));
        }
        let q = stack(qs, 2);
        let v = stack(vs, 1);
        let actor = stack(actors, 1);
        let rngs = agent_seeds
            .iter()
            .map(|&s| SplitMix64::new(s ^ 0x5bd1_e995_0000_0001))
            .collect();
        let adam = AdamConfig::default();
        let buf = Buffers::new(&config, &q, &v, &actor, k, od, ad);
        Ok(Self {
            opt_q: Adam::new(adam, q.params().len()),
            opt_v: Adam::new(adam, v.params().len()),
            opt_actor: Adam::new(adam, actor.params().len()),
            opt_log_std: Adam::new(adam, k * ad),
            q_target: q.clone(),
            q,
            v,
            actor,
            log_std: vec![0.0; k * ad],
            rngs,
            step: 0,
            threads: 1,
            buf,
            config,
            data,
            agent_seeds,
        })
    }

    /// Spreads the agents' networks over `threads` threads (default 1). Results are the
    /// same for any thread count; one thread per learner is fastest for a single agent on
    /// this project's 2-core machines, two pay off for `K ≥ 2` batched agents.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// The configuration.
    pub fn config(&self) -> &IqlConfig {
        &self.config
    }

    #[cfg(test)]
    pub(crate) fn data_for_tests(&self) -> IqlData {
        self.data.clone()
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
        self.v.forward_member(k, &x, rows)
    }

    /// Learning rate of the actor at the current step.
    fn actor_lr(&self) -> f32 {
        match self.config.actor_schedule {
            ActorSchedule::Constant => self.config.actor_lr,
            ActorSchedule::Cosine => {
                let t = (self.step as f64 / self.config.steps as f64).min(1.0);
                (f64::from(self.config.actor_lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
                    as f32
            }
        }
    }

    fn gather(&mut self) {
        let (od, ad, b) = (self.data.obs_dim, self.data.act_dim, self.config.batch_size);
        let n = self.data.len();
        let shared = self.data.rewards.len() == 1;
        let buf = &mut self.buf;
        for (k, rng) in self.rngs.iter_mut().enumerate() {
            let rewards = &self.data.rewards[if shared { 0 } else { k }];
            for r in 0..b {
                let i = rng.index(n);
                let row = k * b + r;
                let o = &self.data.observations[i * od..(i + 1) * od];
                let a = &self.data.actions[i * ad..(i + 1) * ad];
                buf.obs[row * od..(row + 1) * od].copy_from_slice(o);
                buf.next_obs[row * od..(row + 1) * od]
                    .copy_from_slice(&self.data.next_observations[i * od..(i + 1) * od]);
                let sa = &mut buf.obs_act[row * (od + ad)..(row + 1) * (od + ad)];
                sa[..od].copy_from_slice(o);
                sa[od..].copy_from_slice(a);
                buf.act[row * ad..(row + 1) * ad].copy_from_slice(a);
                buf.rew[row] = rewards[i];
                buf.not_done[row] = self.data.not_done[i];
            }
        }
    }
}

impl Buffers {
    fn new(
        config: &IqlConfig,
        q: &StackedMlp,
        v: &StackedMlp,
        actor: &StackedMlp,
        k: usize,
        od: usize,
        ad: usize,
    ) -> Self {
        let b = config.batch_size;
        Self {
            obs: vec![0.0; k * b * od],
            obs_act: vec![0.0; k * b * (od + ad)],
            next_obs: vec![0.0; k * b * od],
            act: vec![0.0; k * b * ad],
            rew: vec![0.0; k * b],
            not_done: vec![0.0; k * b],
            target_q: vec![0.0; k * b],
            next_v: vec![0.0; k * b],
            weights: vec![0.0; k * b],
            ws_q: MlpWorkspace::new(q, b),
            ws_q_target: MlpWorkspace::new(q, b),
            ws_v: MlpWorkspace::new(v, b),
            ws_v_next: MlpWorkspace::new(v, b),
            ws_actor: MlpWorkspace::new(actor, b),
            d_q: vec![0.0; 2 * k * b],
            d_v: vec![0.0; k * b],
            d_actor: vec![0.0; k * b * ad],
            d_log_std: vec![0.0; k * ad],
            g_q: vec![0.0; q.params().len()],
            g_v: vec![0.0; v.params().len()],
            g_actor: vec![0.0; actor.params().len()],
        }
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

impl OfflineAlgorithm for Iql {
    type Policy = IqlPolicy;
    type Metrics = IqlLosses;

    fn step(&mut self) -> Result<IqlLosses> {
        self.gather();
        let cfg = &self.config;
        let (ad, b) = (self.data.act_dim, cfg.batch_size);
        let k = self.agent_seeds.len();
        let inv_b = 1.0 / b as f32;
        let buf = &mut self.buf;

        // Targets from the networks as they are before this step.
        self.q_target
            .forward_threads(&buf.obs_act, &mut buf.ws_q_target, self.threads);
        let tq = buf.ws_q_target.output(&self.q_target);
        for (i, t) in buf.target_q.iter_mut().enumerate() {
            let (agent, r) = (i / b, i % b);
            *t = tq[2 * agent * b + r].min(tq[(2 * agent + 1) * b + r]);
        }
        self.v
            .forward_threads(&buf.next_obs, &mut buf.ws_v_next, self.threads);
        buf.next_v.copy_from_slice(buf.ws_v_next.output(&self.v));
        self.v
            .forward_threads(&buf.obs, &mut buf.ws_v, self.threads);

        // Value (expectile) loss and the advantage weights.
        let mut losses = IqlLosses {
            value: vec![0.0; k],
            critic: vec![0.0; k],
            actor: vec![0.0; k],
            mean_weight: vec![0.0; k],
        };
        {
            let v = buf.ws_v.output(&self.v);
            for i in 0..k * b {
                let u = buf.target_q[i] - v[i];
                let (l, dl) = expectile_loss(u, cfg.expectile);
                losses.value[i / b] += l * inv_b;
                buf.d_v[i] = -dl * inv_b;
                let w = advantage_weight(u, cfg.temperature, cfg.max_weight);
                buf.weights[i] = w;
                losses.mean_weight[i / b] += w * inv_b;
            }
        }
        self.v
            .backward(&buf.obs, &mut buf.ws_v, &buf.d_v, &mut buf.g_v);

        // Actor: advantage-weighted log-likelihood of the dataset actions.
        self.actor
            .forward_threads(&buf.obs, &mut buf.ws_actor, self.threads);
        {
            let pre = buf.ws_actor.output(&self.actor);
            buf.d_log_std.fill(0.0);
            for agent in 0..k {
                let ls = &self.log_std[agent * ad..(agent + 1) * ad];
                for r in 0..b {
                    let row = agent * b + r;
                    let w = buf.weights[row] * inv_b;
                    let mut logp = 0.0;
                    for j in 0..ad {
                        let l = ls[j].clamp(cfg.log_std_min, cfg.log_std_max);
                        let inv_var = (-2.0 * l).exp();
                        let mean = pre[row * ad + j].tanh();
                        let diff = buf.act[row * ad + j] - mean;
                        logp += -0.5 * diff * diff * inv_var - l - HALF_LN_2PI;
                        buf.d_actor[row * ad + j] = -w * diff * inv_var * (1.0 - mean * mean);
                        if ls[j] > cfg.log_std_min && ls[j] < cfg.log_std_max {
                            buf.d_log_std[agent * ad + j] += -w * (diff * diff * inv_var - 1.0);
                        }
                    }
                    losses.actor[agent] -= w * logp;
                }
            }
        }
        self.actor
            .backward(&buf.obs, &mut buf.ws_actor, &buf.d_actor, &mut buf.g_actor);

        // Critic: regression of both critics onto r + γ·(1 − d)·V(s′).
        self.q
            .forward_threads(&buf.obs_act, &mut buf.ws_q, self.threads);
        {
            let q = buf.ws_q.output(&self.q);
            for agent in 0..k {
                for r in 0..b {
                    let row = agent * b + r;
                    let y = buf.rew[row] + cfg.discount * buf.not_done[row] * buf.next_v[row];
                    for c in 0..2 {
                        let m = (2 * agent + c) * b + r;
                        let diff = q[m] - y;
                        losses.critic[agent] += diff * diff * inv_b;
                        buf.d_q[m] = 2.0 * diff * inv_b;
                    }
                }
            }
        }
        self.q
            .backward(&buf.obs_act, &mut buf.ws_q, &buf.d_q, &mut buf.g_q);

        let actor_lr = self.actor_lr();
        let cfg = &self.config;
        self.opt_v
            .step(self.v.params_mut(), &self.buf.g_v, cfg.value_lr);
        self.opt_actor
            .step(self.actor.params_mut(), &self.buf.g_actor, actor_lr);
        self.opt_log_std
            .step(&mut self.log_std, &self.buf.d_log_std, actor_lr);
        self.opt_q
            .step(self.q.params_mut(), &self.buf.g_q, cfg.critic_lr);
        self.q_target.polyak_from(&self.q, cfg.target_update);
        self.step += 1;
        if losses.critic.iter().any(|l| !l.is_finite()) {
            return Err(Error::Training(format!(
                "IQL diverged at step {}: critic loss {:?} (check the reward scale)",
                self.step, losses.critic
            )));
        }
        Ok(losses)
    }

    fn steps_done(&self) -> u64 {
        self.step
    }

    fn agents(&self) -> usize {
        self.agent_seeds.len()
    }

    fn policy(&self, agent: usize) -> IqlPolicy {
        let ad = self.data.act_dim;
        IqlPolicy {
            actor: self.actor.extract_member(agent),
            log_std: self.log_std[agent * ad..(agent + 1) * ad]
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
        let opts = [
            ("q", &self.opt_q),
            ("v", &self.opt_v),
            ("actor", &self.opt_actor),
            ("log_std", &self.opt_log_std),
        ];
        let mut tensors: Vec<(String, &[f32])> = vec![
            ("q".into(), self.q.params()),
            ("q_target".into(), self.q_target.params()),
            ("v".into(), self.v.params()),
            ("actor".into(), self.actor.params()),
            ("log_std".into(), &self.log_std),
        ];
        for (n, o) in &opts {
            tensors.push((format!("adam.{n}.m"), &o.state().m));
            tensors.push((format!("adam.{n}.v"), &o.state().v));
        }
        let named: Vec<(&str, &[f32])> = tensors.iter().map(|(n, t)| (n.as_str(), *t)).collect();
        save_tensors(&dir.join(format!("{name}.safetensors")), &named)?;
        let meta = CheckpointMeta {
            format: CHECKPOINT_FORMAT.into(),
            version: 1,
            step: self.step,
            config: self.config.clone(),
            agent_seeds: self.agent_seeds.clone(),
            rng_states: self.rngs.iter().map(SplitMix64::state).collect(),
            adam_steps: opts.iter().map(|(_, o)| o.state().t).collect(),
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
        if meta.rng_states.len() != k || meta.adam_steps.len() != 4 {
            return Err(fail(format!(
                "{} RNG states and {} optimiser step counts for {k} agents",
                meta.rng_states.len(),
                meta.adam_steps.len()
            )));
        }
        let mut iql = Self::with_seeds(meta.config, data, meta.agent_seeds)?;
        let file = TensorFile::load(&dir.join(format!("{name}.safetensors")))?;
        let load_net = |net: &StackedMlp, name: &str| -> Result<StackedMlp> {
            let p = file.get(name, net.params().len())?;
            StackedMlp::from_params(net.shape().clone(), net.members(), net.input_group(), p)
                .map_err(|e| fail(e.to_string()))
        };
        iql.q = load_net(&iql.q, "q")?;
        iql.q_target = load_net(&iql.q_target, "q_target")?;
        iql.v = load_net(&iql.v, "v")?;
        iql.actor = load_net(&iql.actor, "actor")?;
        iql.log_std = file.get("log_std", iql.log_std.len())?;
        let adam = AdamConfig::default();
        let load_opt = |n: &str, len: usize, t: u64| -> Result<Adam> {
            Ok(Adam::from_state(
                adam,
                AdamState {
                    t,
                    m: file.get(&format!("adam.{n}.m"), len)?,
                    v: file.get(&format!("adam.{n}.v"), len)?,
                },
            ))
        };
        iql.opt_q = load_opt("q", iql.q.params().len(), meta.adam_steps[0])?;
        iql.opt_v = load_opt("v", iql.v.params().len(), meta.adam_steps[1])?;
        iql.opt_actor = load_opt("actor", iql.actor.params().len(), meta.adam_steps[2])?;
        iql.opt_log_std = load_opt("log_std", iql.log_std.len(), meta.adam_steps[3])?;
        iql.rngs = meta.rng_states.into_iter().map(SplitMix64::new).collect();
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
