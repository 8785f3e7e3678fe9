//! A whole GPT-2 pre-LN transformer block as one op: layer norm, multi-head causal
//! attention, output projection, residual, layer norm, GELU feed-forward, residual, with the
//! three dropouts — forward and backward written out on the kernels of the ops above, on
//! buffers kept between steps.
//!
//! Composed of the single ops, a block is a dozen graph nodes, and candle's autograd gives
//! each node's gradient a fresh zeroed tensor before adding into it; at the paper's PT size
//! (64 pairs × 50 steps: 12 800 tokens, 1 024-wide feed-forward) that bookkeeping over
//! 50 MB activations cost about a fifth of a training step. Here the block is one node.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Storage, Tensor};

use nn_kernels::{
    affine, affine_grad_input, affine_grad_params, gelu_derivative, gelu_value, ln_rows,
    ln_rows_backward, Precision,
};

use super::attention::{Attention, KeepRows};
use super::dropout::Dropout;
use super::f32_slice;
use crate::error::Result;

/// The sizes of a block: width `E`, feed-forward width, heads, tokens per segment and the
/// layer norms' epsilon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockShape {
    /// Token width `E`.
    pub width: usize,
    /// Feed-forward width.
    pub ff: usize,
    /// Attention heads (dividing `E`).
    pub heads: usize,
    /// Tokens per segment.
    pub len: usize,
    /// Layer-norm epsilon.
    pub eps: f32,
    /// Arithmetic of the block's affine products (attention scores stay fp32).
    pub precision: Precision,
}

/// One block parameter: its name and length per member, in the order of the flat vector.
const PARTS: [&str; 12] = [
    "ln1.gain", "ln1.bias", "qkv.w", "qkv.b", "proj.w", "proj.b", "ln2.gain", "ln2.bias",
    "ff_in.w", "ff_in.b", "ff_out.w", "ff_out.b",
];

impl BlockShape {
    /// Per-member lengths of the parameters, in this order: layer norm 1 (gain, bias),
    /// the query-key-value projection `[E, 3E]` and bias, the output projection `[E, E]` and
    /// bias, layer norm 2, the feed-forward layers `[E, F]`, `[F, E]` with biases.
    pub fn part_lengths(&self) -> [usize; 12] {
        let (e, f) = (self.width, self.ff);
        [e, e, e * 3 * e, 3 * e, e * e, e, e, e, e * f, f, f * e, e]
    }

    /// Parameters per member.
    pub fn params(&self) -> usize {
        self.part_lengths().iter().sum()
    }

    /// One member's parameters split into its twelve parts.
    fn split<'a>(&self, p: &'a [f32]) -> [&'a [f32]; 12] {
        let mut rest = p;
        self.part_lengths().map(|n| {
            let (a, b) = rest.split_at(n);
            rest = b;
            a
        })
    }

    /// One member's gradient split into its twelve parts.
    fn split_mut<'a>(&self, p: &'a mut [f32]) -> Vec<&'a mut [f32]> {
        let mut rest = p;
        let mut out = Vec::with_capacity(PARTS.len());
        for n in self.part_lengths() {
            let (a, b) = std::mem::take(&mut rest).split_at_mut(n);
            out.push(a);
            rest = b;
        }
        out
    }

    fn attention(&self, dropout: Option<&Dropout>, queries: KeepRows) -> Attention {
        Attention {
            heads: self.heads,
            len: self.len,
            queries,
            dropout: dropout.map(Dropout::new_like),
        }
    }
}

/// The activations one forward pass keeps for its backward pass: `h1` and `qkv` of every
/// token (`[M·N, ·]`), the rest of the kept ones (`[M·K, ·]`).
#[derive(Default)]
struct Saved {
    h1: Vec<f32>,
    qkv: Vec<f32>,
    ctx: Vec<f32>,
    y1: Vec<f32>,
    h2: Vec<f32>,
    pre: Vec<f32>,
    u: Vec<f32>,
}

