//! Fused CPU ops with a backward pass, on the shared kernels of `nn-kernels`.
//!
//! candle's autograd runs every elementwise op as a fresh allocation and every broadcast
//! through a general strided loop; at the reward models' sizes that costs more than the
//! matrix products. The ops here do a whole sub-network (or a whole normalisation) in one
//! forward and one backward kernel and keep their buffers between steps:
//!
//! - [`stacked_mlp`]: `M` ReLU MLPs, forward and backward by `nn_kernels::StackedMlp`, the
//!   same kernels IQL trains on, with workspaces recycled across steps;
//! - [`layer_norm`]: `M` stacked layer norms over the last axis, gain and bias included;
//! - [`linear`]: `M` stacked affine layers, the bias folded into the product;
//! - [`linear_gelu`]: the same with GELU fused in (a transformer's feed-forward layer);
//! - [`residual_dropout`]: `x + dropout(y)`, a residual connection;
//! - [`dropout`]: inverted dropout with a hashed mask regenerated in the backward pass;
//! - [`attention`]: multi-head self-attention over short segments with masks and dropout;
//! - [`transformer_block`]: a whole GPT-2 pre-LN block (the ops above chained on kept
//!   buffers, one graph node), optionally computing only some tokens' outputs
//!   ([`KeepRows`]);
//! - [`softmax_with_bias`]: softmax over the last axis of `logits + bias` with a bias shared
//!   by the leading axis (attention masks).
//!
//! Each is checked against the composed candle ops and against finite differences in the
//! tests below. On other devices the callers use the compositions.

use std::borrow::Cow;
use std::sync::{Arc, Mutex};

mod block;
pub use block::{transformer_block, BlockPool, BlockShape};

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use nn_kernels::{MlpShape, MlpWorkspace, StackedMlp, Transpose};

use crate::error::Result;
use crate::nn::{fast_exp, lane_dot, lane_sum};

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => candle_core::bail!("{op}: input must be contiguous"),
        _ => candle_core::bail!("{op}: only f32 is supported"),
    }
}

/// Workspaces of one network shape, reused by successive calls (one per batch size seen
/// recently; a handful at most).
#[derive(Debug, Default)]
pub struct WorkspacePool {
    free: Mutex<Vec<MlpWorkspace>>,
}

impl WorkspacePool {
    const KEEP: usize = 4;

    fn take(&self, net: &StackedMlp, rows: usize) -> MlpWorkspace {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        match free.iter().position(|w| w.batch() == rows) {
            Some(i) => free.swap_remove(i),
            None => MlpWorkspace::new(net, rows),
        }
    }

    fn give(&self, ws: MlpWorkspace) {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        if free.len() >= Self::KEEP {
            free.remove(0);
        }
        free.push(ws);
    }
}

/// The stack an MLP op runs: its shape, member count and threads.
#[derive(Clone)]
struct MlpStack {
    shape: MlpShape,
    members: usize,
    threads: usize,
}

impl MlpStack {
    fn net(&self, params: &[f32], input_group: usize) -> candle_core::Result<StackedMlp> {
        StackedMlp::from_params(
            self.shape.clone(),
            self.members,
            input_group,
            params.to_vec(),
        )
        .map_err(|e| candle_core::Error::Msg(format!("stacked MLP: {e}")))
    }

    /// Members sharing one input block: all of them for `[1, N, in]`, one for `[M, N, in]`.
    fn input_group(&self, x: &Layout) -> candle_core::Result<usize> {
        match x.dims() {
            [1, _, i] if *i == self.shape.input => Ok(self.members),
            [g, _, i] if *g == self.members && *i == self.shape.input => Ok(1),
            d => candle_core::bail!(
                "stacked MLP: input must be [1 or {}, N, {}], found {d:?}",
                self.members,
                self.shape.input
            ),
        }
    }
}

/// One forward call, keeping its activations for the backward pass.
struct MlpCall {
    stack: MlpStack,
    pool: Arc<WorkspacePool>,
    saved: Arc<Mutex<Option<MlpWorkspace>>>,
}

impl Drop for MlpCall {
    fn drop(&mut self) {
        let saved = self.saved.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(ws) = saved {
            self.pool.give(ws);
        }
    }
}

impl CustomOp2 for MlpCall {
    fn name(&self) -> &'static str {
        "pbrl-stacked-mlp"
    }

    fn cpu_fwd(
        &self,
        ps: &CpuStorage,
        pl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let group = self.stack.input_group(xl)?;
        let net = self.stack.net(f32_slice(ps, pl, self.name())?, group)?;
        let rows = xl.dims()[1];
        let mut ws = self.pool.take(&net, rows);
        net.forward_threads(f32_slice(xs, xl, self.name())?, &mut ws, self.stack.threads);
        let out = ws.output(&net).to_vec();
        let previous = self
            .saved
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .replace(ws);
        if let Some(old) = previous {
            self.pool.give(old);
        }
        let shape = Shape::from((self.stack.members, rows, self.stack.shape.output));
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        params: &Tensor,
        x: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let op = MlpGrad {
            stack: self.stack.clone(),
            saved: self.saved.clone(),
        };
        let g = params.apply_op3_no_bwd(x, &grad.contiguous()?, &op)?;
        Ok((Some(g), None))
    }
}

/// The parameter gradient of an [`MlpCall`], from the activations it saved.
struct MlpGrad {
    stack: MlpStack,
    saved: Arc<Mutex<Option<MlpWorkspace>>>,
}

impl CustomOp3 for MlpGrad {
    fn name(&self) -> &'static str {
        "pbrl-stacked-mlp-grad"
    }

    fn cpu_fwd(
        &self,
        ps: &CpuStorage,
        pl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let net = self
            .stack
            .net(f32_slice(ps, pl, self.name())?, self.stack.input_group(xl)?)?;
        let mut saved = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let Some(ws) = saved.as_mut() else {
            candle_core::bail!("stacked MLP: backward without a forward pass");
        };
        let mut grads = vec![0.0; net.params().len()];
        net.backward_threads(
            f32_slice(xs, xl, self.name())?,
            ws,
            f32_slice(gs, gl, self.name())?,
            &mut grads,
            self.stack.threads,
        );
        Ok((CpuStorage::F32(grads), pl.shape().clone()))
    }
}

/// `M` ReLU MLPs of `shape` (linear output) applied to `x: [1 or M, N, in]` (shared or
/// per-member inputs), parameters `params: [M, P]` in `StackedMlp`'s layout (per member, per
/// layer: weight `[in, out]` row-major, then bias). Returns `[M, N, out]`; the backward pass
/// gives the parameters' gradient (inputs get none: they are data). Buffers come from
/// `pool` and return to it when the graph is dropped. CPU, f32.
pub fn stacked_mlp(
    params: &Tensor,
    x: &Tensor,
    shape: &MlpShape,
    pool: &Arc<WorkspacePool>,
    threads: usize,
) -> Result<Tensor> {
    let members = params.dim(0)?;
    let call = MlpCall {
        stack: MlpStack {
            shape: shape.clone(),
            members,
            threads: threads.max(1),
        },
        pool: pool.clone(),
        saved: Arc::default(),
    };
    Ok(params.contiguous()?.apply_op2(&x.contiguous()?, call)?)
}

