//! IQL's step on candle's own ops, composed, on any candle device (a CUDA GPU; the CPU for
//! checking it against the fused kernels).
//!
//! The host [`Agent`] stays the one copy of an agent's state that everything else reads
//! (policies, values, checkpoints, resume): a [`DeviceAgent`] is built from it the first
//! time it steps, keeps the networks, targets, moments and data on the device between
//! calls, and writes them back into the host agent after every call of
//! [`Iql::steps`](crate::OfflineAlgorithm::steps). The minibatch indices come from the host
//! agent's own stream, so both paths train on the same transitions in the same order; the
//! losses are those of [`Agent::step`] (the module docs), differentiated by candle's
//! autograd instead of the hand-written backward passes.

use candle_core::{DType, Device, Tensor, Var};
use nn_kernels::{Adam, AdamConfig, AdamState, StackedMlp};

use super::*;

/// One network stack on the device: a weight `[in, out]` and a bias `[out]` per member and
/// layer, in the order [`StackedMlp`] lays its flat parameters out (member by member, layer
/// by layer, weight then bias), so the host vector is their concatenation.
struct DeviceNet {
    params: Vec<Var>,
    widths: Vec<usize>,
    members: usize,
}

/// Splits a flat vector in [`StackedMlp`]'s layout into per-layer tensors on `device`.
fn split_layers(flat: &[f32], widths: &[usize], device: &Device) -> Result<Vec<Tensor>> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < flat.len() {
        for p in widths.windows(2) {
            let (i, o) = (p[0], p[1]);
            out.push(Tensor::from_slice(&flat[at..at + i * o], (i, o), device)?);
            out.push(Tensor::from_slice(
                &flat[at + i * o..at + i * o + o],
                o,
                device,
            )?);
            at += i * o + o;
        }
    }
    Ok(out)
}

