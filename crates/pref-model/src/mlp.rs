//! The MLP reward `r(s, a) = MLP([s, a])` (default 3×256 ReLU, as PT's MR and Uni-RLHF), for
//! `M` batched members. A segment's score is its weighted return `Σ_h w_h r_h`.

use std::sync::Arc;

use candle_core::{Device, Tensor};
use nn_kernels::MlpShape;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::fused::{stacked_mlp, WorkspacePool};
use crate::neural::{weighted_sum, BatchTensors, MemberNet, NetOutput, NeuralRewardModel};
use crate::nn::{dropout, BatchedLinear, Params};
use nn_kernels::Precision;

/// Hidden-layer activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// max(0, x).
    #[default]
    Relu,
    /// GELU (tanh approximation).
    Gelu,
    /// tanh.
    Tanh,
}

impl Activation {
    /// Applies the activation.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        Ok(match self {
            Activation::Relu => x.relu()?,
            Activation::Gelu => return crate::fused::gelu(x),
            Activation::Tanh => x.tanh()?,
        })
    }
}

/// The MLP's shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MlpConfig {
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Dropout after each hidden layer (0: none).
    pub dropout: f32,
    /// Arithmetic of the fused path's products (ReLU without dropout; the composed candle
    /// path is fp32); omitted from saved configs when fp32.
    #[serde(skip_serializing_if = "Precision::is_fp32")]
    pub precision: Precision,
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256, 256],
            activation: Activation::Relu,
            dropout: 0.0,
            precision: Precision::Fp32,
        }
    }
}

/// `M` stacked MLPs.
#[derive(Debug, Clone)]
pub struct MlpNet {
    layers: Vec<BatchedLinear>,
    config: MlpConfig,
    members: usize,
    /// The fused path's shape (ReLU, no dropout while training).
    shape: MlpShape,
    pool: Arc<WorkspacePool>,
}

impl MlpNet {
    /// Every member's parameters flattened to `[M, P]` in `StackedMlp`'s layout (per layer:
    /// weight `[in, out]` row-major, then bias), differentiably: the gradient of the flat
    /// tensor flows back to each layer's variables.
    pub fn flat_params(&self) -> Result<Tensor> {
        let m = self.members;
        let mut parts = Vec::with_capacity(2 * self.layers.len());
        for layer in &self.layers {
            let (w, b) = layer.weight_and_bias();
            parts.push(w.reshape((m, w.elem_count() / m))?);
            parts.push(b.reshape((m, b.elem_count() / m))?);
        }
        Ok(Tensor::cat(&parts, 1)?)
    }

    /// Whether this forward pass can run as one fused op.
    fn fused(&self, x: &Tensor, training: bool) -> bool {
        x.device().is_cpu()
            && x.dtype() == candle_core::DType::F32
            && self.config.activation == Activation::Relu
            && (self.config.dropout == 0.0 || !training)
    }
}

impl MlpNet {
    /// The forward pass as a composition of candle ops (any activation, dropout, device):
    /// `x: [1, N, in] → [M, N, 1]`.
    pub fn forward_composed(&self, x: &Tensor, mut rng: Option<&mut StdRng>) -> Result<Tensor> {
        let (m, n, width) = x.dims3()?;
        let mut h = x
            .broadcast_as((self.members.max(m), n, width))?
            .contiguous()?;
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h)?;
            if i < last {
                h = self.config.activation.apply(&h)?;
                h = dropout(&h, self.config.dropout, rng.as_deref_mut())?;
            }
        }
        Ok(h)
    }
}

/// The MLP reward model (an ensemble when `members > 1`).
pub type MlpRewardModel = NeuralRewardModel<MlpNet>;

impl MemberNet for MlpNet {
    type Config = MlpConfig;
    const KIND: &'static str = "mlp";

    fn build(
        config: &MlpConfig,
        members: usize,
        obs_dim: usize,
        act_dim: usize,
        params: &mut Params,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self> {
        if config.hidden.contains(&0) || !(0.0..1.0).contains(&config.dropout) {
            return Err(Error::Config {
                config: "mlp",
                field: "hidden / dropout",
                problem: format!(
                    "widths must be ≥ 1 and dropout in [0, 1), found {:?} / {}",
                    config.hidden, config.dropout
                ),
            });
        }
        let mut widths = vec![obs_dim + act_dim];
        widths.extend(&config.hidden);
        widths.push(1);
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                BatchedLinear::new(
                    params,
                    &format!("mlp.{i}"),
                    members,
                    w[0],
                    w[1],
                    rng,
                    device,
                )
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            layers,
            config: config.clone(),
            members,
            shape: MlpShape::new(obs_dim + act_dim, &config.hidden, 1),
            pool: Arc::default(),
        })
    }

    fn forward(&self, batch: &BatchTensors, rng: Option<&mut StdRng>) -> Result<NetOutput> {
        let (b, t, m) = (batch.batch, batch.steps, self.members);
        let x = Tensor::cat(&[&batch.obs, &batch.act], 2)?;
        let h = if self.fused(&x, rng.is_some()) {
            // The same kernels IQL trains on; one thread per member, up to the pool's size.
            let threads = rayon::current_num_threads().min(m);
            stacked_mlp(
                &self.flat_params()?,
                &x,
                (&self.shape, self.config.precision),
                &self.pool,
                threads,
            )?
        } else {
            self.forward_composed(&x, rng)?
        };
        let rewards = h.reshape((m, b, t))?.broadcast_mul(&batch.mask)?;
        let scores = weighted_sum(&rewards, batch)?;
        Ok(NetOutput { rewards, scores })
    }
}