impl Saved {
    /// Buffers for `rows` tokens of which `kept` are kept, reusing `self`'s when they fit.
    fn resize(&mut self, rows: usize, kept: usize, s: &BlockShape) {
        let (e, f) = (s.width, s.ff);
        for (v, n) in [
            (&mut self.h1, rows * e),
            (&mut self.qkv, rows * 3 * e),
            (&mut self.ctx, kept * e),
            (&mut self.y1, kept * e),
            (&mut self.h2, kept * e),
            (&mut self.pre, kept * f),
            (&mut self.u, kept * f),
        ] {
            v.resize(n, 0.0);
        }
    }
}

/// Saved-activation sets kept between steps, so that a step writes into the last step's
/// buffers instead of fresh ones.
#[derive(Default)]
pub struct BlockPool {
    free: Mutex<Vec<Saved>>,
}

impl std::fmt::Debug for BlockPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BlockPool").finish_non_exhaustive()
    }
}

impl BlockPool {
    const KEEP: usize = 2;

    fn take(&self) -> Saved {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        free.pop().unwrap_or_default()
    }

    fn give(&self, saved: Saved) {
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        if free.len() < Self::KEEP {
            free.push(saved);
        }
    }
}

/// The three dropouts of a block: on the attention weights and on the two residual branches.
struct Dropouts {
    attention: Dropout,
    attn_out: Dropout,
    ff_out: Dropout,
}

/// `out = x + dropout(y)` over the kept rows (`[M·K, width]`; no dropout when `drop` is
/// `None`), each row masked as its row of the full layout.
fn residual_into(
    x: &[f32],
    y: &[f32],
    drop: Option<&Dropout>,
    (keep, width): (KeepRows, usize),
    out: &mut [f32],
) {
    match drop {
        Some(d) => {
            let rows = out.chunks_exact_mut(width).zip(x.chunks_exact(width));
            for (r, ((o, xr), yr)) in rows.zip(y.chunks_exact(width)).enumerate() {
                let base = keep.full_row(r) * width;
                for (c, ((o, &a), &b)) in o.iter_mut().zip(xr).zip(yr).enumerate() {
                    *o = a + b * d.factor(base + c);
                }
            }
        }
        None => {
            for ((o, &a), &b) in out.iter_mut().zip(x).zip(y) {
                *o = a + b;
            }
        }
    }
}

/// `g ∘ mask` of a dropout in place over the kept rows (as in [`residual_into`]).
fn drop_grad(g: &mut [f32], drop: Option<&Dropout>, (keep, width): (KeepRows, usize)) {
    if let Some(d) = drop {
        for (r, row) in g.chunks_exact_mut(width).enumerate() {
            let base = keep.full_row(r) * width;
            for (c, v) in row.iter_mut().enumerate() {
                *v *= d.factor(base + c);
            }
        }
    }
}

struct BlockCall {
    shape: BlockShape,
    keep: KeepRows,
    dropouts: Option<Dropouts>,
    pool: Arc<BlockPool>,
    saved: Arc<Mutex<Option<Saved>>>,
}

impl Drop for BlockCall {
    fn drop(&mut self) {
        let saved = self.saved.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(s) = saved {
            self.pool.give(s);
        }
    }
}

impl BlockCall {
    /// Checks `x: [M, N, E]`, `params: [M, P]`, `bias: [N, L]` and the kept rows; returns
    /// `(M, N)`.
    fn dims(&self, x: &Layout, p: &Layout, b: &Layout) -> candle_core::Result<(usize, usize)> {
        let s = &self.shape;
        let &[m, n, e] = x.dims() else {
            candle_core::bail!(
                "transformer block: x must be [M, N, E], found {:?}",
                x.dims()
            )
        };
        if e != s.width || s.heads == 0 || e % s.heads != 0 || s.len == 0 || n % s.len != 0 {
            candle_core::bail!(
                "transformer block: x {:?} does not fit width {}, {} heads, segments of {}",
                x.dims(),
                s.width,
                s.heads,
                s.len
            );
        }
        if p.dims() != [m, s.params()] {
            candle_core::bail!(
                "transformer block: params must be [{m}, {}], found {:?}",
                s.params(),
                p.dims()
            );
        }
        if b.dims() != [n, s.len] {
            candle_core::bail!(
                "transformer block: bias must be [{n}, {}], found {:?}",
                s.len,
                b.dims()
            );
        }
        let k = self.keep;
        if k.stride == 0 || k.offset >= k.stride || !s.len.is_multiple_of(k.stride) {
            candle_core::bail!(
                "transformer block: kept rows {k:?} must have 0 <= offset < stride and a \
                 stride dividing the segment length {}",
                s.len
            );
        }
        Ok((m, n))
    }

