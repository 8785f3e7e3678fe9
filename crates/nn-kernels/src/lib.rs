//! # nn-kernels
//!
//! Fast CPU building blocks shared by pbrl's learners. Small networks (2×256 MLPs at batch
//! 256) are dominated by per-op overhead in a general tensor library: every op allocates a
//! fresh buffer and autograd records a graph. Here the forward and backward passes of a
//! ReLU MLP are written out once, run on the `gemm` crate's kernels (AVX-512 where the CPU
//! has it) and reuse buffers across steps, and *M* independent networks ("members": IQL
//! agents, twin critics, ensemble members) are stacked in one flat parameter vector so that
//! one call trains them all.
//!
//! ```
//! use nn_kernels::{Adam, AdamConfig, MlpShape, StackedMlp, MlpWorkspace, SplitMix64};
//!
//! let shape = MlpShape::new(3, &[16, 16], 1);
//! let mut rng = SplitMix64::new(7);
//! let mut net = StackedMlp::new(shape, 2, 1, &mut rng);   // 2 members, own inputs
//! let mut ws = MlpWorkspace::new(&net, 4);                 // batch 4
//! let x = vec![0.5_f32; 2 * 4 * 3];
//! net.forward(&x, &mut ws);
//! let d_out = vec![1.0_f32; 2 * 4];
//! let mut grads = vec![0.0; net.params().len()];
//! net.backward(&x, &mut ws, &d_out, &mut grads);
//! let mut adam = Adam::new(AdamConfig::default(), net.params().len());
//! adam.step(net.params_mut(), &grads, 1e-3);
//! assert_eq!(ws.output(&net).len(), 2 * 4);
//! ```
#![warn(missing_docs)]

pub mod activation;
pub mod adam;
pub mod affine;
pub mod bf16;
pub mod denormals;
pub mod device;
pub mod dropout;
pub mod lanes;
pub mod linalg;
pub mod mlp;
pub mod rng;
pub mod rows;

pub use activation::{gelu_derivative, gelu_value};
pub use adam::{Adam, AdamConfig, AdamState};
pub use affine::{affine, affine_grad_input, affine_grad_params, gemm_threads};
pub use bf16::{
    bf16_error_bound, kernel_path, matmul_precision, round_to_bf16, KernelPath, Precision,
};
pub use denormals::{denormals_flushed, flush_denormals, FlushDenormals};
pub use device::{ComputeDevice, DeviceNameError};
pub use dropout::DropoutMask;
pub use lanes::{fast_exp, fast_tanh, lane_dot, lane_max, lane_sum};
pub use linalg::{fp32_gemm_kernels, matmul, matmul_threads, measure_sgemm_gflops, Transpose};
pub use mlp::{MlpShape, MlpWorkspace, StackedMlp};
pub use rng::SplitMix64;
pub use rows::{ln_rows, ln_rows_backward, row_stats, softmax_in_place};
