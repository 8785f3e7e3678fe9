//! The Preference Transformer (Kim et al. 2023), for `M` batched members, as its official
//! code builds it: state and action embeddings plus a learned timestep embedding, interleaved
//! as `2T` tokens, an input layer norm, GPT-2 pre-LN blocks with a causal mask, a final layer
//! norm; the hidden state at the second token of each step feeds the preference-attention
//! layer (one non-causal head, query/key width `pref_attn_dim`, value width 1) whose value is
//! the per-step reward `r_h` and whose attention output `z_h = Σ_j a_hj w_j r_j` is averaged
//! into the segment score. The weights `w_j` (OPRIDE's random temporal weights; 1 for plain
//! segments, which gives the official score) multiply each step's reward *before* the
//! attention mixes steps, so the score is `Σ_j ā_j w_j r_j` — weighting `z_h` after the mix
//! would smooth the weights away. With `use_weighted_sum = false` a 2-layer head maps the
//! hidden state to `r_h` and the score is the mean of `w_h r_h`.
//!
//! Two details follow the official code rather than textbook attention: the preference
//! attention's logits are divided by √(value width) = 1 (not √(key width)), and padded keys
//! are masked out properly (the official code's mask constant −1e-4 barely masks them).

use std::sync::Arc;

use candle_core::{Device, Tensor};
use nn_kernels::Precision;
use rand::rngs::StdRng;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::fused::{transformer_block, BlockPool, BlockShape, KeepRows};
use crate::neural::{
    masked_mean, masked_weighted_mean, BatchTensors, MemberNet, NetOutput, NeuralRewardModel,
};
use crate::nn::{
    dropout, residual, softmax_with_bias, BatchedEmbedding, BatchedLayerNorm, BatchedLinear, Params,
};

/// Order of the two tokens of each step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TokenOrder {
    /// `(a_h, s_h)`: the official default; the read-out token is the state token.
    #[default]
    ActionState,
    /// `(s_h, a_h)`: the read-out token is the action token.
    StateAction,
}

/// The transformer's shape. `Default` is the paper's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransformerConfig {
    /// Embedding width (256).
    pub embed_dim: usize,
    /// Transformer blocks (1).
    pub layers: usize,
    /// Attention heads (4).
    pub heads: usize,
    /// Feed-forward width of each block (GPT-2's 4 × embed_dim).
    pub ff_dim: usize,
    /// Dropout on embeddings, attention weights and residual branches (0.1).
    pub dropout: f32,
    /// Size of the timestep table minus one (episode length; 500 for Meta-World).
    pub max_episode_steps: usize,
    /// Query/key width of the preference attention (256).
    pub pref_attn_dim: usize,
    /// Use the preference-attention read-out (the paper's PT); off: a plain reward head.
    pub use_weighted_sum: bool,
    /// Token order.
    pub token_order: TokenOrder,
    /// Arithmetic of the transformer blocks' affine products (embeddings, heads and
    /// attention scores stay fp32); omitted from saved configs when fp32.
    #[serde(skip_serializing_if = "Precision::is_fp32")]
    pub precision: Precision,
}

impl Default for TransformerConfig {
    fn default() -> Self {
        Self {
            embed_dim: 256,
            layers: 1,
            heads: 4,
            ff_dim: 1024,
            dropout: 0.1,
            max_episode_steps: 1000,
            pref_attn_dim: 256,
            use_weighted_sum: true,
            token_order: TokenOrder::ActionState,
            precision: Precision::Fp32,
        }
    }
}

impl TransformerConfig {
    /// The paper's configuration (embedding 256, 1 layer, 4 heads, dropout 0.1).
    pub fn paper() -> Self {
        Self::default()
    }

    /// A smaller preset: embedding 64, 1 layer, 2 heads, feed-forward 128, preference
    /// attention 64 (about 16× fewer multiply-adds than the paper's). The experiment scales
    /// start from it and set their own sizes.
    pub fn small() -> Self {
        Self {
            embed_dim: 64,
            heads: 2,
            ff_dim: 128,
            pref_attn_dim: 64,
            ..Self::default()
        }
    }

