//! GELU (tanh approximation, as GPT-2) as one candle op with a fused backward, on
//! `nn_kernels::activation`.

use candle_core::{DType, Tensor};
use nn_kernels::{gelu_derivative, gelu_value};

use super::f32_slice;
use crate::error::Result;

/// GELU (tanh approximation, as GPT-2) as one fused op with a fused backward: candle's own
/// `gelu` computes `x³` with `powf` and allocates intermediates in its backward.
pub(super) struct Gelu;

impl candle_core::CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "pbrl-gelu"
    }

    fn cpu_fwd(
        &self,
        s: &candle_core::CpuStorage,
        l: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let x = f32_slice(s, l, self.name())?;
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
pub(super) struct GeluGrad;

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
        let x = f32_slice(s1, l1, self.name())?;
        let g = f32_slice(s2, l2, self.name())?;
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