    /// The output's dims: `[M, N / stride, E]`.
    fn out_dims(&self, (m, n): (usize, usize)) -> [usize; 3] {
        [m, n / self.keep.stride, self.shape.width]
    }

    fn drop_of(&self, pick: fn(&Dropouts) -> &Dropout) -> Option<&Dropout> {
        self.dropouts.as_ref().map(pick)
    }
}

impl CustomOp3 for BlockCall {
    fn name(&self) -> &'static str {
        "pbrl-transformer-block"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (m, n) = self.dims(xl, pl, bl)?;
        let x = f32_slice(xs, xl, self.name())?;
        let params = f32_slice(ps, pl, self.name())?;
        let bias = f32_slice(bs, bl, self.name())?;
        let sh = &self.shape;
        let (e, f, np) = (sh.width, sh.ff, sh.params());
        let (keep, nk) = (self.keep, n / self.keep.stride);
        let mut a = self.pool.take();
        a.resize(m * n, m * nk, sh);
        let mut proj = vec![0.0f32; m * nk * e];
        for k in 0..m {
            let [g1, b1, wqkv, bqkv, ..] = sh.split(&params[k * np..(k + 1) * np]);
            let rows = k * n * e..(k + 1) * n * e;
            ln_rows(&x[rows.clone()], g1, b1, sh.eps, &mut a.h1[rows.clone()]);
            affine(
                sh.precision,
                &a.h1[rows],
                wqkv,
                bqkv,
                &mut a.qkv[k * n * 3 * e..(k + 1) * n * 3 * e],
            );
        }
        // Queries of the kept rows only, and from here on the kept rows only.
        let attention = sh.attention(self.drop_of(|d| &d.attention), keep);
        attention.forward_into(&a.qkv, bias, n / sh.len, e, &mut a.ctx);
        for k in 0..m {
            let [_, _, _, _, wo, bo, ..] = sh.split(&params[k * np..(k + 1) * np]);
            let rows = k * nk * e..(k + 1) * nk * e;
            affine(sh.precision, &a.ctx[rows.clone()], wo, bo, &mut proj[rows]);
        }
        let xk = keep.gather(x, e);
        residual_into(
            &xk,
            &proj,
            self.drop_of(|d| &d.attn_out),
            (keep, e),
            &mut a.y1,
        );
        for k in 0..m {
            let [_, _, _, _, _, _, g2, b2, win, bin, wout, bout] =
                sh.split(&params[k * np..(k + 1) * np]);
            let (rows, wide) = (k * nk * e..(k + 1) * nk * e, k * nk * f..(k + 1) * nk * f);
            ln_rows(&a.y1[rows.clone()], g2, b2, sh.eps, &mut a.h2[rows.clone()]);
            affine(
                sh.precision,
                &a.h2[rows.clone()],
                win,
                bin,
                &mut a.pre[wide.clone()],
            );
            for (u, &v) in a.u[wide.clone()].iter_mut().zip(&a.pre[wide.clone()]) {
                *u = gelu_value(v);
            }
            affine(sh.precision, &a.u[wide], wout, bout, &mut proj[rows]);
        }
        let mut y = vec![0.0f32; m * nk * e];
        residual_into(&a.y1, &proj, self.drop_of(|d| &d.ff_out), (keep, e), &mut y);
        let previous = self
            .saved
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .replace(a);
        if let Some(old) = previous {
            self.pool.give(old);
        }
        Ok((CpuStorage::F32(y), Shape::from_dims(&self.out_dims((m, n)))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (dx, dp) = {
            let (xs, xl) = x.storage_and_layout();
            let (ps, pl) = params.storage_and_layout();
            let (bs, bl) = bias.storage_and_layout();
            let (gs, gl) = grad.storage_and_layout();
            let (Storage::Cpu(xs), Storage::Cpu(ps), Storage::Cpu(bs), Storage::Cpu(gs)) =
                (&*xs, &*ps, &*bs, &*gs)
            else {
                candle_core::bail!("transformer block: CPU tensors only");
            };
            let (m, n) = self.dims(xl, pl, bl)?;
            if gl.dims() != self.out_dims((m, n)) {
                candle_core::bail!("transformer block: gradient shape {:?}", gl.dims());
            }
            let saved = self.saved.lock().unwrap_or_else(|e| e.into_inner());
            let Some(a) = saved.as_ref() else {
                candle_core::bail!("transformer block: backward without a forward pass");
            };
            self.backward(
                (m, n),
                f32_slice(xs, xl, self.name())?,
                f32_slice(ps, pl, self.name())?,
                f32_slice(bs, bl, self.name())?,
                f32_slice(gs, gl, self.name())?,
                a,
            )
        };
        let dx = Tensor::from_vec(dx, x.shape(), x.device())?;
        let dp = Tensor::from_vec(dp, params.shape(), params.device())?;
        Ok((Some(dx), Some(dp), None))
    }
}

impl BlockCall {
    /// `(∂x, ∂params)` from the output gradient `dy` and the saved activations `a`.
    fn backward(
        &self,
        (m, n): (usize, usize),
        x: &[f32],
        params: &[f32],
        bias: &[f32],
        dy: &[f32],
        a: &Saved,
    ) -> (Vec<f32>, Vec<f32>) {
        let sh = &self.shape;
        let (e, f, np) = (sh.width, sh.ff, sh.params());
        let (keep, nk) = (self.keep, n / self.keep.stride);
        let mut dp = vec![0.0f32; m * np];
        // Feed-forward branch (kept rows): y = y1 + drop(u·Wout + bout), u = GELU(h2·Win + bin).
        let mut d_branch = dy.to_vec();
        drop_grad(&mut d_branch, self.drop_of(|d| &d.ff_out), (keep, e));
        let mut d_wide = vec![0.0f32; m * nk * f];
        let mut d_narrow = vec![0.0f32; m * n * e];
        let mut dy1 = dy.to_vec();
        for k in 0..m {
            let p = sh.split(&params[k * np..(k + 1) * np]);
            let mut g = sh.split_mut(&mut dp[k * np..(k + 1) * np]);
            let (rows, wide) = (k * nk * e..(k + 1) * nk * e, k * nk * f..(k + 1) * nk * f);
            let [.., g2, _, win, _, wout, _] = p;
            {
                let (dwout, dbout) = split_pair(&mut g, 10);
                affine_grad_params(
                    sh.precision,
                    &a.u[wide.clone()],
                    &d_branch[rows.clone()],
                    dwout,
                    dbout,
                );
            }
            affine_grad_input(
                sh.precision,
                &d_branch[rows.clone()],
                wout,
                e,
                &mut d_wide[wide.clone()],
            );
            for (d, &v) in d_wide[wide.clone()].iter_mut().zip(&a.pre[wide.clone()]) {
                *d *= gelu_derivative(v);
            }
            {
                let (dwin, dbin) = split_pair(&mut g, 8);
                affine_grad_params(
                    sh.precision,
                    &a.h2[rows.clone()],
                    &d_wide[wide.clone()],
                    dwin,
                    dbin,
                );
            }
            affine_grad_input(
                sh.precision,
                &d_wide[wide],
                win,
                f,
                &mut d_narrow[rows.clone()],
            );
            let (dg2, db2) = split_pair(&mut g, 6);
            ln_rows_backward(
                &a.y1[rows.clone()],
                g2,
                &d_narrow[rows.clone()],
                sh.eps,
                &mut dy1[rows],
                dg2,
                db2,
            );
        }
        // Attention branch: y1 = x + drop(ctx·Wo + bo), ctx = attention(h1·Wqkv + bqkv); the
        // rows not kept get no gradient from the output, keys and values still one.
        d_branch.copy_from_slice(&dy1);
        drop_grad(&mut d_branch, self.drop_of(|d| &d.attn_out), (keep, e));
        let mut d_ctx = vec![0.0f32; m * nk * e];
        for k in 0..m {
            let p = sh.split(&params[k * np..(k + 1) * np]);
            let mut g = sh.split_mut(&mut dp[k * np..(k + 1) * np]);
            let rows = k * nk * e..(k + 1) * nk * e;
            let (dwo, dbo) = split_pair(&mut g, 4);
            affine_grad_params(
                sh.precision,
                &a.ctx[rows.clone()],
                &d_branch[rows.clone()],
                dwo,
                dbo,
            );
            affine_grad_input(
                sh.precision,
                &d_branch[rows.clone()],
                p[4],
                e,
                &mut d_ctx[rows],
            );
        }
        let mut d_qkv = vec![0.0f32; m * n * 3 * e];
        sh.attention(self.drop_of(|d| &d.attention), keep)
            .backward_into(&a.qkv, bias, &d_ctx, n / sh.len, e, &mut d_qkv);
        let mut dx = keep.scatter(dy1, e);
        for k in 0..m {
            let p = sh.split(&params[k * np..(k + 1) * np]);
            let mut g = sh.split_mut(&mut dp[k * np..(k + 1) * np]);
            let (rows, wide) = (
                k * n * e..(k + 1) * n * e,
                k * n * 3 * e..(k + 1) * n * 3 * e,
            );
            {
                let (dw, db) = split_pair(&mut g, 2);
                affine_grad_params(
                    sh.precision,
                    &a.h1[rows.clone()],
                    &d_qkv[wide.clone()],
                    dw,
                    db,
                );
            }
            affine_grad_input(
                sh.precision,
                &d_qkv[wide],
                p[2],
                3 * e,
                &mut d_narrow[rows.clone()],
            );
            let (dg1, db1) = split_pair(&mut g, 0);
            ln_rows_backward(
                &x[rows.clone()],
                p[0],
                &d_narrow[rows.clone()],
                sh.eps,
                &mut dx[rows],
                dg1,
                db1,
            );
        }
        (dx, dp)
    }
}

/// Parts `i` and `i + 1` of a member's split gradient, both mutable.
fn split_pair<'a>(g: &'a mut [&mut [f32]], i: usize) -> (&'a mut [f32], &'a mut [f32]) {
    let (a, b) = g[i..].split_at_mut(1);
    (&mut *a[0], &mut *b[0])
}

