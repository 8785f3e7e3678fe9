//! Every fused op against the composition of candle's own ops and against finite
//! differences.

use std::sync::Arc;

use nn_kernels::MlpShape;

use candle_core::{Device, Tensor, Var};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::*;
use crate::nn::{softmax_last, BatchedLayerNorm, Params};

pub(crate) fn random(shape: &[usize], seed: u64) -> Tensor {
    let mut rng = StdRng::seed_from_u64(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

pub(crate) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

/// A scalar loss `Σ f(x)·probe` with a fixed random probe, so every output entry counts.
fn loss(y: &Tensor, seed: u64) -> Tensor {
    let probe = random(y.dims(), seed);
    (y * probe).unwrap().sum_all().unwrap()
}

/// Central finite differences of `f` w.r.t. `var` on `count` entries, against the
/// autograd gradient; returns the largest relative error.
fn finite_difference_error(var: &Var, f: &dyn Fn() -> Tensor, count: usize, eps: f32) -> f32 {
    let grads = f().backward().unwrap();
    let analytic: Vec<f32> = grads
        .get(var.as_tensor())
        .expect("no gradient")
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let base: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
    let shape = var.as_tensor().dims().to_vec();
    let mut worst = 0.0f32;
    let step = (base.len() / count).max(1);
    for i in (0..base.len()).step_by(step) {
        let at = |delta: f32| {
            let mut v = base.clone();
            v[i] += delta;
            var.set(&Tensor::from_vec(v, shape.as_slice(), &Device::Cpu).unwrap())
                .unwrap();
            f().to_scalar::<f32>().unwrap()
        };
        let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
        let err = (numeric - analytic[i]).abs() / (1.0 + numeric.abs().max(analytic[i].abs()));
        worst = worst.max(err);
    }
    var.set(&Tensor::from_vec(base, shape.as_slice(), &Device::Cpu).unwrap())
        .unwrap();
    worst
}

/// Tolerances of [`check_against_composition`].
pub(crate) struct Tolerance {
    /// Largest value difference from the composition.
    pub(crate) value: f32,
    /// Largest gradient difference from the composition.
    pub(crate) grad: f32,
    /// Finite-difference step.
    pub(crate) step: f32,
    /// Largest relative finite-difference error.
    pub(crate) fd: f32,
}

/// Checks a fused op against the composition of candle ops it replaces: the values, every
/// variable's gradient of a random projection of the output, and central finite
/// differences of the fused op.
pub(crate) fn check_against_composition(
    fused: &dyn Fn() -> Tensor,
    composed: &dyn Fn() -> Tensor,
    vars: &[(String, Var)],
    tol: Tolerance,
) {
    let (f, c) = (fused(), composed());
    let d = max_abs_diff(&f, &c);
    assert!(d < tol.value, "values differ from the composition by {d}");
    let g_f = loss(&f, 9).backward().unwrap();
    let g_c = loss(&c, 9).backward().unwrap();
    for (name, v) in vars {
        let d = max_abs_diff(
            g_f.get(v.as_tensor()).expect("no gradient"),
            g_c.get(v.as_tensor()).expect("no gradient"),
        );
        assert!(
            d < tol.grad,
            "{name}: gradient differs from the composition by {d}"
        );
        let err = finite_difference_error(v, &|| loss(&fused(), 9), 30, tol.step);
        assert!(err < tol.fd, "{name}: finite-difference error {err}");
    }
}

/// Moves every parameter off its initial value (layer norms start at gain 1, bias 0) so
/// that its gradient is generic.
pub(crate) fn perturb(params: &Params, seed: u64) {
    for (i, (_, v)) in params.named().iter().enumerate() {
        let t = (v.as_tensor() + random(v.as_tensor().dims(), seed + i as u64)).unwrap();
        v.set(&t).unwrap();
    }
}

pub(crate) fn named(x: &Var, params: &Params) -> Vec<(String, Var)> {
    let mut v = vec![("input".to_string(), x.clone())];
    v.extend(params.named().iter().cloned());
    v
}

#[test]
fn layer_norm_matches_the_composition_and_finite_differences() {
    let (m, n, d) = (2, 7, 12);
    let mut params = Params::new();
    let ln = BatchedLayerNorm::new(&mut params, "ln", m, d, &Device::Cpu).unwrap();
    perturb(&params, 10);
    let x = Var::from_tensor(&(random(&[m, n, d], 1) * 3.0).unwrap()).unwrap();
    check_against_composition(
        &|| ln.forward(x.as_tensor()).unwrap(),
        &|| ln.forward_composed(x.as_tensor()).unwrap(),
        &named(&x, &params),
        Tolerance {
            value: 1e-5,
            grad: 1e-4,
            step: 1e-2,
            fd: 2e-2,
        },
    );
}

#[test]
fn linear_matches_the_composition_and_finite_differences() {
    let (m, n, i, o) = (2, 6, 5, 4);
    let mut params = Params::new();
    let mut rng = StdRng::seed_from_u64(11);
    let lin =
        crate::nn::BatchedLinear::new(&mut params, "lin", m, i, o, &mut rng, &Device::Cpu).unwrap();
    let x = Var::from_tensor(&random(&[m, n, i], 12)).unwrap();
    check_against_composition(
        &|| lin.forward(x.as_tensor()).unwrap(),
        &|| lin.forward_composed(x.as_tensor()).unwrap(),
        &named(&x, &params),
        Tolerance {
            value: 1e-5,
            grad: 1e-5,
            step: 1e-2,
            fd: 1e-2,
        },
    );
}

#[test]
fn linear_gelu_matches_the_composition_and_finite_differences() {
    let (m, n, i, o) = (2, 6, 5, 7);
    let mut params = Params::new();
    let mut rng = StdRng::seed_from_u64(14);
    let lin =
        crate::nn::BatchedLinear::new(&mut params, "ff", m, i, o, &mut rng, &Device::Cpu).unwrap();
    let x = Var::from_tensor(&(random(&[m, n, i], 15) * 2.0).unwrap()).unwrap();
    check_against_composition(
        &|| lin.forward_gelu(x.as_tensor()).unwrap(),
        &|| lin.forward_composed(x.as_tensor()).unwrap().gelu().unwrap(),
        &named(&x, &params),
        Tolerance {
            value: 1e-5,
            grad: 1e-4,
            step: 1e-2,
            fd: 1e-2,
        },
    );
}

#[test]
fn residual_dropout_is_x_plus_the_dropout_of_y() {
    let x = Var::from_tensor(&random(&[2, 40, 6], 16)).unwrap();
    let y = Var::from_tensor(&random(&[2, 40, 6], 17)).unwrap();
    let vars = [("x".to_string(), x.clone()), ("y".to_string(), y.clone())];
    check_against_composition(
        &|| residual_dropout(x.as_tensor(), y.as_tensor(), 0.2, 3).unwrap(),
        &|| (x.as_tensor() + dropout(y.as_tensor(), 0.2, 3).unwrap()).unwrap(),
        &vars,
        Tolerance {
            value: 1e-6,
            grad: 1e-6,
            step: 1e-2,
            fd: 1e-2,
        },
    );
}

#[test]
fn dropout_keeps_its_rate_and_its_mask_in_the_backward_pass() {
    let x = Var::from_tensor(&(random(&[4, 250, 10], 20) + 2.0).unwrap()).unwrap();
    let y = dropout(x.as_tensor(), 0.1, 77).unwrap();
    let (xv, yv): (Vec<f32>, Vec<f32>) = (
        x.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
        y.flatten_all().unwrap().to_vec1().unwrap(),
    );
    let dropped = yv.iter().filter(|&&v| v == 0.0).count() as f64 / yv.len() as f64;
    assert!((dropped - 0.1).abs() < 0.01, "dropped fraction {dropped}");
    for (a, b) in xv.iter().zip(&yv) {
        assert!(*b == 0.0 || (b - a / 0.9).abs() < 1e-5);
    }
    // The gradient is the same mask: ∂(Σ y)/∂x = y / x elementwise.
    let g = y.sum_all().unwrap().backward().unwrap();
    let gv: Vec<f32> = g
        .get(x.as_tensor())
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    for ((a, b), d) in xv.iter().zip(&yv).zip(&gv) {
        assert!((d - b / a).abs() < 1e-5);
    }
    // Another seed, another mask; the same seed, the same mask.
    let other = dropout(x.as_tensor(), 0.1, 78).unwrap();
    assert!(max_abs_diff(&y, &other) > 0.0);
    let again = dropout(x.as_tensor(), 0.1, 77).unwrap();
    assert_eq!(max_abs_diff(&y, &again), 0.0);
}

#[test]
fn attention_matches_the_composition_and_finite_differences() {
    let (m, b, l, heads, e) = (2, 3, 6, 2, 8);
    // Causal mask plus a padded last step in segment 1.
    let mut bias = vec![0.0f32; b * l * l];
    for s in 0..b {
        for i in 0..l {
            for j in 0..l {
                if j > i || (s == 1 && j == l - 1) {
                    bias[(s * l + i) * l + j] = -1e9;
                }
            }
        }
    }
    let bias = Tensor::from_vec(bias, (b * l, l), &Device::Cpu).unwrap();
    let qkv = Var::from_tensor(&random(&[m, b * l, 3 * e], 30)).unwrap();
    let vars = [("qkv".to_string(), qkv.clone())];
    let composed = || {
        crate::transformer::attention_composed(qkv.as_tensor(), &bias, (m, b, l, heads), 0.0, None)
            .unwrap()
    };
    // With dropout the op is still a fixed function of qkv for a given seed: its finite
    // differences hold too (its composition draws other masks, so only p = 0 compares).
    for drop in [None, Some((0.3, 5))] {
        let fused = || attention(qkv.as_tensor(), &bias, heads, l, drop).unwrap();
        let value = if drop.is_none() { 1e-5 } else { f32::INFINITY };
        let grad = if drop.is_none() { 1e-5 } else { f32::INFINITY };
        check_against_composition(
            &fused,
            &composed,
            &vars,
            Tolerance {
                value,
                grad,
                step: 1e-2,
                fd: 1e-2,
            },
        );
    }
    let fused = attention(qkv.as_tensor(), &bias, heads, l, None).unwrap();
    let dropped = attention(qkv.as_tensor(), &bias, heads, l, Some((0.3, 5))).unwrap();
    assert!(
        max_abs_diff(&dropped, &fused) > 1e-3,
        "dropout had no effect"
    );
}

#[test]
fn softmax_with_bias_matches_the_composition_and_finite_differences() {
    let (a, r, c) = (3, 8, 5);
    let mut bias = random(&[r, c], 4).to_vec2::<f32>().unwrap();
    bias[2][3] = -1e9; // a masked key
    let bias = Tensor::new(bias, &Device::Cpu).unwrap();
    let x = Var::from_tensor(&(random(&[a, r, c], 3) * 2.0).unwrap()).unwrap();
    check_against_composition(
        &|| softmax_with_bias(x.as_tensor(), &bias).unwrap(),
        &|| {
            softmax_last(
                &x.as_tensor()
                    .broadcast_add(&bias.unsqueeze(0).unwrap())
                    .unwrap(),
            )
            .unwrap()
        },
        &[("logits".to_string(), x.clone())],
        Tolerance {
            value: 1e-6,
            grad: 1e-6,
            step: 1e-2,
            fd: 1e-2,
        },
    );
}

#[test]
fn stacked_mlp_matches_the_composition_and_finite_differences() {
    use crate::neural::MemberNet;
    let (m, n, obs, act) = (3, 9, 4, 2);
    let config = crate::MlpConfig {
        hidden: vec![8, 6],
        ..Default::default()
    };
    let mut params = Params::new();
    let mut rng = StdRng::seed_from_u64(6);
    let net =
        crate::MlpNet::build(&config, m, obs, act, &mut params, &mut rng, &Device::Cpu).unwrap();
    let shape = MlpShape::new(obs + act, &config.hidden, 1);
    let pool = Arc::new(WorkspacePool::default());
    for (x, label) in [
        (random(&[1, n, obs + act], 7), "shared input"),
        (random(&[m, n, obs + act], 8), "one input per member"),
    ] {
        let fused = |threads| {
            stacked_mlp(
                &net.flat_params().unwrap(),
                &x,
                (&shape, nn_kernels::Precision::Fp32),
                &pool,
                threads,
            )
        };
        let one = fused(1).unwrap();
        let two = fused(2).unwrap();
        assert_eq!(
            one.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            two.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            "{label}: thread count changed the result"
        );
        check_against_composition(
            &|| fused(1).unwrap(),
            &|| net.forward_composed(&x, None).unwrap(),
            params.named(),
            // Small steps: a larger one straddles ReLU kinks.
            Tolerance {
                value: 1e-5,
                grad: 1e-4,
                step: 1e-3,
                fd: 2e-2,
            },
        );
    }
}

#[test]
fn fused_gelu_matches_candle_in_value_and_gradient() {
    let x = Var::from_tensor(
        &Tensor::from_vec(
            (-40..40).map(|i| i as f32 / 8.0).collect::<Vec<f32>>(),
            80,
            &Device::Cpu,
        )
        .unwrap(),
    )
    .unwrap();
    let ours = gelu(x.as_tensor()).unwrap();
    let theirs = x.as_tensor().gelu().unwrap();
    let d = (&ours - &theirs)
        .unwrap()
        .abs()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d < 1e-5, "forward differs by {d}");
    let w = Tensor::from_vec(
        (0..80).map(|i| (i as f32).sin()).collect::<Vec<f32>>(),
        80,
        &Device::Cpu,
    )
    .unwrap();
    let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
    let g2 = (theirs * &w)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let (a, b) = (
        g1.get(x.as_tensor()).unwrap(),
        g2.get(x.as_tensor()).unwrap(),
    );
    let d = (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d < 1e-4, "gradient differs by {d}");
}