/// The host vector of per-layer tensors (their concatenation).
fn join_layers(tensors: &[Tensor]) -> Result<Vec<f32>> {
    let mut out = Vec::new();
    for t in tensors {
        out.extend(t.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(out)
}

impl DeviceNet {
    fn new(net: &StackedMlp, device: &Device) -> Result<Self> {
        let widths = net.shape().widths();
        let params = split_layers(net.params(), &widths, device)?
            .iter()
            .map(Var::from_tensor)
            .collect::<candle_core::Result<_>>()?;
        Ok(Self {
            params,
            widths,
            members: net.members(),
        })
    }

    fn tensors(&self) -> Vec<Tensor> {
        self.params.iter().map(|v| v.as_tensor().clone()).collect()
    }

    /// Each member's output `[rows, out]` for input `x` `[rows, in]`, with the layers `p`
    /// (this stack's variables, or detached copies of the same layout: the targets).
    fn forward(&self, p: &[Tensor], x: &Tensor) -> Result<Vec<Tensor>> {
        let layers = self.widths.len() - 1;
        (0..self.members)
            .map(|m| {
                let mut h = x.clone();
                for l in 0..layers {
                    let k = 2 * (m * layers + l);
                    h = h.matmul(&p[k])?.broadcast_add(&p[k + 1])?;
                    if l + 1 < layers {
                        h = h.relu()?;
                    }
                }
                Ok(h)
            })
            .collect()
    }
}

/// Adam's moments of a list of variables on the device: the update of `nn_kernels::Adam`,
/// its flat state split the way the variables split the parameters.
struct DeviceAdam {
    config: AdamConfig,
    t: u64,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl DeviceAdam {
    /// For a network's variables (`widths` their layers) or, with `widths` empty, one
    /// variable of the state's length.
    fn new(adam: &Adam, widths: &[usize], device: &Device) -> Result<Self> {
        let s = adam.state();
        let split = |x: &[f32]| -> Result<Vec<Tensor>> {
            if widths.is_empty() {
                Ok(vec![Tensor::from_slice(x, x.len(), device)?])
            } else {
                split_layers(x, widths, device)
            }
        };
        Ok(Self {
            config: AdamConfig::default(),
            t: s.t,
            m: split(&s.m)?,
            v: split(&s.v)?,
        })
    }

    /// `p -= lr/c₁ · m / (√(v/c₂) + ε)` after the moment updates, for every variable.
    fn step(&mut self, vars: &[Var], grads: &[Tensor], lr: f32) -> Result<()> {
        let AdamConfig { beta1, beta2, eps } = self.config;
        self.t += 1;
        let t = self.t as i32;
        let (c1, c2) = (1.0 - beta1.powi(t), 1.0 - beta2.powi(t));
        for (((var, g), m), v) in vars
            .iter()
            .zip(grads)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = ((&*m * f64::from(beta1))? + (g * f64::from(1.0 - beta1))?)?;
            *v = ((&*v * f64::from(beta2))? + (g.sqr()? * f64::from(1.0 - beta2))?)?;
            let denom = ((&*v * f64::from(1.0 / c2))?.sqrt()? + f64::from(eps))?;
            let update = ((&*m / denom)? * f64::from(lr / c1))?;
            var.set(&(var.as_tensor() - update)?)?;
        }
        Ok(())
    }

    fn state(&self) -> Result<AdamState> {
        Ok(AdamState {
            t: self.t,
            m: join_layers(&self.m)?,
            v: join_layers(&self.v)?,
        })
    }
}

/// The training data on the device (observations already standardised, rewards normalised).
pub(super) struct DeviceData {
    obs: Tensor,
    obs_act: Tensor,
    next_obs: Tensor,
    act: Tensor,
    rewards: Vec<Tensor>,
    not_done: Tensor,
}

impl DeviceData {
    pub(super) fn new(data: &IqlData, device: &Device) -> Result<Self> {
        let (n, od, ad) = (data.len(), data.obs_dim, data.act_dim);
        let obs = Tensor::from_slice(&data.observations, (n, od), device)?;
        let act = Tensor::from_slice(&data.actions, (n, ad), device)?;
        Ok(Self {
            obs_act: Tensor::cat(&[&obs, &act], 1)?,
            next_obs: Tensor::from_slice(&data.next_observations, (n, od), device)?,
            rewards: data
                .rewards
                .iter()
                .map(|r| Tensor::from_slice(r, n, device))
                .collect::<candle_core::Result<_>>()?,
            not_done: Tensor::from_slice(&data.not_done, n, device)?,
            obs,
            act,
        })
    }
}

/// One agent's networks, targets and optimiser moments on the device.
pub(super) struct DeviceAgent {
    q: DeviceNet,
    q_target: Vec<Tensor>,
    v: DeviceNet,
    actor: DeviceNet,
    log_std: Var,
    opt_q: DeviceAdam,
    opt_v: DeviceAdam,
    opt_actor: DeviceAdam,
    opt_log_std: DeviceAdam,
}

impl DeviceAgent {
    /// The device copy of host agent `a`.
    pub(super) fn new(a: &Agent, device: &Device) -> Result<Self> {
        let widths = |n: &StackedMlp| n.shape().widths();
        Ok(Self {
            q: DeviceNet::new(&a.q, device)?,
            q_target: split_layers(a.q_target.params(), &widths(&a.q_target), device)?,
            v: DeviceNet::new(&a.v, device)?,
            actor: DeviceNet::new(&a.actor, device)?,
            log_std: Var::from_slice(&a.log_std, a.log_std.len(), device)?,
            opt_q: DeviceAdam::new(&a.opt_q, &widths(&a.q), device)?,
            opt_v: DeviceAdam::new(&a.opt_v, &widths(&a.v), device)?,
            opt_actor: DeviceAdam::new(&a.opt_actor, &widths(&a.actor), device)?,
            opt_log_std: DeviceAdam::new(&a.opt_log_std, &[], device)?,
        })
    }

    /// Writes the device state back into host agent `a`.
    pub(super) fn write_back(&self, a: &mut Agent) -> Result<()> {
        a.q.params_mut()
            .copy_from_slice(&join_layers(&self.q.tensors())?);
        a.q_target
            .params_mut()
            .copy_from_slice(&join_layers(&self.q_target)?);
        a.v.params_mut()
            .copy_from_slice(&join_layers(&self.v.tensors())?);
        a.actor
            .params_mut()
            .copy_from_slice(&join_layers(&self.actor.tensors())?);
        a.log_std = self.log_std.as_tensor().to_vec1()?;
        let adam = AdamConfig::default();
        a.opt_q = Adam::from_state(adam, self.opt_q.state()?);
        a.opt_v = Adam::from_state(adam, self.opt_v.state()?);
        a.opt_actor = Adam::from_state(adam, self.opt_actor.state()?);
        a.opt_log_std = Adam::from_state(adam, self.opt_log_std.state()?);
        Ok(())
    }

    /// One IQL step on the minibatch `idx` (`batch_size` row indices drawn from the host
    /// agent's stream); the losses are read back only when `losses` is set (each read is a
    /// device synchronisation).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn step(
        &mut self,
        data: &DeviceData,
        column: usize,
        idx: &Tensor,
        cfg: &IqlConfig,
        actor_lr: f32,
        losses: bool,
    ) -> Result<AgentLosses> {
        let pick = |t: &Tensor| t.index_select(idx, 0);
        let (obs, obs_act, next_obs, act) = (
            pick(&data.obs)?,
            pick(&data.obs_act)?,
            pick(&data.next_obs)?,
            pick(&data.act)?,
        );
        let rew = pick(&data.rewards[column])?;
        let not_done = pick(&data.not_done)?;

        // Targets from the networks as they are before this step.
        let tq = self.q.forward(&self.q_target, &obs_act)?;
        let target_q = tq[0].minimum(&tq[1])?.squeeze(1)?;
        let v_fixed: Vec<Tensor> = self
            .v
            .params
            .iter()
            .map(|p| p.as_tensor().detach())
            .collect();
        let next_v = self.v.forward(&v_fixed, &next_obs)?[0].squeeze(1)?;

        // Value (expectile) loss and the advantage weights.
        let v = self.v.forward(&self.v.tensors(), &obs)?[0].squeeze(1)?;
        let u = (&target_q - &v)?;
        let u_fixed = u.detach();
        let tau = f64::from(cfg.expectile);
        // |τ − 1(u < 0)|: τ where u ≥ 0, 1 − τ where u < 0.
        let expectile_w = (u_fixed.lt(0.0)?.to_dtype(DType::F32)? * (1.0 - 2.0 * tau))? + tau;
        let value_loss = (expectile_w? * u.sqr()?)?.mean_all()?;
        let weights = (u_fixed * f64::from(cfg.temperature))?
            .exp()?
            .minimum(f64::from(cfg.max_weight))?;

        // Actor: advantage-weighted log-likelihood of the dataset actions.
        let mean = self.actor.forward(&self.actor.tensors(), &obs)?[0].tanh()?;
        let log_std = self
            .log_std
            .as_tensor()
            .clamp(cfg.log_std_min, cfg.log_std_max)?;
        let inv_var = (&log_std * -2.0)?.exp()?;
        let diff = (act - mean)?;
        let logp = ((diff.sqr()?.broadcast_mul(&inv_var)? * -0.5)?
            .broadcast_sub(&(log_std + f64::from(HALF_LN_2PI))?)?)
        .sum(1)?;
        let actor_loss = (&weights * logp)?.mean_all()?.neg()?;

        // Critic: regression of both critics onto r + γ·(1 − d)·V(s′).
        let y = (rew + (not_done * next_v)? * f64::from(cfg.discount))?;
        let q = self.q.forward(&self.q.tensors(), &obs_act)?;
        let critic_loss = ((q[0].squeeze(1)? - &y)?.sqr()?.mean_all()?
            + (q[1].squeeze(1)? - &y)?.sqr()?.mean_all()?)?;

        // The three losses touch disjoint parameters: one backward pass serves them all.
        let total = ((&value_loss + &actor_loss)? + &critic_loss)?;
        let grads = total.backward()?;
        let grad = |var: &Var| {
            grads.get(var.as_tensor()).cloned().ok_or_else(|| {
                Error::Training("IQL on the device: a parameter got no gradient".into())
            })
        };
        let grads_of = |vars: &[Var]| vars.iter().map(grad).collect::<Result<Vec<_>>>();
        let (g_v, g_actor, g_q) = (
            grads_of(&self.v.params)?,
            grads_of(&self.actor.params)?,
            grads_of(&self.q.params)?,
        );
        let g_log_std = grad(&self.log_std)?;
        self.opt_v.step(&self.v.params, &g_v, cfg.value_lr)?;
        self.opt_actor
            .step(&self.actor.params, &g_actor, actor_lr)?;
        self.opt_log_std.step(
            std::slice::from_ref(&self.log_std),
            std::slice::from_ref(&g_log_std),
            actor_lr,
        )?;
        self.opt_q.step(&self.q.params, &g_q, cfg.critic_lr)?;
        let tau = f64::from(cfg.target_update);
        for (t, p) in self.q_target.iter_mut().zip(&self.q.params) {
            *t = ((&*t * (1.0 - tau))? + (p.as_tensor() * tau)?)?.detach();
        }

        if !losses {
            return Ok(AgentLosses::default());
        }
        let scalar = |t: &Tensor| -> Result<f32> { Ok(t.to_scalar::<f32>()?) };
        Ok(AgentLosses {
            value: scalar(&value_loss)?,
            critic: scalar(&critic_loss)?,
            actor: scalar(&actor_loss)?,
            mean_weight: scalar(&weights.mean_all()?)?,
        })
    }
}

/// The candle path of a run: its device, the data there and each agent's device copy
/// (built when first needed, so a resumed run starts from the loaded host agents).
pub(super) struct DeviceRun {
    pub(super) device: Device,
    /// The data and every agent's device copy, uploaded together on the first step.
    pub(super) uploaded: Option<(DeviceData, Vec<DeviceAgent>)>,
}

impl std::fmt::Debug for DeviceRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeviceRun")
            .field("device", &self.device)
            .field("uploaded", &self.uploaded.is_some())
            .finish()
    }
}

