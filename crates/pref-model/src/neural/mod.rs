//! Neural reward models on candle: the [`MemberNet`] trait that the MLP and the Preference
//! Transformer implement, and [`NeuralRewardModel`], which wraps any of them as an ensemble
//! of `M` batched members with the one training loop of this crate.

use std::path::Path;

use candle_core::{Device, Tensor, D};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use datasets::{OfflineDataset, PreferenceSet, SegmentBatch, WeightedSegment};

use crate::error::{Error, Result};
use crate::model::{
    check_batch, EnsembleLearner, EnsembleRewardModel, FitReport, PreferenceLearner,
    RewardAggregate, RewardModel, RewardStats,
};
use crate::nn::Params;

mod train;
pub use train::{LrSchedule, TrainConfig};

/// A [`SegmentBatch`] on a device, shared by all members.
#[derive(Debug, Clone)]
pub struct BatchTensors {
    /// Segments `B`.
    pub batch: usize,
    /// Padded length `T`.
    pub steps: usize,
    /// `[1, B·T, obs_dim]`.
    pub obs: Tensor,
    /// `[1, B·T, act_dim]`.
    pub act: Tensor,
    /// `[B·T]` timesteps (for timestep embeddings).
    pub timesteps: Vec<u32>,
    /// `[1, B, T]` 1 for real steps.
    pub mask: Tensor,
    /// `[1, B, T]` per-step weights, 0 on padding.
    pub weights: Tensor,
}

impl BatchTensors {
    /// Moves a batch to `device`.
    pub fn new(b: &SegmentBatch, device: &Device) -> Result<Self> {
        let n = b.batch * b.steps;
        Ok(Self {
            batch: b.batch,
            steps: b.steps,
            obs: Tensor::from_slice(&b.observations, (1, n, b.obs_dim), device)?,
            act: Tensor::from_slice(&b.actions, (1, n, b.act_dim), device)?,
            timesteps: b.timesteps.clone(),
            mask: Tensor::from_slice(&b.mask, (1, b.batch, b.steps), device)?,
            weights: Tensor::from_slice(&b.weights, (1, b.batch, b.steps), device)?,
        })
    }
}

/// What a member network computes for a batch.
#[derive(Debug, Clone)]
pub struct NetOutput {
    /// `[M, B, T]` per-step rewards (0 on padding): what relabelling uses.
    pub rewards: Tensor,
    /// `[M, B]` segment scores: what the preference loss compares.
    pub scores: Tensor,
}

/// A network architecture whose parameters are stacked over `M` members.
pub trait MemberNet: Sized {
    /// Its configuration.
    type Config: Clone + PartialEq + std::fmt::Debug + Serialize + DeserializeOwned;

    /// Architecture name recorded in saved models, e.g. `mlp`.
    const KIND: &'static str;

    /// Builds `members` members, registering parameters in `params`, initialised from `rng`.
    fn build(
        config: &Self::Config,
        members: usize,
        obs_dim: usize,
        act_dim: usize,
        params: &mut Params,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self>;

    /// Forward pass; `dropout` is the seeded stream in training mode, `None` in evaluation.
    fn forward(&self, batch: &BatchTensors, dropout: Option<&mut StdRng>) -> Result<NetOutput>;
}

/// Everything that defines a neural reward model besides its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NeuralConfig<C> {
    /// The architecture's settings.
    pub net: C,
    /// Ensemble members `M` (1: a single model).
    #[serde(default = "one")]
    pub members: usize,
    /// Seed of initialisation, minibatches, bootstrap and dropout.
    #[serde(default)]
    pub seed: u64,
    /// How members are combined into one reward.
    #[serde(default)]
    pub aggregate: RewardAggregate,
    /// The training loop.
    #[serde(default)]
    pub train: TrainConfig,
}

fn one() -> usize {
    1
}

/// Segments per forward pass when scoring or relabelling (bounds memory).
const INFERENCE_CHUNK: usize = 256;

