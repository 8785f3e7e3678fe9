//! `M` stacked affine layers `y = x·W + b` as one candle op (the bias folded into the
//! product), its two gradients as ops of their own.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use nn_kernels::{affine, affine_grad_input, affine_grad_params, Precision};

use super::f32_slice;
use crate::error::Result;

/// Checks `x: [M, N, in]`, `w: [M, in, out]` and returns `(M, N, in, out)`.
pub(super) fn linear_dims(
    x: &Layout,
    w: &Layout,
) -> candle_core::Result<(usize, usize, usize, usize)> {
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
pub(super) struct LinearOp;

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
                Precision::Fp32,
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
pub(super) struct LinearGradInput;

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
                Precision::Fp32,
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
pub(super) struct LinearGradParams;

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
                Precision::Fp32,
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