/// `M` stacked layer norms: `x: [M, N, D]`, `gain`, `bias: [M, 1, D]`.
struct LayerNormOp {
    eps: f32,
}

/// Dimensions `(M, N, D)` of `x` and a check that `gain`/`bias` are `[M, 1, D]`.
fn ln_dims(x: &Layout, g: &Layout, b: &Layout) -> candle_core::Result<(usize, usize, usize)> {
    let [m, n, d] = *x.dims() else {
        candle_core::bail!("layer norm: x must be [M, N, D], found {:?}", x.dims())
    };
    for (what, l) in [("gain", g), ("bias", b)] {
        if l.dims() != [m, 1, d] {
            candle_core::bail!(
                "layer norm: {what} must be [{m}, 1, {d}], found {:?}",
                l.dims()
            );
        }
    }
    Ok((m, n, d))
}

/// Row statistics `(mean, 1/σ)` of `row`.
#[inline]
fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let d = row.len() as f32;
    let mean = lane_sum(row) / d;
    let mut acc = [0.0f32; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += (v - mean) * (v - mean);
        }
    }
    let tail: f32 = chunks
        .remainder()
        .iter()
        .map(|v| (v - mean) * (v - mean))
        .sum();
    let var = (acc.iter().sum::<f32>() + tail) / d;
    (mean, 1.0 / (var + eps).sqrt())
}

/// The largest entry of `row` (`−∞` when empty), with eight lanes so that it vectorises.
#[inline]
fn lane_max(row: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 8];
    let mut chunks = row.chunks_exact(8);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a = if v > *a { v } else { *a };
        }
    }
    let m = acc.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    chunks.remainder().iter().fold(m, |a, &b| a.max(b))
}

/// Softmax of `row` in place (the one softmax of the fused ops).
#[inline]
fn softmax_in_place(row: &mut [f32]) {
    let max = lane_max(row);
    for v in row.iter_mut() {
        *v = fast_exp(*v - max);
    }
    let inv = 1.0 / lane_sum(row);
    for v in row.iter_mut() {
        *v *= inv;
    }
}

/// Layer norm of every row of `x` (rows of `gain.len()`) into `y`, gain and bias applied.
fn ln_rows(x: &[f32], gain: &[f32], bias: &[f32], eps: f32, y: &mut [f32]) {
    let d = gain.len();
    for (xr, yr) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)) {
        let (mean, inv) = row_stats(xr, eps);
        for i in 0..d {
            yr[i] = (xr[i] - mean) * inv * gain[i] + bias[i];
        }
    }
}

/// The backward pass of [`ln_rows`] for output gradient `dy`: adds `∂x` into `dx` and the
/// gain's and bias's gradients into `dgain`, `dbias`.
fn ln_rows_backward(
    x: &[f32],
    gain: &[f32],
    dy: &[f32],
    eps: f32,
    dx: &mut [f32],
    dgain: &mut [f32],
    dbias: &mut [f32],
) {
    let d = gain.len();
    let mut xhat = vec![0.0f32; d];
    let mut dxhat = vec![0.0f32; d];
    for ((xr, dyr), dxr) in x
        .chunks_exact(d)
        .zip(dy.chunks_exact(d))
        .zip(dx.chunks_exact_mut(d))
    {
        let (mean, inv) = row_stats(xr, eps);
        for i in 0..d {
            xhat[i] = (xr[i] - mean) * inv;
            dxhat[i] = dyr[i] * gain[i];
            dgain[i] += dyr[i] * xhat[i];
            dbias[i] += dyr[i];
        }
        let s1 = lane_sum(&dxhat) / d as f32;
        let s2 = lane_dot(&dxhat, &xhat) / d as f32;
        for i in 0..d {
            dxr[i] += inv * (dxhat[i] - s1 - xhat[i] * s2);
        }
    }
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "pbrl-layer-norm"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (m, n, d) = ln_dims(xl, gl, bl)?;
        let x = f32_slice(xs, xl, self.name())?;
        let (gain, bias) = (
            f32_slice(gs, gl, self.name())?,
            f32_slice(bs, bl, self.name())?,
        );
        let mut y = vec![0.0f32; x.len()];
        for k in 0..m {
            let (g, b) = (&gain[k * d..(k + 1) * d], &bias[k * d..(k + 1) * d]);
            let block = k * n * d..(k + 1) * n * d;
            ln_rows(&x[block.clone()], g, b, self.eps, &mut y[block]);
        }
        Ok((CpuStorage::F32(y), xl.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gain: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let all =
            x.apply_op3_no_bwd(gain, &grad.contiguous()?, &LayerNormGrad { eps: self.eps })?;
        let n = x.dim(1)?;
        let dx = all.narrow(1, 0, n)?;
        let dg = all.narrow(1, n, 1)?;
        let db = all.narrow(1, n + 1, 1)?;
        Ok((Some(dx), Some(dg), Some(db)))
    }
}

/// The three gradients of [`LayerNormOp`] stacked as `[M, N + 2, D]`: rows `0..N` are
/// `∂x`, row `N` is `∂gain`, row `N + 1` is `∂bias`.
struct LayerNormGrad {
    eps: f32,
}

impl CustomOp3 for LayerNormGrad {
    fn name(&self) -> &'static str {
        "pbrl-layer-norm-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
        ds: &CpuStorage,
        dl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (m, n, d) = ln_dims(xl, gl, gl)?;
        if dl.dims() != xl.dims() {
            candle_core::bail!("layer norm grad: gradient shape {:?}", dl.dims());
        }
        let x = f32_slice(xs, xl, self.name())?;
        let gain = f32_slice(gs, gl, self.name())?;
        let dy = f32_slice(ds, dl, self.name())?;
        let mut out = vec![0.0f32; m * (n + 2) * d];
        for k in 0..m {
            let g = &gain[k * d..(k + 1) * d];
            let (rows, params) = out[k * (n + 2) * d..(k + 1) * (n + 2) * d].split_at_mut(n * d);
            let (dg, db) = params.split_at_mut(d);
            let block = k * n * d..(k + 1) * n * d;
            ln_rows_backward(&x[block.clone()], g, &dy[block], self.eps, rows, dg, db);
        }
        Ok((CpuStorage::F32(out), Shape::from((m, n + 2, d))))
    }
}

/// `M` stacked layer norms over the last axis of `x: [M, N, D]` with `gain`, `bias`:
/// `[M, 1, D]`, as one op with a fused backward (CPU, f32).
pub fn layer_norm(x: &Tensor, gain: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    Ok(x.contiguous()?.apply_op3(
        &gain.contiguous()?,
        &bias.contiguous()?,
        LayerNormOp { eps: eps as f32 },
    )?)
}

/// Softmax over the last axis of `logits + bias`, `logits: [A, R, C]`, `bias: [R, C]` shared
/// by every `a` (an attention mask); the bias gets no gradient.
struct SoftmaxBias;