/// An ensemble of `M` batched members of architecture `N`.
pub struct NeuralRewardModel<N: MemberNet> {
    config: NeuralConfig<N::Config>,
    obs_dim: usize,
    act_dim: usize,
    net: N,
    params: Params,
    device: Device,
    rng: StdRng,
}

impl<N: MemberNet> std::fmt::Debug for NeuralRewardModel<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NeuralRewardModel")
            .field("kind", &N::KIND)
            .field("config", &self.config)
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("parameters", &self.params.count())
            .finish()
    }
}

/// Per-member weights of the labels in a minibatch: bootstrap counts or ones.
struct LabelWeights {
    /// `[M][n_train]`.
    counts: Vec<Vec<f32>>,
}

impl<N: MemberNet> NeuralRewardModel<N> {
    /// A freshly initialised model on the CPU (the fused kernels).
    pub fn new(config: NeuralConfig<N::Config>, obs_dim: usize, act_dim: usize) -> Result<Self> {
        Self::on_device(config, obs_dim, act_dim, Device::Cpu)
    }

    /// A freshly initialised model on `device`.
    pub fn on_device(
        config: NeuralConfig<N::Config>,
        obs_dim: usize,
        act_dim: usize,
        device: Device,
    ) -> Result<Self> {
        if config.members == 0 {
            return Err(Error::Config {
                config: N::KIND,
                field: "members",
                problem: "must be at least 1, found 0".into(),
            });
        }
        config.train.validate()?;
        let mut rng = StdRng::seed_from_u64(config.seed);
        let mut params = Params::new();
        let net = N::build(
            &config.net,
            config.members,
            obs_dim,
            act_dim,
            &mut params,
            &mut rng,
            &device,
        )?;
        Ok(Self {
            config,
            obs_dim,
            act_dim,
            net,
            params,
            device,
            rng,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &NeuralConfig<N::Config> {
        &self.config
    }

    /// Mutable training settings (e.g. more steps for a later round).
    pub fn train_config_mut(&mut self) -> &mut TrainConfig {
        &mut self.config.train
    }

    /// Sets how members are combined.
    pub fn set_aggregate(&mut self, aggregate: RewardAggregate) {
        self.config.aggregate = aggregate;
    }

    /// The named parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Forward pass of all members on a batch (evaluation mode).
    pub fn forward(&self, batch: &SegmentBatch) -> Result<NetOutput> {
        check_batch(self, batch)?;
        self.net
            .forward(&BatchTensors::new(batch, &self.device)?, None)
    }

    /// Forward pass in training mode with the model's seeded dropout stream.
    pub fn forward_train(&mut self, batch: &SegmentBatch) -> Result<NetOutput> {
        check_batch(self, batch)?;
        self.net.forward(
            &BatchTensors::new(batch, &self.device)?,
            Some(&mut self.rng),
        )
    }

    fn chunked<T>(
        &self,
        batch: &SegmentBatch,
        mut f: impl FnMut(&NetOutput, usize) -> Result<T>,
    ) -> Result<Vec<T>> {
        check_batch(self, batch)?;
        let mut out = Vec::new();
        let mut start = 0;
        while start < batch.batch {
            let n = INFERENCE_CHUNK.min(batch.batch - start);
            let part = slice_batch(batch, start, n);
            let o = self
                .net
                .forward(&BatchTensors::new(&part, &self.device)?, None)?;
            out.push(f(&o, n)?);
            start += n;
        }
        Ok(out)
    }

    /// Mean held-out or training loss and accuracy (averaged over members) of a label set.
    pub fn evaluate(&self, dataset: &OfflineDataset, labels: &PreferenceSet) -> Result<(f64, f64)> {
        let items = pair_items(labels, &(0..labels.len()).collect::<Vec<_>>());
        let batch = SegmentBatch::gather(dataset, &items)?;
        let scores = self.member_segment_scores(&batch)?;
        let targets: Vec<f64> = labels.records().iter().map(|r| r.label.target()).collect();
        let m = scores.len() as f64;
        let (mut loss, mut acc) = (0.0, 0.0);
        for s in &scores {
            let (l, a) = crate::bradley_terry::loss_and_accuracy(
                s.chunks_exact(2).map(|c| c[0] - c[1]),
                &targets,
            );
            loss += l / m;
            acc += a / m;
        }
        Ok((loss, acc))
    }

    fn label_weights(&mut self, n: usize) -> LabelWeights {
        let m = self.config.members;
        let counts = (0..m)
            .map(|_| {
                if self.config.train.bootstrap {
                    let mut c = vec![0.0f32; n];
                    for _ in 0..n {
                        c[self.rng.random_range(0..n)] += 1.0;
                    }
                    c
                } else {
                    vec![1.0f32; n]
                }
            })
            .collect();
        LabelWeights { counts }
    }

    /// The Bradley–Terry loss of Eq. 6 summed over members: scores `[M, 2P]` (first and
    /// second item of each pair interleaved), targets `[P]`, per-member weights `[M, P]`.
    fn pair_loss(&self, scores: &Tensor, targets: &[f32], weights: &[f32]) -> Result<Tensor> {
        let (m, two_p) = scores.dims2()?;
        let p = two_p / 2;
        let s = scores.reshape((m, p, 2))?;
        let margin = (s.narrow(2, 0, 1)? - s.narrow(2, 1, 1)?)?.reshape((m, p))?;
        let y = Tensor::from_slice(targets, (1, p), &self.device)?;
        let w = Tensor::from_slice(weights, (m, p), &self.device)?;
        let ce = (softplus(&margin.neg()?)?.broadcast_mul(&y)?
            + softplus(&margin)?.broadcast_mul(&(1.0 - &y)?)?)?;
        Ok(((ce * w)?.sum_all()? / p as f64)?)
    }

    fn snapshot(&self) -> Result<Vec<Tensor>> {
        Ok(self
            .params
            .named()
            .iter()
            .map(|(_, v)| v.as_tensor().copy())
            .collect::<candle_core::Result<_>>()?)
    }

    fn restore(&self, snap: &[Tensor]) -> Result<()> {
        for ((_, v), t) in self.params.named().iter().zip(snap) {
            v.set(t)?;
        }
        Ok(())
    }

    /// Saves `model.safetensors` and `model.json` (kind, dimensions, configuration) under
    /// `dir`.
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|e| Error::Io {
            path: dir.to_path_buf(),
            source: e,
        })?;
        let tensors: std::collections::HashMap<String, Tensor> = self
            .params
            .named()
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect();
        let weights = dir.join("model.safetensors");
        candle_core::safetensors::save(&tensors, &weights).map_err(|e| Error::Checkpoint {
            path: weights.clone(),
            problem: e.to_string(),
        })?;
        let header = SavedHeader {
            kind: N::KIND.to_string(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            config: serde_json::to_value(&self.config).map_err(|e| Error::Checkpoint {
                path: dir.join("model.json"),
                problem: e.to_string(),
            })?,
        };
        let path = dir.join("model.json");
        let text = serde_json::to_string_pretty(&header).unwrap_or_default();
        std::fs::write(&path, text + "\n").map_err(|e| Error::Io { path, source: e })
    }

    /// Loads a model saved by [`Self::save`]; fails clearly when the file holds another
    /// architecture, other dimensions, or tensors of other shapes.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let path = dir.join("model.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::Io {
            path: path.clone(),
            source: e,
        })?;
        let fail = |problem: String| Error::Checkpoint {
            path: path.clone(),
            problem,
        };
        let header: SavedHeader = serde_json::from_str(&text).map_err(|e| fail(e.to_string()))?;
        if header.kind != N::KIND {
            return Err(fail(format!(
                "holds a `{}` reward model, but a `{}` model is being loaded",
                header.kind,
                N::KIND
            )));
        }
        let config: NeuralConfig<N::Config> = serde_json::from_value(header.config)
            .map_err(|e| fail(format!("field `config`: {e}")))?;
        let model = Self::new(config, header.obs_dim, header.act_dim)?;
        let weights = dir.join("model.safetensors");
        let wfail = |problem: String| Error::Checkpoint {
            path: weights.clone(),
            problem,
        };
        let tensors = candle_core::safetensors::load(&weights, &model.device)
            .map_err(|e| wfail(e.to_string()))?;
        if tensors.len() != model.params.named().len() {
            return Err(wfail(format!(
                "holds {} tensors, the architecture has {}",
                tensors.len(),
                model.params.named().len()
            )));
        }
        for (name, var) in model.params.named() {
            let t = tensors
                .get(name)
                .ok_or_else(|| wfail(format!("tensor `{name}` is missing")))?;
            if t.dims() != var.dims() {
                return Err(wfail(format!(
                    "tensor `{name}` has shape {:?}, the architecture expects {:?}",
                    t.dims(),
                    var.dims()
                )));
            }
            var.set(t)?;
        }
        Ok(model)
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedHeader {
    kind: String,
    obs_dim: usize,
    act_dim: usize,
    config: serde_json::Value,
}

/// `softplus(x) = relu(x) + log(1 + e^{−|x|})`, stable, with a backward pass.
fn softplus(x: &Tensor) -> Result<Tensor> {
    let tail = ((x.abs()?.neg()?.exp()? + 1.0)?).log()?;
    Ok((x.relu()? + tail)?)
}

/// Items `[first_0, second_0, first_1, ...]` of the chosen labels.
fn pair_items(labels: &PreferenceSet, idx: &[usize]) -> Vec<WeightedSegment> {
    idx.iter()
        .flat_map(|&i| {
            let r = &labels.records()[i];
            [r.first.clone(), r.second.clone()]
        })
        .collect()
}

/// Segments `start .. start + n` of a batch (copied).
fn slice_batch(b: &SegmentBatch, start: usize, n: usize) -> SegmentBatch {
    let t = b.steps;
    let rows = start * t..(start + n) * t;
    SegmentBatch {
        batch: n,
        steps: t,
        obs_dim: b.obs_dim,
        act_dim: b.act_dim,
        observations: b.observations[rows.start * b.obs_dim..rows.end * b.obs_dim].to_vec(),
        actions: b.actions[rows.start * b.act_dim..rows.end * b.act_dim].to_vec(),
        timesteps: b.timesteps[rows.clone()].to_vec(),
        mask: b.mask[rows.clone()].to_vec(),
        weights: b.weights[rows].to_vec(),
    }
}

impl<N: MemberNet> RewardModel for NeuralRewardModel<N> {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.act_dim
    }

