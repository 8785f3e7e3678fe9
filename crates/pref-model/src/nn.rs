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

    /// `x: [M, N, in] → [M, N, out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.matmul(self.w.as_tensor())?
            .broadcast_add(self.b.as_tensor())?)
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

    /// `x: [M, N, dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        Ok(normed
            .broadcast_mul(self.gain.as_tensor())?
            .broadcast_add(self.bias.as_tensor())?)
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

/// Seeded inverted dropout: zero each entry with probability `p`, scale the rest by
/// `1 / (1 − p)`. A no-op when `rng` is `None` (evaluation) or `p = 0`.
pub fn dropout(x: &Tensor, p: f32, rng: Option<&mut StdRng>) -> Result<Tensor> {
    let Some(rng) = rng else {
        return Ok(x.clone());
    };
    if p <= 0.0 {
        return Ok(x.clone());
    }
    let keep = 1.0 / (1.0 - p);
    let mask: Vec<f32> = (0..x.elem_count())
        .map(|_| if rng.random::<f32>() < p { 0.0 } else { keep })
        .collect();
    let mask = Tensor::from_vec(mask, x.shape(), x.device())?;
    Ok((x * mask)?)
}

/// Softmax over the last axis as a composition with a backward pass.
pub fn softmax_last(x: &Tensor) -> Result<Tensor> {
    Ok(candle_nn::ops::softmax(x, D::Minus1)?)
}

/// The device every model uses: CUDA device 0 with the `cuda` feature when one is present,
/// else the CPU.
pub fn default_device() -> Device {
    #[cfg(feature = "cuda")]
    {
        if let Ok(d) = Device::new_cuda(0) {
            return d;
        }
    }
    Device::Cpu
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