impl Iql {
    /// `n` steps of every agent on the candle path, one agent after another; the host
    /// agents hold the result afterwards.
    pub(super) fn run_steps_on_device(&mut self, n: u64) -> Result<Vec<AgentLosses>> {
        let (cfg, step0) = (&self.config, self.step);
        let run = self
            .device
            .as_mut()
            .expect("run_steps_on_device without a device");
        if run.uploaded.is_none() {
            let agents = self
                .agents
                .iter()
                .map(|a| DeviceAgent::new(a, &run.device))
                .collect::<Result<_>>()?;
            run.uploaded = Some((DeviceData::new(&self.data, &run.device)?, agents));
        }
        let (data, agents) = run.uploaded.as_mut().expect("uploaded above");
        let data = &*data;
        let shared = self.data.rewards.len() == 1;
        let rows = self.data.len();
        let b = cfg.batch_size;
        let mut out = Vec::with_capacity(agents.len());
        for (k, (host, dev)) in self.agents.iter_mut().zip(agents.iter_mut()).enumerate() {
            let column = if shared { 0 } else { k };
            let mut last = AgentLosses::default();
            for t in 0..n {
                let idx: Vec<u32> = (0..b).map(|_| host.rng.index(rows) as u32).collect();
                let idx = Tensor::from_vec(idx, b, &run.device)?;
                let lr = actor_lr(cfg, step0 + t);
                last = dev.step(data, column, &idx, cfg, lr, t + 1 == n)?;
            }
            dev.write_back(host)?;
            out.push(last);
        }
        self.step += n;
        Ok(out)
    }
}
