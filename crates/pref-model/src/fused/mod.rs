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
//! tests (`tests.rs`). On other devices the callers use the compositions. One op per file; the
//! raw slice kernels they run (affine layers, row norms, softmax, GELU, lane sums, the dropout
//! hash) live in `nn-kernels`.

mod attention;
mod block;
mod dropout;
mod gelu;
mod layer_norm;
mod linear;
mod linear_gelu;
mod mlp;
mod softmax;
#[cfg(test)]
pub(crate) mod tests;

pub use attention::{attention, KeepRows};
pub use block::{transformer_block, BlockPool, BlockShape};
pub use dropout::{dropout, residual_dropout};
pub use gelu::gelu;
pub use layer_norm::layer_norm;
pub use linear::linear;
pub use linear_gelu::linear_gelu;
pub use mlp::{stacked_mlp, WorkspacePool};
pub use softmax::softmax_with_bias;

use candle_core::{CpuStorage, Layout};

/// The contiguous f32 data of a CPU tensor's storage, or an error naming the op.
pub(crate) fn f32_slice<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    op: &str,
) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        (CpuStorage::F32(_), None) => candle_core::bail!("{op}: input must be contiguous"),
        _ => candle_core::bail!("{op}: only f32 is supported"),
    }
}