fn softmax_dims(x: &Layout, b: &Layout) -> candle_core::Result<(usize, usize, usize)> {
    let [a, r, c] = *x.dims() else {
        candle_core::bail!("softmax: logits must be [A, R, C], found {:?}", x.dims())
    };
    if b.dims() != [r, c] {
        candle_core::bail!("softmax: bias must be [{r}, {c}], found {:?}", b.dims());
    }
    Ok((a, r, c))
}

impl CustomOp2 for SoftmaxBias {
    fn name(&self) -> &'static str {
        "pbrl-softmax-bias"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (_, r, c) = softmax_dims(xl, bl)?;
        let x = f32_slice(xs, xl, self.name())?;
        let bias = f32_slice(bs, bl, self.name())?;
        let mut y = vec![0.0f32; x.len()];
        for (xa, ya) in x.chunks_exact(r * c).zip(y.chunks_exact_mut(r * c)) {
            for ((xr, br), yr) in xa
                .chunks_exact(c)
                .zip(bias.chunks_exact(c))
                .zip(ya.chunks_exact_mut(c))
            {
                for i in 0..c {
                    yr[i] = xr[i] + br[i];
                }
                softmax_in_place(yr);
            }
        }
        Ok((CpuStorage::F32(y), xl.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((
            Some(res.apply_op2_no_bwd(&grad.contiguous()?, &SoftmaxGrad)?),
            None,
        ))
    }
}

/// `y ∘ (g − Σ g∘y)` row by row.
struct SoftmaxGrad;

impl CustomOp2 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        "pbrl-softmax-grad"
    }

    fn cpu_fwd(
        &self,
        ys: &CpuStorage,
        yl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let y = f32_slice(ys, yl, self.name())?;
        let g = f32_slice(gs, gl, self.name())?;
        let c = *yl.dims().last().unwrap_or(&1);
        let mut out = vec![0.0f32; y.len()];
        for ((yr, gr), or) in y
            .chunks_exact(c)
            .zip(g.chunks_exact(c))
            .zip(out.chunks_exact_mut(c))
        {
            let dot = lane_dot(yr, gr);
            for i in 0..c {
                or[i] = yr[i] * (gr[i] - dot);
            }
        }
        Ok((CpuStorage::F32(out), yl.shape().clone()))
    }
}

/// `softmax(logits + bias)` over the last axis, `logits: [A, R, C]`, `bias: [R, C]` (no
/// gradient), one op with a fused backward (CPU, f32).
pub fn softmax_with_bias(logits: &Tensor, bias: &Tensor) -> Result<Tensor> {
    Ok(logits
        .contiguous()?
        .apply_op2(&bias.contiguous()?, SoftmaxBias)?)
}

/// Threads for one product of `flops` multiply-adds: both of rayon's when the product is
/// large enough to amortise the split, else one.
fn gemm_threads(flops: usize) -> usize {
    if flops >= 1 << 22 {
        rayon::current_num_threads().max(1)
    } else {
        1
    }
}

/// `y = x·W + b` for one layer: `x: [N, in]`, `W: [in, out]`, `b: [out]`, `y: [N, out]`
/// overwritten (the bias folded into the product).
fn affine(x: &[f32], w: &[f32], b: &[f32], y: &mut [f32]) {
    let o = b.len();
    let (i, n) = (w.len() / o, y.len() / o);
    for row in y.chunks_exact_mut(o) {
        row.copy_from_slice(b);
    }
    nn_kernels::matmul_threads(
        y,
        x,
        Transpose::No,
        w,
        Transpose::No,
        n,
        i,
        o,
        true,
        gemm_threads(n * i * o),
    );
}

/// `∂x = ∂y·Wᵀ` of [`affine`] with `out` outputs, into `dx: [N, in]` (overwritten).
fn affine_grad_input(dy: &[f32], w: &[f32], out: usize, dx: &mut [f32]) {
    let (i, n) = (w.len() / out, dy.len() / out);
    nn_kernels::matmul_threads(
        dx,
        dy,
        Transpose::No,
        w,
        Transpose::Yes,
        n,
        out,
        i,
        false,
        gemm_threads(n * i * out),
    );
}

/// `∂W = xᵀ·∂y` (overwritten) and `∂b = Σ_rows ∂y` (added) of [`affine`].
fn affine_grad_params(x: &[f32], dy: &[f32], dw: &mut [f32], db: &mut [f32]) {
    let o = db.len();
    let (i, n) = (dw.len() / o, dy.len() / o);
    nn_kernels::matmul_threads(
        dw,
        x,
        Transpose::Yes,
        dy,
        Transpose::No,
        i,
        n,
        o,
        false,
        gemm_threads(n * i * o),
    );
    for row in dy.chunks_exact(o) {
        for (s, &v) in db.iter_mut().zip(row) {
            *s += v;
        }
    }
}

/// Checks `x: [M, N, in]`, `w: [M, in, out]` and returns `(M, N, in, out)`.
fn linear_dims(x: &Layout, w: &Layout) -> candle_core::Result<(usize, usize, usize, usize)> {
    let (&[m, n, i], &[wm, wi, o]) = (x.dims(), w.dims()) else {
        candle_core::bail!(
            "linear: x must be [M, N, in] and w [M, in, out], found {:?} and {:?}",
            x.dims(),
            w.dims()
        )
    };
    if (wm, wi) != (m, i) {
        candle_core::bail!("linear: x {:?} does not fit w {:?}", x.dims(), w.dims());
    }
    Ok((m, n, i, o))
}

/// `y = x·W + b` for `M` stacked layers: `x: [M, N, in]`, `W: [M, in, out]`, `b: [M, 1, out]`.
struct LinearOp;

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        "pbrl-linear"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (m, n, i, o) = linear_dims(xl, wl)?;
        if bl.dims() != [m, 1, o] {
            candle_core::bail!("linear: bias must be [{m}, 1, {o}], found {:?}", bl.dims());
        }
        let x = f32_slice(xs, xl, self.name())?;
        let w = f32_slice(ws, wl, self.name())?;
        let b = f32_slice(bs, bl, self.name())?;
        let mut y = vec![0.0f32; m * n * o];
        for k in 0..m {
            affine(
                &x[k * n * i..(k + 1) * n * i],
                &w[k * i * o..(k + 1) * i * o],
                &b[k * o..(k + 1) * o],
                &mut y[k * n * o..(k + 1) * n * o],
            );
        }
        Ok((CpuStorage::F32(y), Shape::from((m, n, o))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let dx = grad.apply_op2_no_bwd(w, &LinearGradInput)?;
        let dwb = x.apply_op2_no_bwd(&grad, &LinearGradParams)?;
        let i = x.dim(2)?;
        Ok((
            Some(dx),
            Some(dwb.narrow(1, 0, i)?),
            Some(dwb.narrow(1, i, 1)?),
        ))
    }
}

/// `∂x = ∂y·Wᵀ`.
struct LinearGradInput;