/// A GPT-2 pre-LN transformer block of `shape` over `x: [M, N, E]` (segments of `len`
/// consecutive tokens), `M` members' parameters flat in `params: [M, P]` in
/// [`BlockShape::part_lengths`]' order, additive attention bias `bias: [N, len]` (no
/// gradient): `y = y1 + drop(FF(LN2(y1)))`, `y1 = x + drop(Attn(LN1(x)))`, GELU-tanh
/// feed-forward, dropout `p` with hashed masks from the three `seeds` (attention weights,
/// attention output, feed-forward output), or none (`dropout = None`). Only the `keep` rows
/// of `y` are computed and returned (`[M, N / stride, E]`; [`KeepRows::ALL`] for all). One
/// op, forward and backward, buffers from `pool` (CPU, f32).
pub fn transformer_block(
    x: &Tensor,
    params: &Tensor,
    bias: &Tensor,
    (shape, keep): (BlockShape, KeepRows),
    dropout: Option<(f32, [u64; 3])>,
    pool: &Arc<BlockPool>,
) -> Result<Tensor> {
    let dropouts = dropout
        .filter(|&(p, _)| p > 0.0)
        .map(|(p, [a, b, c])| Dropouts {
            attention: Dropout::new(p, a),
            attn_out: Dropout::new(p, b),
            ff_out: Dropout::new(p, c),
        });
    let call = BlockCall {
        shape,
        keep,
        dropouts,
        pool: pool.clone(),
        saved: Arc::default(),
    };
    Ok(x.contiguous()?
        .apply_op3(&params.contiguous()?, &bias.contiguous()?, call)?)
}
