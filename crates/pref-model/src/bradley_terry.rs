//! The Bradley–Terry preference model, the single source of truth for Eq. 6:
//! `P(x¹ ≻ x²) = σ(R(x¹) − R(x²))` and the cross-entropy
//! `−y log P − (1 − y) log(1 − P)` with `y ∈ {1, 0, ½}` (first, second, tie).

/// The logistic function, stable for large `|x|`.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// `log(1 + e^x)`, stable for large `|x|`.
pub fn softplus(x: f64) -> f64 {
    if x > 0.0 {
        x + (-x).exp().ln_1p()
    } else {
        x.exp().ln_1p()
    }
}

/// Probability that the first item is preferred given the score margin `R(x¹) − R(x²)`.
pub fn preference_probability(margin: f64) -> f64 {
    sigmoid(margin)
}

/// Cross-entropy of Eq. 6 for one pair with target `y = P(first preferred)`:
/// `y·softplus(−m) + (1 − y)·softplus(m)`.
pub fn cross_entropy(margin: f64, target: f64) -> f64 {
    target * softplus(-margin) + (1.0 - target) * softplus(margin)
}

/// Derivative of [`cross_entropy`] with respect to the margin: `σ(m) − y`.
pub fn cross_entropy_grad(margin: f64, target: f64) -> f64 {
    sigmoid(margin) - target
}

/// Mean cross-entropy and accuracy (over non-tie labels) of margins against targets.
pub fn loss_and_accuracy(margins: impl Iterator<Item = f64>, targets: &[f64]) -> (f64, f64) {
    let (mut loss, mut right, mut decided, mut n) = (0.0, 0usize, 0usize, 0usize);
    for (m, &y) in margins.zip(targets) {
        loss += cross_entropy(m, y);
        n += 1;
        if y != 0.5 {
            decided += 1;
            if (m > 0.0) == (y > 0.5) {
                right += 1;
            }
        }
    }
    let acc = if decided == 0 {
        1.0
    } else {
        right as f64 / decided as f64
    };
    (loss / n.max(1) as f64, acc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loss_is_stable_and_its_gradient_matches_finite_differences() {
        for &(m, y) in &[
            (0.3, 1.0),
            (-2.0, 0.0),
            (1.5, 0.5),
            (800.0, 1.0),
            (-800.0, 1.0),
        ] {
            let l = cross_entropy(m, y);
            assert!(l.is_finite() && l >= 0.0);
            if m.abs() < 10.0 {
                let h = 1e-6;
                let fd = (cross_entropy(m + h, y) - cross_entropy(m - h, y)) / (2.0 * h);
                assert!((fd - cross_entropy_grad(m, y)).abs() < 1e-6);
            }
        }
        assert!((cross_entropy(-800.0, 1.0) - 800.0).abs() < 1e-9);
        assert!((preference_probability(0.0) - 0.5).abs() < 1e-15);
    }
}