    fn validate(&self) -> Result<()> {
        let fail = |field: &'static str, problem: String| Error::Config {
            config: "transformer",
            field,
            problem,
        };
        if self.embed_dim == 0 || self.heads == 0 || !self.embed_dim.is_multiple_of(self.heads) {
            return Err(fail(
                "embed_dim / heads",
                format!(
                    "embed_dim must be a positive multiple of heads, found {} / {}",
                    self.embed_dim, self.heads
                ),
            ));
        }
        if self.ff_dim == 0 || self.pref_attn_dim == 0 || self.max_episode_steps == 0 {
            return Err(fail(
                "ff_dim / pref_attn_dim / max_episode_steps",
                "must be at least 1".into(),
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(fail(
                "dropout",
                format!("must be in [0, 1), found {}", self.dropout),
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
struct Block {
    ln1: BatchedLayerNorm,
    qkv: BatchedLinear,
    proj: BatchedLinear,
    ln2: BatchedLayerNorm,
    ff_in: BatchedLinear,
    ff_out: BatchedLinear,
}

impl Block {
    /// The block's parameters as one `[M, P]` tensor in [`BlockShape::part_lengths`]' order
    /// (gradients flow back to each parameter through the concatenation).
    fn flat_params(&self, m: usize, shape: &BlockShape) -> Result<Tensor> {
        let (g1, b1, _) = self.ln1.parts();
        let (g2, b2, _) = self.ln2.parts();
        let (wqkv, bqkv) = self.qkv.weight_and_bias();
        let (wo, bo) = self.proj.weight_and_bias();
        let (win, bin) = self.ff_in.weight_and_bias();
        let (wout, bout) = self.ff_out.weight_and_bias();
        let parts = [g1, b1, wqkv, bqkv, wo, bo, g2, b2, win, bin, wout, bout];
        let flat = parts
            .iter()
            .zip(shape.part_lengths())
            .map(|(t, n)| t.reshape((m, n)))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Tensor::cat(&flat, 1)?)
    }
}

#[derive(Debug, Clone)]
enum Head {
    /// Preference attention: one projection to query, key and value.
    Attention(BatchedLinear),
    /// Plain reward head.
    Mlp(BatchedLinear, BatchedLinear),
}

/// `M` stacked Preference Transformers.
#[derive(Debug, Clone)]
pub struct TransformerNet {
    config: TransformerConfig,
    members: usize,
    embed_state: BatchedLinear,
    embed_action: BatchedLinear,
    embed_time: BatchedEmbedding,
    ln_in: BatchedLayerNorm,
    blocks: Vec<Block>,
    ln_out: BatchedLayerNorm,
    head: Head,
    /// Buffers of the fused blocks, kept between steps.
    pool: Arc<BlockPool>,
}

/// The Preference Transformer reward model (an ensemble when `members > 1`).
pub type TransformerRewardModel = NeuralRewardModel<TransformerNet>;

const NEG: f32 = -1e9;

impl MemberNet for TransformerNet {
    type Config = TransformerConfig;
    const KIND: &'static str = "transformer";

    fn build(
        c: &TransformerConfig,
        members: usize,
        obs_dim: usize,
        act_dim: usize,
        params: &mut Params,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self> {
        c.validate()?;
        let (m, e) = (members, c.embed_dim);
        let lin = |p: &mut Params, rng: &mut StdRng, name: &str, i: usize, o: usize| {
            BatchedLinear::new(p, name, m, i, o, rng, device)
        };
        let embed_state = lin(params, rng, "pt.embed_state", obs_dim, e)?;
        let embed_action = lin(params, rng, "pt.embed_action", act_dim, e)?;
        let embed_time = BatchedEmbedding::new(
            params,
            "pt.embed_timestep",
            m,
            c.max_episode_steps + 1,
            e,
            rng,
            device,
        )?;
        let ln_in = BatchedLayerNorm::new(params, "pt.ln_in", m, e, device)?;
        let mut blocks = Vec::with_capacity(c.layers);
        for l in 0..c.layers {
            let p = format!("pt.block{l}");
            blocks.push(Block {
                ln1: BatchedLayerNorm::new(params, &format!("{p}.ln1"), m, e, device)?,
                qkv: lin(params, rng, &format!("{p}.attn_qkv"), e, 3 * e)?,
                proj: lin(params, rng, &format!("{p}.attn_out"), e, e)?,
                ln2: BatchedLayerNorm::new(params, &format!("{p}.ln2"), m, e, device)?,
                ff_in: lin(params, rng, &format!("{p}.ff_in"), e, c.ff_dim)?,
                ff_out: lin(params, rng, &format!("{p}.ff_out"), c.ff_dim, e)?,
            });
        }
        let ln_out = BatchedLayerNorm::new(params, "pt.ln_out", m, e, device)?;
        let head = if c.use_weighted_sum {
            Head::Attention(lin(params, rng, "pt.pref_qkv", e, 2 * c.pref_attn_dim + 1)?)
        } else {
            let h = (e / 2).max(1);
            Head::Mlp(
                lin(params, rng, "pt.head_hidden", e, h)?,
                lin(params, rng, "pt.head_out", h, 1)?,
            )
        };
        Ok(Self {
            config: c.clone(),
            members,
            embed_state,
            embed_action,
            embed_time,
            ln_in,
            blocks,
            ln_out,
            head,
            pool: Arc::default(),
        })
    }

    fn forward(&self, batch: &BatchTensors, mut rng: Option<&mut StdRng>) -> Result<NetOutput> {
        let c = &self.config;
        let (m, b, t, e) = (self.members, batch.batch, batch.steps, c.embed_dim);
        let n = b * t;
        let dev = batch.obs.device();
        let p = c.dropout;
        let obs = batch
            .obs
            .broadcast_as((m, n, batch.obs.dim(2)?))?
            .contiguous()?;
        let act = batch
            .act
            .broadcast_as((m, n, batch.act.dim(2)?))?
            .contiguous()?;
        let time = self.embed_time.forward(&batch.timesteps, dev)?;
        let s = self
            .embed_state
            .forward(&obs)?
            .add(&time)?
            .reshape((m, b, t, 1, e))?;
        let a = self
            .embed_action
            .forward(&act)?
            .add(&time)?
            .reshape((m, b, t, 1, e))?;
        let pair = match c.token_order {
            TokenOrder::ActionState => [&a, &s],
            TokenOrder::StateAction => [&s, &a],
        };
        let tokens = Tensor::cat(&pair, 3)?.reshape((m, b * 2 * t, e))?;
        let mut x = dropout(&self.ln_in.forward(&tokens)?, p, rng.as_deref_mut())?;

        let mask: Vec<f32> = batch.mask.flatten_all()?.to_vec1()?;
        let bias = causal_padding_bias(&mask, b, t, dev)?;
        let heads = c.heads;
        let tt = 2 * t;
        // Whether `x` holds only the second token of every step (the fused last block
        // computes no other, the head reads no other).
        let mut second_tokens_only = false;
        for (l, blk) in self.blocks.iter().enumerate() {
            if x.device().is_cpu() && x.dtype() == candle_core::DType::F32 {
                // The seeds the composed path below would draw, in its order.
                let seeds = rng.as_deref_mut().map(|r| {
                    let attention = r.random::<u64>();
                    if p > 0.0 {
                        [attention, r.random(), r.random()]
                    } else {
                        [attention, 0, 0]
                    }
                });
                let shape = BlockShape {
                    width: e,
                    ff: c.ff_dim,
                    heads,
                    len: tt,
                    eps: blk.ln1.parts().2 as f32,
                    precision: c.precision,
                };
                let params = blk.flat_params(m, &shape)?;
                let drop = seeds.map(|s| (p, s));
                second_tokens_only = l + 1 == self.blocks.len();
                let keep = if second_tokens_only {
                    KeepRows {
                        stride: 2,
                        offset: 1,
                    }
                } else {
                    KeepRows::ALL
                };
                let pool = &self.pool;
                x = transformer_block(&x, &params, &bias, (shape, keep), drop, pool)?;
                continue;
            }
            let h = blk.ln1.forward(&x)?;
            let qkv = blk.qkv.forward(&h)?;
            let ctx = if qkv.device().is_cpu() && qkv.dtype() == candle_core::DType::F32 {
                let drop = rng.as_deref_mut().map(|r| (p, r.random::<u64>()));
                crate::fused::attention(&qkv, &bias, heads, tt, drop)?
            } else {
                attention_composed(&qkv, &bias, (m, b, tt, heads), p, rng.as_deref_mut())?
            };
            x = residual(&x, &blk.proj.forward(&ctx)?, p, rng.as_deref_mut())?;
            let h = blk.ln2.forward(&x)?;
            let f = blk.ff_out.forward(&blk.ff_in.forward_gelu(&h)?)?;
            x = residual(&x, &f, p, rng.as_deref_mut())?;
        }
        let x = self.ln_out.forward(&x)?;
        // The second token of every step.
        let hidden = if second_tokens_only {
            x
        } else {
            x.reshape((m, b, t, 2, e))?
                .narrow(3, 1, 1)?
                .reshape((m, n, e))?
        };
        let (rewards, scores) = match &self.head {
            Head::Attention(proj) => {
                let d = c.pref_attn_dim;
                let qkv = proj.forward(&hidden)?;
                let q = qkv.narrow(2, 0, d)?.reshape((m * b, t, d))?;
                let k = qkv.narrow(2, d, d)?.reshape((m * b, t, d))?;
                let v = qkv.narrow(2, 2 * d, 1)?.reshape((m * b, t, 1))?;
                // Padded keys masked for every query: [B, T, T] broadcast over members.
                let mut key_bias = Vec::with_capacity(b * t * t);
                for s in 0..b {
                    let row: Vec<f32> = mask[s * t..(s + 1) * t]
                        .iter()
                        .map(|&x| if x > 0.0 { 0.0 } else { NEG })
                        .collect();
                    for _ in 0..t {
                        key_bias.extend_from_slice(&row);
                    }
                }
                let key_bias = Tensor::from_vec(key_bias, (b * t, t), dev)?;
                let logits =
                    q.contiguous()?
                        .matmul(&k.contiguous()?.t()?)?
                        .reshape((m, b * t, t))?;
                let att = softmax_with_bias(&logits, &key_bias)?.reshape((m * b, t, t))?;
                let rewards = v.reshape((m, b, t))?;
                // Weights act on each step's reward before the attention mixes steps:
                // z_h = Σ_j a_hj w_j r_j, so the score is Σ_j ā_j w_j r_j (ā_j the mean
                // attention step j receives). With w = 1 this is the official PT score.
                let weighted = rewards
                    .broadcast_mul(&batch.weights)?
                    .reshape((m * b, t, 1))?;
                let z = att.matmul(&weighted)?.reshape((m, b, t))?;
                (rewards, masked_mean(&z.broadcast_mul(&batch.mask)?, batch)?)
            }
            Head::Mlp(h1, h2) => {
                let r = h2
                    .forward(&h1.forward(&hidden)?.relu()?)?
                    .reshape((m, b, t))?;
                let scores = masked_weighted_mean(&r.broadcast_mul(&batch.mask)?, batch)?;
                (r, scores)
            }
        };
        let rewards = rewards.broadcast_mul(&batch.mask)?;
        Ok(NetOutput { rewards, scores })
    }
}

/// Additive attention bias `[B·2T, 2T]`: causal over tokens, padded keys masked.
fn causal_padding_bias(mask: &[f32], b: usize, t: usize, dev: &Device) -> Result<Tensor> {
    let tt = 2 * t;
    let mut bias = vec![0.0f32; b * tt * tt];
    for s in 0..b {
        for i in 0..tt {
            let row = &mut bias[(s * tt + i) * tt..(s * tt + i + 1) * tt];
            for (j, v) in row.iter_mut().enumerate() {
                if j > i || mask[s * t + j / 2] == 0.0 {
                    *v = NEG;
                }
            }
        }
    }
    Ok(Tensor::from_vec(bias, (b * tt, tt), dev)?)
}

/// Multi-head causal self-attention as a composition of candle ops (other devices, and the
/// reference the fused op is tested against): `qkv: [M, B·L, 3E]`, `bias: [B·L, L]`.
pub fn attention_composed(
    qkv: &Tensor,
    bias: &Tensor,
    (m, b, tt, heads): (usize, usize, usize, usize),
    p: f32,
    rng: Option<&mut StdRng>,
) -> Result<Tensor> {
    let e = qkv.dim(2)? / 3;
    let dh = e / heads;
    // Heads-major layout [M, H, B, 2T, dh]: the bias [B, 2T, 2T] then broadcasts over
    // the leading (M, H) axes, candle's fast broadcast path.
    let split = |i: usize| -> Result<Tensor> {
        Ok(qkv
            .narrow(2, i * e, e)?
            .reshape((m, b, tt, heads, dh))?
            .permute((0, 3, 1, 2, 4))?
            .contiguous()?
            .reshape((m * heads * b, tt, dh))?)
    };
    let (q, k, v) = (split(0)?, split(1)?, split(2)?);
    let logits = (q.matmul(&k.t()?)? / (dh as f64).sqrt())?;
    let att = softmax_with_bias(&logits.reshape((m * heads, b * tt, tt))?, bias)?.reshape((
        m * heads * b,
        tt,
        tt,
    ))?;
    let att = dropout(&att, p, rng)?;
    let ctx = att
        .matmul(&v)?
        .reshape((m, heads, b, tt, dh))?
        .permute((0, 2, 3, 1, 4))?
        .contiguous()?
        .reshape((m, b * tt, e))?;
    Ok(ctx)
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};
    use rand::SeedableRng;

    use super::*;
    use crate::fused::tests::{check_against_composition, named, perturb, random, Tolerance};
    use crate::nn::Params;

    /// One block as the chain of single fused ops the forward pass used before the whole-block
    /// op, with the same dropout seeds: the fused block must give the same values and
    /// gradients, and match finite differences, with dropout on and off.
    #[test]
    fn fused_block_matches_the_chain_of_single_ops() {
        let (m, b, t, e, ff, heads) = (2, 3, 4, 8, 16, 2);
        let tt = 2 * t;
        let dev = Device::Cpu;
        let mut rng = StdRng::seed_from_u64(3);
        let mut params = Params::new();
        let lin = |p: &mut Params, rng: &mut StdRng, name: &str, i, o| {
            BatchedLinear::new(p, name, m, i, o, rng, &dev).unwrap()
        };
        let blk = Block {
            ln1: BatchedLayerNorm::new(&mut params, "ln1", m, e, &dev).unwrap(),
            qkv: lin(&mut params, &mut rng, "qkv", e, 3 * e),
            proj: lin(&mut params, &mut rng, "proj", e, e),
            ln2: BatchedLayerNorm::new(&mut params, "ln2", m, e, &dev).unwrap(),
            ff_in: lin(&mut params, &mut rng, "ff_in", e, ff),
            ff_out: lin(&mut params, &mut rng, "ff_out", ff, e),
        };
        perturb(&params, 40);
        // The last step of segment 1 is padding.
        let mut mask = vec![1.0f32; b * t];
        mask[t + t - 1] = 0.0;
        let bias = causal_padding_bias(&mask, b, t, &dev).unwrap();
        let x = Var::from_tensor(&random(&[m, b * tt, e], 7)).unwrap();
        let shape = BlockShape {
            width: e,
            ff,
            heads,
            len: tt,
            eps: blk.ln1.parts().2 as f32,
            precision: Precision::Fp32,
        };
        // Every token, and the second of every pair only (the PT's last block), which must
        // equal those rows of the whole block's output, gradients and dropout masks included.
        let second = KeepRows {
            stride: 2,
            offset: 1,
        };
        for (p, keep) in [(0.0, KeepRows::ALL), (0.25, KeepRows::ALL), (0.25, second)] {
            let seeds = [11, 12, 13];
            let fused = || {
                let params = blk.flat_params(m, &shape).unwrap();
                let drop = Some((p, seeds));
                let pool = Arc::default();
                transformer_block(x.as_tensor(), &params, &bias, (shape, keep), drop, &pool)
                    .unwrap()
            };
            let chain = || {
                let x = x.as_tensor();
                let h = blk.ln1.forward(x).unwrap();
                let qkv = blk.qkv.forward(&h).unwrap();
                let drop = Some((p, seeds[0]));
                let ctx = crate::fused::attention(&qkv, &bias, heads, tt, drop).unwrap();
                let a = blk.proj.forward(&ctx).unwrap();
                let y1 = crate::fused::residual_dropout(x, &a, p, seeds[1]).unwrap();
                let h = blk.ln2.forward(&y1).unwrap();
                let f = blk
                    .ff_out
                    .forward(&blk.ff_in.forward_gelu(&h).unwrap())
                    .unwrap();
                let y = crate::fused::residual_dropout(&y1, &f, p, seeds[2]).unwrap();
                if keep == KeepRows::ALL {
                    y
                } else {
                    let y = y.reshape((m, b, t, 2, e)).unwrap();
                    y.narrow(3, 1, 1).unwrap().reshape((m, b * t, e)).unwrap()
                }
            };
            check_against_composition(
                &fused,
                &chain,
                &named(&x, &params),
                Tolerance {
                    value: 1e-5,
                    grad: 1e-4,
                    step: 1e-2,
                    fd: 2e-2,
                },
            );
        }
    }
}