    fn step_rewards(&self, batch: &SegmentBatch) -> Result<Vec<f32>> {
        let members = self.member_step_rewards(batch)?;
        if members.len() == 1 {
            return Ok(members.into_iter().next().unwrap_or_default());
        }
        Ok(RewardStats::from_members(&members).aggregate(self.config.aggregate))
    }

    fn segment_scores(&self, batch: &SegmentBatch) -> Result<Vec<f64>> {
        let members = self.member_segment_scores(batch)?;
        let m = members.len() as f64;
        let mut out = vec![0.0; batch.batch];
        for s in &members {
            for (o, v) in out.iter_mut().zip(s) {
                *o += v / m;
            }
        }
        Ok(out)
    }

    fn as_ensemble(&self) -> Option<&dyn EnsembleRewardModel> {
        Some(self)
    }
}

impl<N: MemberNet> EnsembleRewardModel for NeuralRewardModel<N> {
    fn members(&self) -> usize {
        self.config.members
    }

    fn member_step_rewards(&self, batch: &SegmentBatch) -> Result<Vec<Vec<f32>>> {
        let m = self.config.members;
        let parts = self.chunked(batch, |o, _| {
            Ok(o.rewards
                .to_dtype(candle_core::DType::F32)?
                .to_vec3::<f32>()?)
        })?;
        let mut out = vec![Vec::with_capacity(batch.batch * batch.steps); m];
        for part in parts {
            for (k, member) in part.into_iter().enumerate() {
                out[k].extend(member.into_iter().flatten());
            }
        }
        Ok(out)
    }

