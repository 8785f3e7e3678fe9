//! `M` stacked layer norms over the last axis (gain and bias included) as one candle op with
//! its backward, on `nn_kernels::rows`.

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use nn_kernels::{ln_rows, ln_rows_backward};

use super::f32_slice;
use crate::error::Result;

/// `M` stacked layer norms: `x: [M, N, D]`, `gain`, `bias: [M, 1, D]`.
pub(super) struct LayerNormOp {
    eps: f32,
}

/// Dimensions `(M, N, D)` of `x` and a check that `gain`/`bias` are `[M, 1, D]`.
pub(super) fn ln_dims(
    x: &Layout,
    g: &Layout,
    b: &Layout,
) -> candle_core::Result<(usize, usize, usize)> {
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
pub(super) struct LayerNormGrad {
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
