//! Multi-head self-attention over short segments (masks, hashed dropout, a backward that
//! recomputes the weights) as one candle op, and the rows an op keeps ([`KeepRows`]).

use std::borrow::Cow;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use nn_kernels::{lane_dot, softmax_in_place, Transpose};

use super::dropout::Dropout;
use super::f32_slice;
use crate::error::Result;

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
    pub(super) fn full_row(&self, r: usize) -> usize {
        r * self.stride + self.offset
    }

    /// The kept items of `rows` (one segment's or one layout's rows, in order).
    pub(super) fn select<I: Iterator>(&self, rows: I) -> std::iter::StepBy<std::iter::Skip<I>> {
        rows.skip(self.offset).step_by(self.stride)
    }

    /// The kept rows of `v: [M·N, width]`, borrowed when every row is kept.
    pub(super) fn gather<'a>(&self, v: &'a [f32], width: usize) -> Cow<'a, [f32]> {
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
    pub(super) fn scatter(&self, kept: Vec<f32>, width: usize) -> Vec<f32> {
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
pub(super) struct Attention {
    pub(super) heads: usize,
    pub(super) len: usize,
    /// The query tokens computed (the rows of the output).
    pub(super) queries: KeepRows,
    /// Dropout on the attention weights (`None`: off).
    pub(super) dropout: Option<Dropout>,
}

impl Attention {
    pub(super) fn dims(
        &self,
        qkv: &Layout,
        bias: &Layout,
    ) -> candle_core::Result<(usize, usize, usize)> {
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
    pub(super) fn kept_len(&self) -> usize {
        self.len / self.queries.stride
    }

    /// Copies head `h`'s block of part `part` (0 q, 1 k, 2 v) out of one segment's
    /// `[L, 3E]` rows: the query rows for the queries, every row for keys and values.
    pub(super) fn gather(
        &self,
        seg: &[f32],
        part: usize,
        h: usize,
        dh: usize,
        e: usize,
        out: &mut [f32],
    ) {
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
    pub(super) fn weights(&self, q: &[f32], k: &[f32], bias: &[f32], dh: usize, p: &mut [f32]) {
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
    pub(super) fn weight_index(&self, m: usize, s: usize, h: usize, segments: usize) -> usize {
        ((m * segments + s) * self.heads + h) * self.len * self.len
    }

    /// The attention output `ctx: [M·segments·Lq, E]` (the query rows) of
    /// `qkv: [M·segments·L, 3E]`.
    pub(super) fn forward_into(
        &self,
        qkv: &[f32],
        bias: &[f32],
        segments: usize,
        e: usize,
        ctx: &mut [f32],
    ) {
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
    pub(super) fn backward_into(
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
    pub(super) fn drop(&self, p: &mut [f32], base: usize) {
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
pub(super) struct AttentionGrad(Attention);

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