    fn member_segment_scores(&self, batch: &SegmentBatch) -> Result<Vec<Vec<f64>>> {
        let m = self.config.members;
        let parts = self.chunked(batch, |o, _| Ok(o.scores.to_vec2::<f32>()?))?;
        let mut out = vec![Vec::with_capacity(batch.batch); m];
        for part in parts {
            for (k, member) in part.into_iter().enumerate() {
                out[k].extend(member.into_iter().map(f64::from));
            }
        }
        Ok(out)
    }
}

impl<N: MemberNet> PreferenceLearner for NeuralRewardModel<N> {
    /// The training loop: minibatches of pairs, AdamW with the configured schedule, optional
    /// bootstrap per member and early stopping on a held-out split, tracing events with loss
    /// and accuracy. Starts from the current weights.
    fn fit(&mut self, dataset: &OfflineDataset, labels: &PreferenceSet) -> Result<FitReport> {
        self.fit_weighted(dataset, labels, None)
    }

    fn set_training_steps(&mut self, steps: usize) -> bool {
        self.config.train.steps = steps.max(1);
        true
    }

    fn reinitialize(&mut self) -> Result<bool> {
        *self = Self::on_device(
            self.config.clone(),
            self.obs_dim,
            self.act_dim,
            self.device.clone(),
        )?;
        Ok(true)
    }
}

