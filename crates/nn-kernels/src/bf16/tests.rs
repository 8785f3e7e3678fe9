use super::*;
use crate::rng::SplitMix64;

fn random(len: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut rng = SplitMix64::new(seed);
    (0..len)
        .map(|_| (rng.uniform() * 2.0 - 1.0) * scale)
        .collect()
}

/// `op(A)·op(B)` in f64 and `|op(A)|·|op(B)|`, from the fp32 inputs.
#[allow(clippy::too_many_arguments)]
fn exact(
    a: &[f32],
    ta: Transpose,
    b: &[f32],
    tb: Transpose,
    m: usize,
    k: usize,
    n: usize,
) -> (Vec<f64>, Vec<f64>) {
    let at = |i: usize, p: usize| match ta {
        Transpose::No => a[i * k + p],
        Transpose::Yes => a[p * m + i],
    } as f64;
    let bt = |p: usize, j: usize| match tb {
        Transpose::No => b[p * n + j],
        Transpose::Yes => b[j * k + p],
    } as f64;
    let mut c = vec![0.0; m * n];
    let mut mag = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            for p in 0..k {
                c[i * n + j] += at(i, p) * bt(p, j);
                mag[i * n + j] += (at(i, p) * bt(p, j)).abs();
            }
        }
    }
    (c, mag)
}

fn paths() -> Vec<KernelPath> {
    [KernelPath::Amx, KernelPath::Avx512Bf16, KernelPath::Fp32]
        .into_iter()
        .filter(|&p| with_kernel_path(p, || ()).is_some())
        .collect()
}

