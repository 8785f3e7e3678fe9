//! GELU with the tanh approximation (GPT-2's), its value and derivative at one point: the
//! one definition every fused op and the block use.

use crate::lanes::fast_tanh;

/// `√(2/π)`.
const GELU_C: f32 = 0.797_884_6;
/// The cubic coefficient of GELU's tanh approximation.
const GELU_A: f32 = 0.044_715;

/// GELU with the tanh approximation at one point.
#[inline]
pub fn gelu_value(v: f32) -> f32 {
    0.5 * v * (1.0 + fast_tanh(GELU_C * (v + GELU_A * v * v * v)))
}

/// The derivative of [`gelu_value`].
#[inline]
pub fn gelu_derivative(v: f32) -> f32 {
    let t = fast_tanh(GELU_C * (v + GELU_A * v * v * v));
    let dt = (1.0 - t * t) * GELU_C * (1.0 + 3.0 * GELU_A * v * v);
    0.5 * (1.0 + t) + 0.5 * v * dt
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derivative_matches_central_differences() {
        for i in -60..60 {
            let v = i as f32 / 10.0;
            let h = 1e-2f32;
            let fd = (f64::from(gelu_value(v + h)) - f64::from(gelu_value(v - h)))
                / (2.0 * f64::from(h));
            assert!((f64::from(gelu_derivative(v)) - fd).abs() < 2e-3, "at {v}");
        }
        assert_eq!(gelu_value(0.0), 0.0);
    }
}