impl CustomOp2 for LinearGradInput {
    fn name(&self) -> &'static str {
        "pbrl-linear-grad-input"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (&[m, n, o], &[_, i, _]) = (gl.dims(), wl.dims()) else {
            candle_core::bail!(
                "linear grad: unexpected shapes {:?}, {:?}",
                gl.dims(),
                wl.dims()
            )
        };
        let g = f32_slice(gs, gl, self.name())?;
        let w = f32_slice(ws, wl, self.name())?;
        let mut dx = vec![0.0f32; m * n * i];
        for k in 0..m {
            affine_grad_input(
                &g[k * n * o..(k + 1) * n * o],
                &w[k * i * o..(k + 1) * i * o],
                o,
                &mut dx[k * n * i..(k + 1) * n * i],
            );
        }
        Ok((CpuStorage::F32(dx), Shape::from((m, n, i))))
    }
}

/// `∂W = xᵀ·∂y` and `∂b = Σ_rows ∂y`, stacked as `[M, in + 1, out]`.
struct LinearGradParams;

impl CustomOp2 for LinearGradParams {
    fn name(&self) -> &'static str {
        "pbrl-linear-grad-params"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (&[m, n, i], &[_, _, o]) = (xl.dims(), gl.dims()) else {
            candle_core::bail!(
                "linear grad: unexpected shapes {:?}, {:?}",
                xl.dims(),
                gl.dims()
            )
        };
        let x = f32_slice(xs, xl, self.name())?;
        let g = f32_slice(gs, gl, self.name())?;
        let mut out = vec![0.0f32; m * (i + 1) * o];
        for k in 0..m {
            let (dw, db) = out[k * (i + 1) * o..(k + 1) * (i + 1) * o].split_at_mut(i * o);
            affine_grad_params(
                &x[k * n * i..(k + 1) * n * i],
                &g[k * n * o..(k + 1) * n * o],
                dw,
                db,
            );
        }
        Ok((CpuStorage::F32(out), Shape::from((m, i + 1, o))))
    }
}

/// `M` stacked affine layers `y = x·W + b` (`x: [M, N, in]`, `W: [M, in, out]`,
/// `b: [M, 1, out]`) as one op whose backward computes `∂x`, `∂W` and `∂b` with two
/// products and a row sum, on the shared gemm kernels (CPU, f32).
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    Ok(x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, LinearOp)?)
}

/// `GELU(x·W + b)` for `M` stacked layers: the linear op with the activation fused in; the
/// pre-activations are kept for the backward pass (recomputing them would cost a product).
struct LinearGelu {
    saved: Arc<Mutex<Option<Vec<f32>>>>,
}

impl CustomOp3 for LinearGelu {
    fn name(&self) -> &'static str {
        "pbrl-linear-gelu"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (pre, shape) = match LinearOp.cpu_fwd(xs, xl, ws, wl, bs, bl)? {
            (CpuStorage::F32(v), shape) => (v, shape),
            _ => candle_core::bail!("linear gelu: only f32 is supported"),
        };
        let out: Vec<f32> = pre.iter().map(|&v| crate::nn::gelu_value(v)).collect();
        *self.saved.lock().unwrap_or_else(|e| e.into_inner()) = Some(pre);
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d_pre = grad.contiguous()?.apply_op1_no_bwd(&GeluFromSaved {
            saved: self.saved.clone(),
        })?;
        let dx = d_pre.apply_op2_no_bwd(w, &LinearGradInput)?;
        let dwb = x.apply_op2_no_bwd(&d_pre, &LinearGradParams)?;
        let i = x.dim(2)?;
        Ok((
            Some(dx),
            Some(dwb.narrow(1, 0, i)?),
            Some(dwb.narrow(1, i, 1)?),
        ))
    }
}

/// `∂y · GELU'(pre)` with the pre-activations a [`LinearGelu`] saved.
struct GeluFromSaved {
    saved: Arc<Mutex<Option<Vec<f32>>>>,
}

impl candle_core::CustomOp1 for GeluFromSaved {
    fn name(&self) -> &'static str {
        "pbrl-linear-gelu-grad"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = f32_slice(s, l, self.name())?;
        let saved = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let Some(pre) = saved.as_ref().filter(|p| p.len() == g.len()) else {
            candle_core::bail!("linear gelu: backward without its forward pass");
        };
        let out: Vec<f32> = g
            .iter()
            .zip(pre)
            .map(|(&g, &v)| g * crate::nn::gelu_derivative(v))
            .collect();
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }
}

/// `GELU(x·W + b)` for `M` stacked layers as one op (the tanh approximation, as GPT-2),
/// with the linear op's backward (CPU, f32).
pub fn linear_gelu(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    Ok(x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        LinearGelu {
            saved: Arc::default(),
        },
    )?)
}

/// `x + dropout(y)` as one op: the residual connection of a transformer block.
struct ResidualDropout(Dropout);

impl CustomOp2 for ResidualDropout {
    fn name(&self) -> &'static str {
        "pbrl-residual-dropout"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ys: &CpuStorage,
        yl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        if xl.dims() != yl.dims() {
            candle_core::bail!("residual: {:?} and {:?} differ", xl.dims(), yl.dims());
        }
        let x = f32_slice(xs, xl, self.name())?;
        let y = f32_slice(ys, yl, self.name())?;
        let out: Vec<f32> = x
            .iter()
            .zip(y)
            .enumerate()
            .map(|(i, (&a, &b))| a + b * self.0.factor(i))
            .collect();
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _y: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let same = Dropout::new_like(&self.0);
        Ok((
            Some(grad.clone()),
            Some(grad.contiguous()?.apply_op1_no_bwd(&same)?),
        ))
    }
}

/// `x + dropout(y)` with probability `p` and the mask of [`dropout`] for `seed`, as one op
/// (CPU, f32).
pub fn residual_dropout(x: &Tensor, y: &Tensor, p: f32, seed: u64) -> Result<Tensor> {
    Ok(x.contiguous()?
        .apply_op2(&y.contiguous()?, ResidualDropout(Dropout::new(p, seed)))?)
}

/// Inverted dropout whose mask is a counter-based hash of `(seed, index)`: the forward and
/// the backward regenerate the same mask, so none is stored or allocated.
struct Dropout {
    /// Drop when the 32-bit hash falls below this.
    threshold: u32,
    scale: f32,
    seed: u64,
}

impl Dropout {
    fn new_like(other: &Dropout) -> Self {
        Self {
            threshold: other.threshold,
            scale: other.scale,
            seed: other.seed,
        }
    }

    fn new(p: f32, seed: u64) -> Self {
        Self {
            threshold: (f64::from(p) * 4_294_967_296.0).min(u32::MAX as f64) as u32,
            scale: 1.0 / (1.0 - p),
            seed,
        }
    }

    /// A 32-bit hash of `(seed, i)` (murmur3's finaliser of `i·φ ⊕ seed`), in 32-bit
    /// arithmetic so that loops over it vectorise.
    #[inline]
    fn factor(&self, i: usize) -> f32 {
        let mut z = (i as u32).wrapping_mul(0x9E37_79B1) ^ (self.seed as u32);
        z = z.wrapping_add((self.seed >> 32) as u32);
        z ^= z >> 16;
        z = z.wrapping_mul(0x85EB_CA6B);
        z ^= z >> 13;
        z = z.wrapping_mul(0xC2B2_AE35);
        z ^= z >> 16;
        if z < self.threshold {
            0.0
        } else {
            self.scale
        }
    }

