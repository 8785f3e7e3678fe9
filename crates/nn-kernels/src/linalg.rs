//! A checked, safe wrapper around the `gemm` crate's single-precision kernel.
//!
//! All matrices are row-major and contiguous; transposition is expressed through strides,
//! so `Aᵀ·B` and `A·Bᵀ` cost no copy. The wrapper checks every slice length before the one
//! `unsafe` call, which is therefore sound for any input.
#![allow(unsafe_code)]

use std::time::Instant;

/// Whether an operand is used as stored or transposed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transpose {
    /// Use the matrix as stored.
    No,
    /// Use its transpose.
    Yes,
}

/// The family of micro-kernels the fp32 products ([`matmul`], and candle's CPU matmul,
/// which calls the same `gemm` crate) run on in this process: `gemm` picks it at run time
/// from the CPU's features, and this mirrors its rule. `"avx512f"` on x86-64 with AVX-512F
/// (the workspace turns on gemm's `x86-v4` feature for these kernels), else `"fma"` on x86-64
/// with FMA, `"neon"` on aarch64 with NEON, else `"scalar"`.
///
/// Same inputs on the same family and cache sizes (gemm also blocks a product by the
/// caches) give the same digits; two families sum in a different order, so a result computed
/// on one need not match the other's to the last bit. Results record it beside the CPU's
/// name, which does not tell the two apart under a hypervisor (a masked `AMD EPYC` is
/// either).
pub fn fp32_gemm_kernels() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if std::is_x86_feature_detected!("fma") {
            return "fma";
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        if std::arch::is_aarch64_feature_detected!("neon") {
            return "neon";
        }
    }
    "scalar"
}

/// `C = op(A)·op(B)` (or `C += op(A)·op(B)` when `accumulate`), with `C` of shape `[m, n]`.
///
/// `op(A)` is `[m, k]`: `A` is stored `[m, k]` (`Transpose::No`) or `[k, m]` (`Yes`).
/// `op(B)` is `[k, n]`: `B` is stored `[k, n]` or `[n, k]`. Runs single-threaded (one
/// learner per core is this project's thread policy).
///
/// # Panics
/// When a slice length does not match its shape; a programming error, never user input.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    c: &mut [f32],
    a: &[f32],
    ta: Transpose,
    b: &[f32],
    tb: Transpose,
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    matmul_threads(c, a, ta, b, tb, m, k, n, accumulate, 1);
}

/// [`matmul`] on up to `threads` threads of rayon's pool (the gemm crate splits the output
/// into blocks); `threads = 1` is [`matmul`]. Worth it only for large products.
#[allow(clippy::too_many_arguments)]
pub fn matmul_threads(
    c: &mut [f32],
    a: &[f32],
    ta: Transpose,
    b: &[f32],
    tb: Transpose,
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
    threads: usize,
) {
    assert_eq!(c.len(), m * n, "matmul: C must be {m}x{n}");
    assert_eq!(a.len(), m * k, "matmul: A must hold {m}x{k}");
    assert_eq!(b.len(), k * n, "matmul: B must hold {k}x{n}");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c.fill(0.0);
        }
        return;
    }
    let (lhs_rs, lhs_cs) = match ta {
        Transpose::No => (k as isize, 1),
        Transpose::Yes => (1, m as isize),
    };
    let (rhs_rs, rhs_cs) = match tb {
        Transpose::No => (n as isize, 1),
        Transpose::Yes => (1, k as isize),
    };
    // SAFETY: the asserts above guarantee that every element addressed by the strides lies
    // inside its slice: C spans m·n, op(A) addresses i·lhs_rs + p·lhs_cs < m·k for
    // i < m, p < k in either layout, and op(B) likewise < k·n. `c` is borrowed mutably and
    // cannot alias `a` or `b`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            lhs_cs,
            lhs_rs,
            b.as_ptr(),
            rhs_cs,
            rhs_rs,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            if threads > 1 {
                gemm::Parallelism::Rayon(threads)
            } else {
                gemm::Parallelism::None
            },
        );
    }
}

/// The machine's single-threaded sgemm rate in GFLOP/s on `n×n` matrices, measured for at
/// least `min_seconds` (the reference for the benchmarks' FLOP-rate figures).
pub fn measure_sgemm_gflops(n: usize, min_seconds: f64) -> f64 {
    let a: Vec<f32> = (0..n * n).map(|i| ((i % 7) as f32) * 0.1).collect();
    let b = a.clone();
    let mut c = vec![0.0; n * n];
    matmul(&mut c, &a, Transpose::No, &b, Transpose::No, n, n, n, false);
    let start = Instant::now();
    let mut reps = 0u64;
    while start.elapsed().as_secs_f64() < min_seconds || reps < 3 {
        matmul(&mut c, &a, Transpose::No, &b, Transpose::No, n, n, n, false);
        reps += 1;
    }
    let secs = start.elapsed().as_secs_f64();
    2.0 * (n as f64).powi(3) * reps as f64 / secs / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fp32_kernel_family_is_one_gemm_has_and_follows_the_cpu() {
        let family = fp32_gemm_kernels();
        assert!(
            ["avx512f", "fma", "neon", "scalar"].contains(&family),
            "{family}"
        );
        #[cfg(target_arch = "x86_64")]
        assert_eq!(
            family == "avx512f",
            std::is_x86_feature_detected!("avx512f"),
            "AVX-512F present exactly when the family says so"
        );
    }

    fn naive(
        a: &[f32],
        ta: Transpose,
        b: &[f32],
        tb: Transpose,
        m: usize,
        k: usize,
        n: usize,
    ) -> Vec<f32> {
        let at = |i: usize, p: usize| match ta {
            Transpose::No => a[i * k + p],
            Transpose::Yes => a[p * m + i],
        };
        let bt = |p: usize, j: usize| match tb {
            Transpose::No => b[p * n + j],
            Transpose::Yes => b[j * k + p],
        };
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| at(i, p) * bt(p, j)).sum();
            }
        }
        c
    }

    #[test]
    fn all_transpose_combinations_match_the_naive_product() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        for ta in [Transpose::No, Transpose::Yes] {
            for tb in [Transpose::No, Transpose::Yes] {
                let want = naive(&a, ta, &b, tb, m, k, n);
                let mut c = vec![1.0; m * n];
                matmul(&mut c, &a, ta, &b, tb, m, k, n, false);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - y).abs() < 1e-5, "{ta:?} {tb:?}: {x} vs {y}");
                }
                matmul(&mut c, &a, ta, &b, tb, m, k, n, true);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - 2.0 * y).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn empty_inner_dimension_zeroes_or_keeps() {
        let mut c = vec![3.0; 4];
        matmul(
            &mut c,
            &[],
            Transpose::No,
            &[],
            Transpose::No,
            2,
            0,
            2,
            true,
        );
        assert_eq!(c, vec![3.0; 4]);
        matmul(
            &mut c,
            &[],
            Transpose::No,
            &[],
            Transpose::No,
            2,
            0,
            2,
            false,
        );
        assert_eq!(c, vec![0.0; 4]);
    }
}
