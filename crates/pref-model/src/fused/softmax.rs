//! Softmax over the last axis of `logits + bias`, the bias shared by the leading axis
//! (attention masks), as one candle op with its backward.

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use nn_kernels::{lane_dot, softmax_in_place};

use super::f32_slice;
use crate::error::Result;

/// Softmax over the last axis of `logits + bias`, `logits: [A, R, C]`, `bias: [R, C]` shared
/// by every `a` (an attention mask); the bias gets no gradient.
pub(super) struct SoftmaxBias;

pub(super) fn softmax_dims(x: &Layout, b: &Layout) -> candle_core::Result<(usize, usize, usize)> {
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
pub(super) struct SoftmaxGrad;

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