    fn apply(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(i, &v)| v * self.factor(i))
            .collect()
    }
}

impl candle_core::CustomOp1 for Dropout {
    fn name(&self) -> &'static str {
        "pbrl-dropout"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        Ok((CpuStorage::F32(self.apply(x)), l.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(
            grad.contiguous()?
                .apply_op1_no_bwd(&Dropout::new_like(self))?,
        ))
    }
}

/// Inverted dropout with probability `p` (`0 < p < 1`) and a mask determined by `seed`
/// (CPU, f32): one pass forward, one pass backward, no mask tensor.
pub fn dropout(x: &Tensor, p: f32, seed: u64) -> Result<Tensor> {
    Ok(x.contiguous()?.apply_op1(Dropout::new(p, seed))?)
}

/// The tokens whose output an attention op or a block computes: every `stride`-th one from `offset` (the
/// whole sequence with stride 1). A model that reads only some tokens of its last block
/// (the Preference Transformer reads the second token of every step) skips the output
/// projection and feed-forward of the others; keys and values still come from every token.
/// The kept outputs and every gradient equal the full block's, dropout masks included.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeepRows {
    /// Distance between kept tokens (dividing the segment length).
    pub stride: usize,
    /// Position of the first kept token (below `stride`).
    pub offset: usize,
}

impl KeepRows {
    /// Every token.
    pub const ALL: KeepRows = KeepRows {
        stride: 1,
        offset: 0,
    };

    /// The row of the full `[M·N, ·]` layout that kept row `r` is (kept rows of all members
    /// in order, `N` a multiple of the stride).
    fn full_row(&self, r: usize) -> usize {
        r * self.stride + self.offset
    }

    /// The kept items of `rows` (one segment's or one layout's rows, in order).
    fn select<I: Iterator>(&self, rows: I) -> std::iter::StepBy<std::iter::Skip<I>> {
        rows.skip(self.offset).step_by(self.stride)
    }

    /// The kept rows of `v: [M·N, width]`, borrowed when every row is kept.
    fn gather<'a>(&self, v: &'a [f32], width: usize) -> Cow<'a, [f32]> {
        if *self == Self::ALL {
            return Cow::Borrowed(v);
        }
        let rows = v.len() / width / self.stride;
        let mut out = Vec::with_capacity(rows * width);
        for r in 0..rows {
            let f = self.full_row(r);
            out.extend_from_slice(&v[f * width..(f + 1) * width]);
        }
        Cow::Owned(out)
    }

    /// The full `[M·N, width]` array with kept rows from `kept` and zeros elsewhere.
    fn scatter(&self, kept: Vec<f32>, width: usize) -> Vec<f32> {
        if *self == Self::ALL {
            return kept;
        }
        let mut out = vec![0.0f32; kept.len() * self.stride];
        for (r, row) in kept.chunks_exact(width).enumerate() {
            let f = self.full_row(r);
            out[f * width..(f + 1) * width].copy_from_slice(row);
        }
        out
    }
}

/// Multi-head self-attention over short sequences, one op: `qkv: [M, B·L, 3E]` (queries,
/// keys, values side by side, heads `H` of width `E / H` inside each), an additive bias
/// `[B·L, L]` (causal and padding masks), dropout `p` on the attention weights with a
/// hashed mask, and the output `[M, B·L, E]`. The backward recomputes the attention weights
/// from `qkv` (cheap next to the projections) instead of storing them.
struct Attention {
    heads: usize,
    len: usize,
    /// The query tokens computed (the rows of the output).
    queries: KeepRows,
    /// Dropout on the attention weights (`None`: off).
    dropout: Option<Dropout>,
}

impl Attention {
    fn dims(&self, qkv: &Layout, bias: &Layout) -> candle_core::Result<(usize, usize, usize)> {
        let &[m, rows, e3] = qkv.dims() else {
            candle_core::bail!(
                "attention: qkv must be [M, B·L, 3E], found {:?}",
                qkv.dims()
            )
        };
        let (l, e) = (self.len, e3 / 3);
        if e3 % 3 != 0 || e % self.heads != 0 || l == 0 || rows % l != 0 {
            candle_core::bail!(
                "attention: qkv {:?} does not split into {} heads over segments of {l}",
                qkv.dims(),
                self.heads
            );
        }
        if bias.dims() != [rows, l] {
            candle_core::bail!(
                "attention: bias must be [{rows}, {l}], found {:?}",
                bias.dims()
            );
        }
        Ok((m, rows / l, e))
    }

    /// Query rows per segment.
    fn kept_len(&self) -> usize {
        self.len / self.queries.stride
    }

    /// Copies head `h`'s block of part `part` (0 q, 1 k, 2 v) out of one segment's
    /// `[L, 3E]` rows: the query rows for the queries, every row for keys and values.
    fn gather(&self, seg: &[f32], part: usize, h: usize, dh: usize, e: usize, out: &mut [f32]) {
        let rows = seg.chunks_exact(3 * e);
        let rows = if part == 0 {
            self.queries.select(rows)
        } else {
            KeepRows::ALL.select(rows)
        };
        for (row, o) in rows.zip(out.chunks_exact_mut(dh)) {
            o.copy_from_slice(&row[part * e + h * dh..part * e + (h + 1) * dh]);
        }
    }

    /// Attention weights `P = softmax(Q Kᵀ / √dh + bias)` of one segment and head, `[Lq, L]`
    /// (the query rows).
    fn weights(&self, q: &[f32], k: &[f32], bias: &[f32], dh: usize, p: &mut [f32]) {
        let (l, lq) = (self.len, self.kept_len());
        nn_kernels::matmul(p, q, Transpose::No, k, Transpose::Yes, lq, dh, l, false);
        let scale = 1.0 / (dh as f32).sqrt();
        let bias = self.queries.select(bias.chunks_exact(l));
        for (row, b) in p.chunks_exact_mut(l).zip(bias) {
            for (v, &bv) in row.iter_mut().zip(b) {
                *v = *v * scale + bv;
            }
            softmax_in_place(row);
        }
    }

    /// Index of attention weight `(member, segment, head, i, j)` for the dropout hash.
    fn weight_index(&self, m: usize, s: usize, h: usize, segments: usize) -> usize {
        ((m * segments + s) * self.heads + h) * self.len * self.len
    }

