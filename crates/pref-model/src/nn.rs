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
        gelu(&self.forward_composed(x)?)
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

/// `eˣ` by Cody–Waite range reduction and a degree-6 polynomial (Cephes' `expf`), within a
/// few ulp of libm, written without calls or branches so that loops over it vectorise;
/// exactly 0 below −87.3 (masked logits); saturates above 88.
#[inline]
pub fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding and subtracting 1.5·2²³ rounds to the nearest integer without a libm call.
    const ROUND: f32 = 12_582_912.0;
    let c = x.clamp(-87.3, 88.0);
    let n = (c * LOG2E + ROUND) - ROUND;
    let r = c - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    if x < -87.3 {
        0.0
    } else {
        y * scale
    }
}

/// `Σ v` with eight independent accumulators, so that the loop vectorises (a single running
/// sum cannot be reordered by the compiler).
#[inline]
pub fn lane_sum(v: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let mut chunks = v.chunks_exact(8);
    for c in &mut chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x;
        }
    }
    acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>()
}

/// `Σ a·b` with eight independent accumulators (see [`lane_sum`]).
#[inline]
pub fn lane_dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    acc.iter().sum::<f32>() + ra.iter().zip(rb).map(|(x, y)| x * y).sum::<f32>()
}

/// `√(2/π)`.
const GELU_C: f32 = 0.797_884_6;
/// The cubic coefficient of GELU's tanh approximation.
const GELU_A: f32 = 0.044_715;

/// `tanh` as a rational function of degree 13/6 (the approximation Eigen uses), accurate to
/// a few ulp in f32 and free of libm calls, so the loop vectorises.
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = x2 * -2.760_768_5e-16 + 2.000_188e-13;
    let p = x2 * p + -8.604_672e-11;
    let p = x2 * p + 5.122_297e-8;
    let p = x2 * p + 1.485_722_4e-5;
    let p = x2 * p + 6.372_619_3e-4;
    let p = x2 * p + 4.893_524_6e-3;
    let q = x2 * 1.198_258_4e-6 + 1.185_347_1e-4;
    let q = x2 * q + 2.268_434_6e-3;
    let q = x2 * q + 4.893_525e-3;
    x * p / q
}

fn contiguous_f32<'a>(
    s: &'a candle_core::CpuStorage,
    l: &candle_core::Layout,
    op: &str,
) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (candle_core::CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (candle_core::CpuStorage::F32(_), None) => {
            candle_core::bail!("{op}: input must be contiguous")
        }
        _ => candle_core::bail!("{op}: only f32 is supported"),
    }
}

/// GELU with the tanh approximation at one point.
#[inline]
pub fn gelu_value(v: f32) -> f32 {
    0.5 * v * (1.0 + fast_tanh(GELU_C * (v + GELU_A * v * v * v)))
}

/// The derivative of [`gelu_value`].
#[inline]
pub fn gelu_derivative(v: f32) -> f32 {
    let t = fast_tanh(GELU_C * (v + GELU_A * v * v * v));
    let dt = (1.0 - t * t) * GELU_C * (1.0 + 3.0 * GELU_A * v * v);
    0.5 * (1.0 + t) + 0.5 * v * dt
}

/// GELU (tanh approximation, as GPT-2) as one fused op with a fused backward: candle's own
/// `gelu` computes `x³` with `powf` and allocates intermediates in its backward.
struct Gelu;

impl candle_core::CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "pbrl-gelu"
    }

    fn cpu_fwd(
        &self,
        s: &candle_core::CpuStorage,
        l: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let x = contiguous_f32(s, l, self.name())?;
        let y: Vec<f32> = x.iter().map(|&v| gelu_value(v)).collect();
        Ok((candle_core::CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(arg.apply_op2_no_bwd(&grad.contiguous()?, &GeluGrad)?))
    }
}

/// `grad · GELU'(x)`.
struct GeluGrad;

impl candle_core::CustomOp2 for GeluGrad {
    fn name(&self) -> &'static str {
        "pbrl-gelu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let g = contiguous_f32(s2, l2, self.name())?;
        let out: Vec<f32> = x
            .iter()
            .zip(g)
            .map(|(&v, &g)| g * gelu_derivative(v))
            .collect();
        Ok((candle_core::CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// GELU with the tanh approximation, fused forward and backward (CPU; other devices use
/// candle's composition).
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        Ok(x.contiguous()?.apply_op1(Gelu)?)
    } else {
        Ok(x.gelu()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_libm() {
        let mut worst = 0.0f32;
        for i in -870_000..880_000 {
            let x = i as f32 / 10_000.0;
            let (a, b) = (fast_exp(x), x.exp());
            worst = worst.max((a - b).abs() / b.max(f32::MIN_POSITIVE));
        }
        assert!(worst < 5e-7, "max relative error {worst}");
        assert_eq!(fast_exp(-1e9), 0.0);
        assert_eq!(fast_exp(0.0), 1.0);
    }

    #[test]
    fn lane_sums_match_plain_sums() {
        for n in [0, 1, 7, 8, 9, 100, 257] {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let dot: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!((lane_sum(&a) - a.iter().sum::<f32>()).abs() < 1e-4);
            assert!((lane_dot(&a, &b) - dot).abs() < 1e-4);
        }
    }

    #[test]
    fn fast_tanh_matches_libm() {
        let worst = (-20_000..20_000)
            .map(|i| i as f32 / 1000.0)
            .map(|x| (fast_tanh(x) - x.tanh()).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-6, "max error {worst}");
    }

    #[test]
    fn fused_gelu_matches_candle_in_value_and_gradient() {
        let x = Var::from_tensor(
            &Tensor::from_vec(
                (-40..40).map(|i| i as f32 / 8.0).collect::<Vec<f32>>(),
                80,
                &Device::Cpu,
            )
            .unwrap(),
        )
        .unwrap();
        let ours = gelu(x.as_tensor()).unwrap();
        let theirs = x.as_tensor().gelu().unwrap();
        let d = (&ours - &theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-5, "forward differs by {d}");
        let w = Tensor::from_vec(
            (0..80).map(|i| (i as f32).sin()).collect::<Vec<f32>>(),
            80,
            &Device::Cpu,
        )
        .unwrap();
        let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (theirs * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let (a, b) = (
            g1.get(x.as_tensor()).unwrap(),
            g2.get(x.as_tensor()).unwrap(),
        );
        let d = (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-4, "gradient differs by {d}");
    }
}