#[test]
fn every_path_and_layout_stays_within_the_derived_bound() {
    let shapes = [
        (1, 1, 1),
        (37, 45, 19),
        (16, 32, 16),
        (64, 17, 256),
        (256, 256, 1),
        (33, 300, 70),
    ];
    for path in paths() {
        for &(m, k, n) in &shapes {
            for ta in [Transpose::No, Transpose::Yes] {
                for tb in [Transpose::No, Transpose::Yes] {
                    let a = random(m * k, (m * 31 + k) as u64, 1.5);
                    let b = random(k * n, (n * 7 + k) as u64, 0.7);
                    let c0 = random(m * n, 99, 2.0);
                    let (want, mag) = exact(&a, ta, &b, tb, m, k, n);
                    let eps = bf16_error_bound(k);
                    for accumulate in [false, true] {
                        let mut c = c0.clone();
                        with_kernel_path(path, || {
                            matmul_precision(
                                Precision::Bf16,
                                &mut c,
                                &a,
                                ta,
                                &b,
                                tb,
                                m,
                                k,
                                n,
                                accumulate,
                            )
                        });
                        for idx in 0..m * n {
                            let base = if accumulate { c0[idx] as f64 } else { 0.0 };
                            let err = (c[idx] as f64 - (want[idx] + base)).abs();
                            let bound =
                                eps * (mag[idx] + base.abs()) + (k + 1) as f64 * 2f64.powi(-126);
                            assert!(
                                err <= bound,
                                "{path} {m}x{k}x{n} {ta:?}/{tb:?} acc={accumulate} [{idx}]: error {err:e} > bound {bound:e}"
                            );
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn the_bound_is_tight_enough_to_tell_bf16_from_fp32() {
    // A bf16 product must actually round: its error exceeds what fp32 summation alone
    // allows, so a kernel silently running in fp32 would not pass as bf16 (and vice versa
    // the bound is not vacuous).
    let (m, k, n) = (32, 64, 32);
    let a = random(m * k, 1, 1.0);
    let b = random(k * n, 2, 1.0);
    let (want, mag) = exact(&a, Transpose::No, &b, Transpose::No, m, k, n);
    for path in paths().into_iter().filter(|&p| p != KernelPath::Fp32) {
        let mut c = vec![0.0; m * n];
        with_kernel_path(path, || {
            matmul_precision(
                Precision::Bf16,
                &mut c,
                &a,
                Transpose::No,
                &b,
                Transpose::No,
                m,
                k,
                n,
                false,
            )
        });
        let worst = (0..m * n)
            .map(|i| (c[i] as f64 - want[i]).abs() / mag[i])
            .fold(0.0, f64::max);
        let fp32_only = (k + 1) as f64 * 2f64.powi(-24);
        assert!(
            worst > fp32_only,
            "{path}: relative error {worst:e} looks like fp32"
        );
        assert!(worst <= bf16_error_bound(k), "{path}: {worst:e}");
    }
}

#[test]
fn same_inputs_same_path_same_bits() {
    let (m, k, n) = (48, 80, 40);
    let a = random(m * k, 5, 1.0);
    let b = random(k * n, 6, 1.0);
    for path in paths() {
        let run = || {
            let mut c = vec![0.0; m * n];
            with_kernel_path(path, || {
                matmul_precision(
                    Precision::Bf16,
                    &mut c,
                    &a,
                    Transpose::Yes,
                    &b,
                    Transpose::No,
                    m,
                    k,
                    n,
                    false,
                )
            });
            c.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        assert_eq!(run(), run(), "{path}");
    }
}

#[test]
fn fp32_precision_is_the_fp32_product() {
    let (m, k, n) = (9, 13, 7);
    let a = random(m * k, 3, 1.0);
    let b = random(k * n, 4, 1.0);
    let mut want = vec![0.0; m * n];
    matmul(
        &mut want,
        &a,
        Transpose::No,
        &b,
        Transpose::Yes,
        m,
        k,
        n,
        false,
    );
    let mut got = vec![0.0; m * n];
    matmul_precision(
        Precision::Fp32,
        &mut got,
        &a,
        Transpose::No,
        &b,
        Transpose::Yes,
        m,
        k,
        n,
        false,
    );
    assert_eq!(want, got);
}

#[test]
fn vector_and_scalar_rounding_agree_bit_for_bit() {
    let mut values = random(4099, 11, 1e3);
    values.extend([
        0.0,
        -0.0,
        1.0,
        f32::MAX,
        f32::MIN,
        f32::MIN_POSITIVE,
        f32::MIN_POSITIVE / 4.0,
        -f32::MIN_POSITIVE / 3.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        -f32::NAN,
        f32::from_bits(0x3f80_8000), // a tie: rounds to even (1.0)
        f32::from_bits(0x3f81_8000), // a tie: rounds up to even
        f32::from_bits(0x3f80_8001),
        f32::from_bits(0x7f7f_ffff),
    ]);
    let scalar: Vec<u16> = values.iter().map(|&v| hw::bf16_bits(v)).collect();
    assert_eq!(scalar[4099 + 12], 0x3f80);
    assert_eq!(scalar[4099 + 13], 0x3f82);
    assert_eq!(scalar[4099 + 14], 0x3f81);
    assert_eq!(scalar[4099 + 6], 0, "denormals become zero");
    assert_eq!(
        scalar[4099 + 15],
        0x7f80,
        "the largest float rounds to infinity"
    );
    if let Some(simd) = hw::Avx512Bf16::detect() {
        use super::pack::{Rounding, Scalar};
        let v = hw::SimdRounding(simd);
        for block in values.chunks(32) {
            let x: [f32; 32] = std::array::from_fn(|i| block.get(i).copied().unwrap_or(0.5));
            assert_eq!(Scalar.bf16_32(&x), v.bf16_32(&x), "{x:?}");
            let (lo, hi): ([f32; 16], [f32; 16]) = (
                std::array::from_fn(|i| x[i]),
                std::array::from_fn(|i| x[16 + i]),
            );
            assert_eq!(Scalar.bf16_pairs(&lo, &hi), v.bf16_pairs(&lo, &hi), "{x:?}");
        }
        let block: [[u16; 32]; 16] =
            std::array::from_fn(|r| std::array::from_fn(|c| (r * 32 + c) as u16));
        let (mut want, mut got) = (vec![0u16; 512], vec![0u16; 512]);
        Scalar.transpose_pairs(&block, &mut want);
        v.transpose_pairs(&block, &mut got);
        assert_eq!(want, got, "the vector transpose");
        assert_eq!(
            &want[..4],
            &[0, 1, 32, 33],
            "row 0 starts with pair 0 of rows 0 and 1"
        );
    }
}

#[test]
fn kernel_cap_parses_and_names_bad_values() {
    assert_eq!(kernel_cap(None), Ok(None));
    assert_eq!(kernel_cap(Some("auto")), Ok(None));
    assert_eq!(kernel_cap(Some("fp32")), Ok(Some(KernelPath::Fp32)));
    assert_eq!(
        kernel_cap(Some("avx512-bf16")),
        Ok(Some(KernelPath::Avx512Bf16))
    );
    let err = kernel_cap(Some("gpu")).unwrap_err();
    assert!(
        err.contains("PBRL_KERNELS=gpu") && err.contains("avx512-bf16"),
        "{err}"
    );
    assert_eq!("bf16".parse::<Precision>(), Ok(Precision::Bf16));
    assert!("half"
        .parse::<Precision>()
        .unwrap_err()
        .contains("fp32 or bf16"));
}