    /// The attention output `ctx: [M·segments·Lq, E]` (the query rows) of
    /// `qkv: [M·segments·L, 3E]`.
    fn forward_into(&self, qkv: &[f32], bias: &[f32], segments: usize, e: usize, ctx: &mut [f32]) {
        use rayon::prelude::*;
        let (l, lq, dh) = (self.len, self.kept_len(), e / self.heads);
        ctx.par_chunks_mut(lq * e)
            .enumerate()
            .for_each(|(job, out)| {
                let (mi, s) = (job / segments, job % segments);
                let seg = &qkv[job * l * 3 * e..(job + 1) * l * 3 * e];
                let b = &bias[s * l * l..(s + 1) * l * l];
                let (mut q, mut k, mut v) =
                    (vec![0.0; lq * dh], vec![0.0; l * dh], vec![0.0; l * dh]);
                let (mut p, mut o) = (vec![0.0; lq * l], vec![0.0; lq * dh]);
                for h in 0..self.heads {
                    self.gather(seg, 0, h, dh, e, &mut q);
                    self.gather(seg, 1, h, dh, e, &mut k);
                    self.gather(seg, 2, h, dh, e, &mut v);
                    self.weights(&q, &k, b, dh, &mut p);
                    self.drop(&mut p, self.weight_index(mi, s, h, segments));
                    nn_kernels::matmul(
                        &mut o,
                        &p,
                        Transpose::No,
                        &v,
                        Transpose::No,
                        lq,
                        l,
                        dh,
                        false,
                    );
                    for (row, src) in out.chunks_exact_mut(e).zip(o.chunks_exact(dh)) {
                        row[h * dh..(h + 1) * dh].copy_from_slice(src);
                    }
                }
            });
    }

    /// `∂qkv` of [`Attention::forward_into`] given `∂ctx` (the query rows), into `dqkv`
    /// zeroed by the caller (the rows of queries not computed stay zero).
    fn backward_into(
        &self,
        qkv: &[f32],
        bias: &[f32],
        g: &[f32],
        segments: usize,
        e: usize,
        dqkv: &mut [f32],
    ) {
        use rayon::prelude::*;
        let (l, lq, dh) = (self.len, self.kept_len(), e / self.heads);
        let scale = 1.0 / (dh as f32).sqrt();
        dqkv.par_chunks_mut(l * 3 * e)
            .enumerate()
            .for_each(|(job, out)| {
                let (mi, s) = (job / segments, job % segments);
                let seg = &qkv[job * l * 3 * e..(job + 1) * l * 3 * e];
                let gseg = &g[job * lq * e..(job + 1) * lq * e];
                let b = &bias[s * l * l..(s + 1) * l * l];
                let (query_rows, all_rows) = (|| vec![0.0f32; lq * dh], || vec![0.0f32; l * dh]);
                let (mut q, mut go, mut dq) = (query_rows(), query_rows(), query_rows());
                let (mut k, mut v, mut dk, mut dv) =
                    (all_rows(), all_rows(), all_rows(), all_rows());
                let (mut p, mut pd, mut dp) =
                    (vec![0.0; lq * l], vec![0.0; lq * l], vec![0.0; lq * l]);
                for h in 0..self.heads {
                    self.gather(seg, 0, h, dh, e, &mut q);
                    self.gather(seg, 1, h, dh, e, &mut k);
                    self.gather(seg, 2, h, dh, e, &mut v);
                    for (row, o) in gseg.chunks_exact(e).zip(go.chunks_exact_mut(dh)) {
                        o.copy_from_slice(&row[h * dh..(h + 1) * dh]);
                    }
                    self.weights(&q, &k, b, dh, &mut p);
                    pd.copy_from_slice(&p);
                    let base = self.weight_index(mi, s, h, segments);
                    self.drop(&mut pd, base);
                    // ∂V = Pdᵀ ∂O, ∂Pd = ∂O Vᵀ, ∂P = ∂Pd ∘ mask.
                    nn_kernels::matmul(
                        &mut dv,
                        &pd,
                        Transpose::Yes,
                        &go,
                        Transpose::No,
                        l,
                        lq,
                        dh,
                        false,
                    );
                    nn_kernels::matmul(
                        &mut dp,
                        &go,
                        Transpose::No,
                        &v,
                        Transpose::Yes,
                        lq,
                        dh,
                        l,
                        false,
                    );
                    self.drop(&mut dp, base);
                    // ∂S = P ∘ (∂P − rowsum(∂P ∘ P)), times the logit scale.
                    for (pr, dr) in p.chunks_exact(l).zip(dp.chunks_exact_mut(l)) {
                        let dot = lane_dot(pr, dr);
                        for (d, &pv) in dr.iter_mut().zip(pr) {
                            *d = pv * (*d - dot) * scale;
                        }
                    }
                    nn_kernels::matmul(
                        &mut dq,
                        &dp,
                        Transpose::No,
                        &k,
                        Transpose::No,
                        lq,
                        l,
                        dh,
                        false,
                    );
                    nn_kernels::matmul(
                        &mut dk,
                        &dp,
                        Transpose::Yes,
                        &q,
                        Transpose::No,
                        l,
                        lq,
                        dh,
                        false,
                    );
                    let query_rows = self.queries.select(out.chunks_exact_mut(3 * e));
                    for (row, r) in query_rows.zip(dq.chunks_exact(dh)) {
                        row[h * dh..(h + 1) * dh].copy_from_slice(r);
                    }
                    for (part, src) in [(1, &dk), (2, &dv)] {
                        for (row, r) in out.chunks_exact_mut(3 * e).zip(src.chunks_exact(dh)) {
                            row[part * e + h * dh..part * e + (h + 1) * dh].copy_from_slice(r);
                        }
                    }
                }
            });
    }

    /// Applies the dropout mask of block `base` to the query rows `p: [Lq, L]` in place,
    /// each row masked as its row of the full `[L, L]` weights.
    fn drop(&self, p: &mut [f32], base: usize) {
        if let Some(d) = &self.dropout {
            let l = self.len;
            for (r, row) in p.chunks_exact_mut(l).enumerate() {
                let row_base = base + self.queries.full_row(r) * l;
                for (j, v) in row.iter_mut().enumerate() {
                    *v *= d.factor(row_base + j);
                }
            }
        }
    }
}

impl CustomOp2 for Attention {
    fn name(&self) -> &'static str {
        "pbrl-attention"
    }

    fn cpu_fwd(
        &self,
        qs: &CpuStorage,
        ql: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (m, segments, e) = self.dims(ql, bl)?;
        let qkv = f32_slice(qs, ql, self.name())?;
        let bias = f32_slice(bs, bl, self.name())?;
        let lq = self.kept_len();
        let mut ctx = vec![0.0f32; m * segments * lq * e];
        self.forward_into(qkv, bias, segments, e, &mut ctx);
        Ok((CpuStorage::F32(ctx), Shape::from((m, segments * lq, e))))
    }

    fn bwd(
        &self,
        qkv: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let op = AttentionGrad(Attention {
            heads: self.heads,
            len: self.len,
            queries: self.queries,
            dropout: self.dropout.as_ref().map(Dropout::new_like),
        });
        let d = qkv.apply_op3_no_bwd(bias, &grad.contiguous()?, &op)?;
        Ok((Some(d), None))
    }
}

/// `∂qkv` of [`Attention`] given `∂ctx`.
struct AttentionGrad(Attention);

impl CustomOp3 for AttentionGrad {
    fn name(&self) -> &'static str {
        "pbrl-attention-grad"
    }

    fn cpu_fwd(
        &self,
        qs: &CpuStorage,
        ql: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let a = &self.0;
        let (m, segments, e) = a.dims(ql, bl)?;
        if gl.dims() != [m, segments * a.kept_len(), e] {
            candle_core::bail!("attention grad: gradient shape {:?}", gl.dims());
        }
        let qkv = f32_slice(qs, ql, self.name())?;
        let bias = f32_slice(bs, bl, self.name())?;
        let g = f32_slice(gs, gl, self.name())?;
        let mut dqkv = vec![0.0f32; qkv.len()];
        a.backward_into(qkv, bias, g, segments, e, &mut dqkv);
        Ok((CpuStorage::F32(dqkv), ql.shape().clone()))
    }
}