impl<N: MemberNet> EnsembleLearner for NeuralRewardModel<N> {
    fn fit_members(
        &mut self,
        dataset: &OfflineDataset,
        labels: &PreferenceSet,
        weights: &[Vec<f32>],
    ) -> Result<FitReport> {
        let (m, n) = (self.config.members, labels.len());
        if weights.len() != m || weights.iter().any(|w| w.len() != n) {
            return Err(Error::Shape {
                what: "member label weights",
                expected: format!("[{m} members][{n} labels]"),
                found: format!(
                    "[{}][{:?}]",
                    weights.len(),
                    weights.iter().map(Vec::len).collect::<Vec<_>>()
                ),
            });
        }
        if weights
            .iter()
            .flatten()
            .any(|w| !(w.is_finite() && *w >= 0.0))
        {
            return Err(Error::Config {
                config: N::KIND,
                field: "member label weights",
                problem: "must be finite and >= 0".into(),
            });
        }
        self.fit_weighted(dataset, labels, Some(weights))
    }
}

/// Masked mean over steps of `x · w`: `Σ_t w_t x_t / Σ_t mask_t`, `[M, B, T] → [M, B]`.
pub fn masked_weighted_mean(x: &Tensor, batch: &BatchTensors) -> Result<Tensor> {
    masked_mean(&x.broadcast_mul(&batch.weights)?, batch)
}

/// Mean over real steps `Σ_t x_t / T_valid` (no weights), `[M, B, T] → [M, B]`.
pub fn masked_mean(x: &Tensor, batch: &BatchTensors) -> Result<Tensor> {
    let den = batch.mask.sum(D::Minus1)?.clamp(1.0, f64::INFINITY)?;
    Ok(x.sum(D::Minus1)?.broadcast_div(&den)?)
}

/// Weighted sum over steps `Σ_t w_t x_t`, `[M, B, T] → [M, B]`.
pub fn weighted_sum(x: &Tensor, batch: &BatchTensors) -> Result<Tensor> {
    Ok(x.broadcast_mul(&batch.weights)?.sum(D::Minus1)?)
}
