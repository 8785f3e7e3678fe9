//! A stacked affine layer with GELU fused in (a transformer's feed-forward layer), the
//! pre-activations kept for the backward.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use nn_kernels::{gelu_derivative, gelu_value};

use super::f32_slice;
use super::linear::{LinearGradInput, LinearGradParams, LinearOp};
use crate::error::Result;

/// `GELU(x·W + b)` for `M` stacked layers: the linear op with the activation fused in; the
/// pre-activations are kept for the backward pass (recomputing them would cost a product).
pub(super) struct LinearGelu {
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
        let out: Vec<f32> = pre.iter().map(|&v| gelu_value(v)).collect();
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
pub(super) struct GeluFromSaved {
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
            .map(|(&g, &v)| g * gelu_derivative(v))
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