/// Multi-head self-attention of segments of `len` tokens as one op with a fused backward:
/// `qkv: [M, B·len, 3E]` → `[M, B·len, E]`, logits scaled by `1/√(E/heads)` plus `bias:
/// [B·len, len]` (no gradient), dropout `p` on the weights with a mask hashed from `seed`
/// (`seed = None` or `p = 0`: none). Segments run in parallel on rayon's pool (CPU, f32).
pub fn attention(
    qkv: &Tensor,
    bias: &Tensor,
    heads: usize,
    len: usize,
    dropout: Option<(f32, u64)>,
) -> Result<Tensor> {
    let dropout = dropout
        .filter(|&(p, _)| p > 0.0)
        .map(|(p, seed)| Dropout::new(p, seed));
    Ok(qkv.contiguous()?.apply_op2(
        &bias.contiguous()?,
        Attention {
            heads,
            len,
            queries: KeepRows::ALL,
            dropout,
        },
    )?)
}

#[cfg(test)]
pub(crate) mod tests {
    use candle_core::{Device, Tensor, Var};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    use super::*;
    use crate::nn::{softmax_last, BatchedLayerNorm, Params};

    pub(crate) fn random(shape: &[usize], seed: u64) -> Tensor {
        let mut rng = StdRng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    pub(crate) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// A scalar loss `Σ f(x)·probe` with a fixed random probe, so every output entry counts.
    fn loss(y: &Tensor, seed: u64) -> Tensor {
        let probe = random(y.dims(), seed);
        (y * probe).unwrap().sum_all().unwrap()
    }

    /// Central finite differences of `f` w.r.t. `var` on `count` entries, against the
    /// autograd gradient; returns the largest relative error.
    fn finite_difference_error(var: &Var, f: &dyn Fn() -> Tensor, count: usize, eps: f32) -> f32 {
        let grads = f().backward().unwrap();
        let analytic: Vec<f32> = grads
            .get(var.as_tensor())
            .expect("no gradient")
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let base: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let shape = var.as_tensor().dims().to_vec();
        let mut worst = 0.0f32;
        let step = (base.len() / count).max(1);
        for i in (0..base.len()).step_by(step) {
            let at = |delta: f32| {
                let mut v = base.clone();
                v[i] += delta;
                var.set(&Tensor::from_vec(v, shape.as_slice(), &Device::Cpu).unwrap())
                    .unwrap();
                f().to_scalar::<f32>().unwrap()
            };
            let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
            let err = (numeric - analytic[i]).abs() / (1.0 + numeric.abs().max(analytic[i].abs()));
            worst = worst.max(err);
        }
        var.set(&Tensor::from_vec(base, shape.as_slice(), &Device::Cpu).unwrap())
            .unwrap();
        worst
    }

    /// Tolerances of [`check_against_composition`].
    pub(crate) struct Tolerance {
        /// Largest value difference from the composition.
        pub(crate) value: f32,
        /// Largest gradient difference from the composition.
        pub(crate) grad: f32,
        /// Finite-difference step.
        pub(crate) step: f32,
        /// Largest relative finite-difference error.
        pub(crate) fd: f32,
    }

    /// Checks a fused op against the composition of candle ops it replaces: the values, every
    /// variable's gradient of a random projection of the output, and central finite
    /// differences of the fused op.
    pub(crate) fn check_against_composition(
        fused: &dyn Fn() -> Tensor,
        composed: &dyn Fn() -> Tensor,
        vars: &[(String, Var)],
        tol: Tolerance,
    ) {
        let (f, c) = (fused(), composed());
        let d = max_abs_diff(&f, &c);
        assert!(d < tol.value, "values differ from the composition by {d}");
        let g_f = loss(&f, 9).backward().unwrap();
        let g_c = loss(&c, 9).backward().unwrap();
        for (name, v) in vars {
            let d = max_abs_diff(
                g_f.get(v.as_tensor()).expect("no gradient"),
                g_c.get(v.as_tensor()).expect("no gradient"),
            );
            assert!(
                d < tol.grad,
                "{name}: gradient differs from the composition by {d}"
            );
            let err = finite_difference_error(v, &|| loss(&fused(), 9), 30, tol.step);
            assert!(err < tol.fd, "{name}: finite-difference error {err}");
        }
    }

    /// Moves every parameter off its initial value (layer norms start at gain 1, bias 0) so
    /// that its gradient is generic.
    pub(crate) fn perturb(params: &Params, seed: u64) {
        for (i, (_, v)) in params.named().iter().enumerate() {
            let t = (v.as_tensor() + random(v.as_tensor().dims(), seed + i as u64)).unwrap();
            v.set(&t).unwrap();
        }
    }

    pub(crate) fn named(x: &Var, params: &Params) -> Vec<(String, Var)> {
        let mut v = vec![("input".to_string(), x.clone())];
        v.extend(params.named().iter().cloned());
        v
    }

    #[test]
    fn layer_norm_matches_the_composition_and_finite_differences() {
        let (m, n, d) = (2, 7, 12);
        let mut params = Params::new();
        let ln = BatchedLayerNorm::new(&mut params, "ln", m, d, &Device::Cpu).unwrap();
        perturb(&params, 10);
        let x = Var::from_tensor(&(random(&[m, n, d], 1) * 3.0).unwrap()).unwrap();
        check_against_composition(
            &|| ln.forward(x.as_tensor()).unwrap(),
            &|| ln.forward_composed(x.as_tensor()).unwrap(),
            &named(&x, &params),
            Tolerance {
                value: 1e-5,
                grad: 1e-4,
                step: 1e-2,
                fd: 2e-2,
            },
        );
    }

    #[test]
    fn linear_matches_the_composition_and_finite_differences() {
        let (m, n, i, o) = (2, 6, 5, 4);
        let mut params = Params::new();
        let mut rng = StdRng::seed_from_u64(11);
        let lin =
            crate::nn::BatchedLinear::new(&mut params, "lin", m, i, o, &mut rng, &Device::Cpu)
                .unwrap();
        let x = Var::from_tensor(&random(&[m, n, i], 12)).unwrap();
        check_against_composition(
            &|| lin.forward(x.as_tensor()).unwrap(),
            &|| lin.forward_composed(x.as_tensor()).unwrap(),
            &named(&x, &params),
            Tolerance {
                value: 1e-5,
                grad: 1e-5,
                step: 1e-2,
                fd: 1e-2,
            },
        );
    }

    #[test]
    fn linear_gelu_matches_the_composition_and_finite_differences() {
        let (m, n, i, o) = (2, 6, 5, 7);
        let mut params = Params::new();
        let mut rng = StdRng::seed_from_u64(14);
        let lin = crate::nn::BatchedLinear::new(&mut params, "ff", m, i, o, &mut rng, &Device::Cpu)
            .unwrap();
        let x = Var::from_tensor(&(random(&[m, n, i], 15) * 2.0).unwrap()).unwrap();
        check_against_composition(
            &|| lin.forward_gelu(x.as_tensor()).unwrap(),
            &|| lin.forward_composed(x.as_tensor()).unwrap().gelu().unwrap(),
            &named(&x, &params),
            Tolerance {
                value: 1e-5,
                grad: 1e-4,
                step: 1e-2,
                fd: 1e-2,
            },
        );
    }

    #[test]
    fn residual_dropout_is_x_plus_the_dropout_of_y() {
        let x = Var::from_tensor(&random(&[2, 40, 6], 16)).unwrap();
        let y = Var::from_tensor(&random(&[2, 40, 6], 17)).unwrap();
        let vars = [("x".to_string(), x.clone()), ("y".to_string(), y.clone())];
        check_against_composition(
            &|| residual_dropout(x.as_tensor(), y.as_tensor(), 0.2, 3).unwrap(),
            &|| (x.as_tensor() + dropout(y.as_tensor(), 0.2, 3).unwrap()).unwrap(),
            &vars,
            Tolerance {
                value: 1e-6,
                grad: 1e-6,
                step: 1e-2,
                fd: 1e-2,
            },
        );
    }

    #[test]
    fn dropout_keeps_its_rate_and_its_mask_in_the_backward_pass() {
        let x = Var::from_tensor(&(random(&[4, 250, 10], 20) + 2.0).unwrap()).unwrap();
        let y = dropout(x.as_tensor(), 0.1, 77).unwrap();
        let (xv, yv): (Vec<f32>, Vec<f32>) = (
            x.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
            y.flatten_all().unwrap().to_vec1().unwrap(),
        );
        let dropped = yv.iter().filter(|&&v| v == 0.0).count() as f64 / yv.len() as f64;
        assert!((dropped - 0.1).abs() < 0.01, "dropped fraction {dropped}");
        for (a, b) in xv.iter().zip(&yv) {
            assert!(*b == 0.0 || (b - a / 0.9).abs() < 1e-5);
        }
        // The gradient is the same mask: ∂(Σ y)/∂x = y / x elementwise.
        let g = y.sum_all().unwrap().backward().unwrap();
        let gv: Vec<f32> = g
            .get(x.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for ((a, b), d) in xv.iter().zip(&yv).zip(&gv) {
            assert!((d - b / a).abs() < 1e-5);
        }
        // Another seed, another mask; the same seed, the same mask.
        let other = dropout(x.as_tensor(), 0.1, 78).unwrap();
        assert!(max_abs_diff(&y, &other) > 0.0);
        let again = dropout(x.as_tensor(), 0.1, 77).unwrap();
        assert_eq!(max_abs_diff(&y, &again), 0.0);
    }

    #[test]
    fn attention_matches_the_composition_and_finite_differences() {
        let (m, b, l, heads, e) = (2, 3, 6, 2, 8);
        // Causal mask plus a padded last step in segment 1.
        let mut bias = vec![0.0f32; b * l * l];
        for s in 0..b {
            for i in 0..l {
                for j in 0..l {
                    if j > i || (s == 1 && j == l - 1) {
                        bias[(s * l + i) * l + j] = -1e9;
                    }
                }
            }
        }
        let bias = Tensor::from_vec(bias, (b * l, l), &Device::Cpu).unwrap();
        let qkv = Var::from_tensor(&random(&[m, b * l, 3 * e], 30)).unwrap();
        let vars = [("qkv".to_string(), qkv.clone())];
        let composed = || {
            crate::transformer::attention_composed(
                qkv.as_tensor(),
                &bias,
                (m, b, l, heads),
                0.0,
                None,
            )
            .unwrap()
        };
        // With dropout the op is still a fixed function of qkv for a given seed: its finite
        // differences hold too (its composition draws other masks, so only p = 0 compares).
        for drop in [None, Some((0.3, 5))] {
            let fused = || attention(qkv.as_tensor(), &bias, heads, l, drop).unwrap();
            let value = if drop.is_none() { 1e-5 } else { f32::INFINITY };
            let grad = if drop.is_none() { 1e-5 } else { f32::INFINITY };
            check_against_composition(
                &fused,
                &composed,
                &vars,
                Tolerance {
                    value,
                    grad,
                    step: 1e-2,
                    fd: 1e-2,
                },
            );
        }
        let fused = attention(qkv.as_tensor(), &bias, heads, l, None).unwrap();
        let dropped = attention(qkv.as_tensor(), &bias, heads, l, Some((0.3, 5))).unwrap();
        assert!(
            max_abs_diff(&dropped, &fused) > 1e-3,
            "dropout had no effect"
        );
    }

    #[test]
    fn softmax_with_bias_matches_the_composition_and_finite_differences() {
        let (a, r, c) = (3, 8, 5);
        let mut bias = random(&[r, c], 4).to_vec2::<f32>().unwrap();
        bias[2][3] = -1e9; // a masked key
        let bias = Tensor::new(bias, &Device::Cpu).unwrap();
        let x = Var::from_tensor(&(random(&[a, r, c], 3) * 2.0).unwrap()).unwrap();
        check_against_composition(
            &|| softmax_with_bias(x.as_tensor(), &bias).unwrap(),
            &|| {
                softmax_last(
                    &x.as_tensor()
                        .broadcast_add(&bias.unsqueeze(0).unwrap())
                        .unwrap(),
                )
                .unwrap()
            },
            &[("logits".to_string(), x.clone())],
            Tolerance {
                value: 1e-6,
                grad: 1e-6,
                step: 1e-2,
                fd: 1e-2,
            },
        );
    }

    #[test]
    fn stacked_mlp_matches_the_composition_and_finite_differences() {
        use crate::neural::MemberNet;
        let (m, n, obs, act) = (3, 9, 4, 2);
        let config = crate::MlpConfig {
            hidden: vec![8, 6],
            ..Default::default()
        };
        let mut params = Params::new();
        let mut rng = StdRng::seed_from_u64(6);
        let net = crate::MlpNet::build(&config, m, obs, act, &mut params, &mut rng, &Device::Cpu)
            .unwrap();
        let shape = MlpShape::new(obs + act, &config.hidden, 1);
        let pool = Arc::new(WorkspacePool::default());
        for (x, label) in [
            (random(&[1, n, obs + act], 7), "shared input"),
            (random(&[m, n, obs + act], 8), "one input per member"),
        ] {
            let fused =
                |threads| stacked_mlp(&net.flat_params().unwrap(), &x, &shape, &pool, threads);
            let one = fused(1).unwrap();
            let two = fused(2).unwrap();
            assert_eq!(
                one.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                two.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                "{label}: thread count changed the result"
            );
            check_against_composition(
                &|| fused(1).unwrap(),
                &|| net.forward_composed(&x, None).unwrap(),
                params.named(),
                // Small steps: a larger one straddles ReLU kinks.
                Tolerance {
                    value: 1e-5,
                    grad: 1e-4,
                    step: 1e-3,
                    fd: 2e-2,
                },
            );
        }
    }
}
