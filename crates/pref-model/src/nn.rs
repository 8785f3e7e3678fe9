//! Batched neural building blocks on candle.
//!
//! Every layer holds the parameters of `M` ensemble members stacked along a leading axis
//! (`[M, in, out]` weights), so one batched matmul serves all members: a single model is the
//! case `M = 1`. Parameters are initialised from a seeded [`StdRng`] (candle's own CPU
//! initialisers are unseeded), and dropout masks come from the same seeded stream, so
//! training is reproducible. Layer norm and softmax are compositions of primitive ops, which
//! all have a backward pass (candle's fused `LayerNorm` and `softmax_last_dim` do not).

use candle_core::{DType, Device, Tensor, Var, D};
use rand::rngs::StdRng;
use rand::Rng;

use crate::error::{Error, Result};

/// Named trainable parameters, in creation order.
#[derive(Debug, Default, Clone)]
pub struct Params {
    named: Vec<(String, Var)>,
}

impl Params {
    /// No parameters yet.
    pub fn new() -> Self {
        Self::default()
    }

    fn push(&mut self, name: String, t: Tensor) -> Result<Var> {
        if self.named.iter().any(|(n, _)| *n == name) {
            return Err(Error::Config {
                config: "network",
                field: "parameter name",
                problem: format!("{name} defined twice"),
            });
        }
        let v = Var::from_tensor(&t)?;
        self.named.push((name, v.clone()));
        Ok(v)
    }

    /// A parameter of `shape` drawn from `U(−bound, bound)`.
    pub fn uniform(
        &mut self,
        name: impl Into<String>,
        shape: &[usize],
        bound: f32,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Var> {
        let n: usize = shape.iter().product();
        let data: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..=bound)).collect();
        self.push(name.into(), Tensor::from_vec(data, shape, device)?)
    }

    /// A parameter of `shape` filled with `value`.
    pub fn constant(
        &mut self,
        name: impl Into<String>,
        shape: &[usize],
        value: f32,
        device: &Device,
    ) -> Result<Var> {
        self.push(
            name.into(),
            (Tensor::ones(shape, DType::F32, device)? * f64::from(value))?,
        )
    }

    /// Every parameter with its name.
    pub fn named(&self) -> &[(String, Var)] {
        &self.named
    }

    /// The variables, for an optimiser.
    pub fn vars(&self) -> Vec<Var> {
        self.named.iter().map(|(_, v)| v.clone()).collect()
    }

    /// Total number of scalars.
    pub fn count(&self) -> usize {
        self.named.iter().map(|(_, v)| v.elem_count()).sum()
    }
}

/// `M` stacked linear layers: `y_m = x_m W_m + b_m`.
#[derive(Debug, Clone)]
pub struct BatchedLinear {
    w: Var,
    b: Var,
}

impl BatchedLinear {
    /// PyTorch's default initialisation, `U(±1/√in)` for weights and biases.
    pub fn new(
        params: &mut Params,
        name: &str,
        members: usize,
        input: usize,
        output: usize,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self> {
        let bound = 1.0 / (input.max(1) as f32).sqrt();
        Ok(Self {
            w: params.uniform(
                format!("{name}.weight"),
                &[members, input, output],
                bound,
                rng,
                device,
            )?,
            b: params.uniform(
                format!("{name}.bias"),
                &[members, 1, output],
                bound,
                rng,
                device,
            )?,
        })
    }

    /// The weight `[M, in, out]` and bias `[M, 1, out]`.
    pub fn weight_and_bias(&self) -> (&Tensor, &Tensor) {
        (self.w.as_tensor(), self.b.as_tensor())
    }

    /// `x: [M, N, in] → [M, N, out]`: one fused op on the CPU ([`crate::fused::linear`]),
    /// a batched matmul and a broadcast add elsewhere.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 && x.rank() == 3 {
            return crate::fused::linear(x, self.w.as_tensor(), self.b.as_tensor());
        }
        self.forward_composed(x)
    }

    /// The composition of candle ops (the reference the fused op is tested against).
    pub fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.matmul(self.w.as_tensor())?
            .broadcast_add(self.b.as_tensor())?)
    }

    /// `GELU(x·W + b)`: one fused op on the CPU ([`crate::fused::linear_gelu`]).
    pub fn forward_gelu(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 && x.rank() == 3 {
            return crate::fused::linear_gelu(x, self.w.as_tensor(), self.b.as_tensor());
        }
        crate::fused::gelu(&self.forward_composed(x)?)
    }
}

/// `M` stacked layer norms over the last axis (a composition with a backward pass).
#[derive(Debug, Clone)]
pub struct BatchedLayerNorm {
    gain: Var,
    bias: Var,
    eps: f64,
}

impl BatchedLayerNorm {
    /// The gain and bias `[M, 1, D]` and epsilon.
    pub fn parts(&self) -> (&Tensor, &Tensor, f64) {
        (self.gain.as_tensor(), self.bias.as_tensor(), self.eps)
    }

    /// Gain one, bias zero.
    pub fn new(
        params: &mut Params,
        name: &str,
        members: usize,
        dim: usize,
        device: &Device,
    ) -> Result<Self> {
        Ok(Self {
            gain: params.constant(format!("{name}.gain"), &[members, 1, dim], 1.0, device)?,
            bias: params.constant(format!("{name}.bias"), &[members, 1, dim], 0.0, device)?,
            eps: 1e-5,
        })
    }

