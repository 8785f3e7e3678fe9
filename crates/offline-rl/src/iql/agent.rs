//! One IQL agent's networks, optimisers and update step (value, AWR actor, twin critics,
//! Polyak targets), and the per-sample losses.

use std::fmt;

use serde::Serialize;

use nn_kernels::{Adam, AdamConfig, MlpShape, MlpWorkspace, SplitMix64, StackedMlp};

use super::*;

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

/// The salt of the actor's noise stream.
const ACTOR_NOISE_SALT: u64 = 0x5bd1_e995_0000_0001;

pub(super) const HALF_LN_2PI: f32 = 0.918_938_5;

/// The seed of agent `agent` of a run seeded `seed` (SplitMix64 derivation).
pub fn agent_seed(seed: u64, agent: usize) -> u64 {
    datasets::seed::mix(datasets::seed::keyed(
        seed,
        agent as u64,
        datasets::seed::DERIVE_GAMMA,
    ))
}

/// Reusable per-step buffers of one agent.
#[derive(Debug, Clone)]
pub(super) struct Buffers {
    pub(super) obs: Vec<f32>,
    pub(super) obs_act: Vec<f32>,
    pub(super) next_obs: Vec<f32>,
    pub(super) act: Vec<f32>,
    pub(super) rew: Vec<f32>,
    pub(super) not_done: Vec<f32>,
    pub(super) target_q: Vec<f32>,
    pub(super) next_v: Vec<f32>,
    pub(super) weights: Vec<f32>,
    pub(super) ws_q: MlpWorkspace,
    pub(super) ws_q_target: MlpWorkspace,
    pub(super) ws_v: MlpWorkspace,
    pub(super) ws_v_next: MlpWorkspace,
    pub(super) ws_actor: MlpWorkspace,
    pub(super) d_q: Vec<f32>,
    pub(super) d_v: Vec<f32>,
    pub(super) d_actor: Vec<f32>,
    pub(super) d_log_std: Vec<f32>,
    pub(super) g_q: Vec<f32>,
    pub(super) g_v: Vec<f32>,
    pub(super) g_actor: Vec<f32>,
}

/// One agent: twin critics (a 2-member stack sharing its input), their targets, value,
/// actor, optimisers, its own minibatch stream and buffers.
#[derive(Debug, Clone)]
pub(super) struct Agent {
    pub(super) q: StackedMlp,
    pub(super) q_target: StackedMlp,
    pub(super) v: StackedMlp,
    pub(super) actor: StackedMlp,
    pub(super) log_std: Vec<f32>,
    pub(super) opt_q: Adam,
    pub(super) opt_v: Adam,
    pub(super) opt_actor: Adam,
    pub(super) opt_log_std: Adam,
    pub(super) rng: SplitMix64,
    pub(super) buf: Buffers,
}

/// Losses of one agent's step.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct AgentLosses {
    pub(super) value: f32,
    pub(super) critic: f32,
    pub(super) actor: f32,
    pub(super) mean_weight: f32,
}

impl Agent {
    pub(super) fn new(config: &IqlConfig, od: usize, ad: usize, seed: u64) -> Self {
        let mut init = SplitMix64::new(seed);
        let p = config.precision;
        let q = StackedMlp::new(MlpShape::new(od + ad, &config.hidden, 1), 2, 2, &mut init)
            .with_precision(p);
        let v = StackedMlp::new(MlpShape::new(od, &config.hidden, 1), 1, 1, &mut init)
            .with_precision(p);
        let actor = StackedMlp::new(MlpShape::new(od, &config.hidden, ad), 1, 1, &mut init)
            .with_precision(p);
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
            rng: SplitMix64::new(datasets::seed::keyed(seed, 1, ACTOR_NOISE_SALT)),
            buf,
        }
    }

    /// Samples this agent's minibatch into its buffers with an index gather.
    pub(super) fn gather(&mut self, data: &IqlData, rewards: &[f32], b: usize) {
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
    pub(super) fn step(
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