    /// `x: [M, N, dim]`: one fused op on the CPU ([`crate::fused::layer_norm`]), a
    /// composition of primitive ops elsewhere.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 && x.rank() == 3 {
            return crate::fused::layer_norm(
                x,
                self.gain.as_tensor(),
                self.bias.as_tensor(),
                self.eps,
            );
        }
        self.forward_composed(x)
    }

    /// The composition of primitive ops (the reference the fused op is tested against).
    pub fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        let shape = normed.dims().to_vec();
        Ok(((normed * expand(self.gain.as_tensor(), &shape)?)?
            + expand(self.bias.as_tensor(), &shape)?)?)
    }
}

/// `M` stacked embedding tables.
#[derive(Debug, Clone)]
pub struct BatchedEmbedding {
    table: Var,
    members: usize,
    rows: usize,
    dim: usize,
}

impl BatchedEmbedding {
    /// A `[M, rows, dim]` table, `U(±1/√dim)`.
    pub fn new(
        params: &mut Params,
        name: &str,
        members: usize,
        rows: usize,
        dim: usize,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self> {
        let bound = 1.0 / (dim as f32).sqrt();
        Ok(Self {
            table: params.uniform(
                format!("{name}.table"),
                &[members, rows, dim],
                bound,
                rng,
                device,
            )?,
            members,
            rows,
            dim,
        })
    }

    /// Looks up `indices` (shared by all members, each `< rows`): `[N] → [M, N, dim]`.
    pub fn forward(&self, indices: &[u32], device: &Device) -> Result<Tensor> {
        let n = indices.len();
        let rows = self.rows as u32;
        if let Some(&bad) = indices.iter().find(|&&i| i >= rows) {
            return Err(Error::Shape {
                what: "timestep",
                expected: format!("< {} (max_episode_steps + 1)", self.rows),
                found: bad.to_string(),
            });
        }
        let mut idx = Vec::with_capacity(self.members * n);
        for m in 0..self.members as u32 {
            idx.extend(indices.iter().map(|&i| m * rows + i));
        }
        let idx = Tensor::from_vec(idx, self.members * n, device)?;
        let flat = self
            .table
            .as_tensor()
            .reshape((self.members * self.rows, self.dim))?;
        Ok(flat
            .index_select(&idx, 0)?
            .reshape((self.members, n, self.dim))?)
    }
}

/// Materialises a per-member parameter `[M, 1, D]` broadcast to `[M, N, D]`. candle's binary
/// ops take a slow element-by-element path when the broadcast axis sits between two real
/// axes (the case `M > 1`); a block copy followed by a contiguous op is several times faster.
pub fn expand(t: &Tensor, shape: &[usize]) -> Result<Tensor> {
    Ok(t.broadcast_as(shape)?.contiguous()?)
}

/// Seeded inverted dropout: zero each entry with probability `p`, scale the rest by
/// `1 / (1 − p)`. A no-op when `rng` is `None` (evaluation) or `p = 0`. On the CPU one fused
/// op whose mask is hashed from a seed drawn from `rng` ([`crate::fused::dropout`]).
pub fn dropout(x: &Tensor, p: f32, rng: Option<&mut StdRng>) -> Result<Tensor> {
    let Some(rng) = rng else {
        return Ok(x.clone());
    };
    if p <= 0.0 {
        return Ok(x.clone());
    }
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        return crate::fused::dropout(x, p, rng.random());
    }
    let keep = 1.0 / (1.0 - p);
    let mask: Vec<f32> = (0..x.elem_count())
        .map(|_| if rng.random::<f32>() < p { 0.0 } else { keep })
        .collect();
    let mask = Tensor::from_vec(mask, x.shape(), x.device())?;
    Ok((x * mask)?)
}

/// A residual connection with dropout on the branch, `x + dropout(y)` (the same mask as
/// [`dropout`] for the same `rng` state): one fused op on the CPU while training.
pub fn residual(x: &Tensor, y: &Tensor, p: f32, rng: Option<&mut StdRng>) -> Result<Tensor> {
    match rng {
        Some(rng) if p > 0.0 && x.device().is_cpu() && x.dtype() == DType::F32 => {
            crate::fused::residual_dropout(x, y, p, rng.random())
        }
        rng => Ok((x + dropout(y, p, rng)?)?),
    }
}

/// Softmax over the last axis as a composition with a backward pass.
pub fn softmax_last(x: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::ops::softmax(x, D::Minus1)?)
}

/// `softmax(logits + bias)` over the last axis, `logits: [A, R, C]`, `bias: [R, C]` shared
/// by the leading axis (an additive attention mask, no gradient): one fused op on the CPU
/// ([`crate::fused::softmax_with_bias`]), a composition elsewhere.
pub fn softmax_with_bias(logits: &Tensor, bias: &Tensor) -> Result<Tensor> {
    if logits.device().is_cpu() && logits.dtype() == DType::F32 {
        return crate::fused::softmax_with_bias(logits, bias);
    }
    let (a, r, c) = logits.dims3()?;
    softmax_last(
        &logits
            .reshape((a, r * c))?
            .broadcast_add(&bias.reshape((1, r * c))?)?
            .reshape((a, r, c))?,
    )
}

/// Copies a `[rows, cols]` slice into a `[1, rows, cols]` tensor broadcast to `M` members.
pub fn shared_input(
    data: &[f32],
    rows: usize,
    cols: usize,
    members: usize,
    device: &Device,
) -> Result<Tensor> {
    let t = Tensor::from_slice(data, (1, rows, cols), device)?;
    Ok(t.broadcast_as((members, rows, cols))?.contiguous()?)
}
