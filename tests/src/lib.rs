//! Helpers shared by pbrl's cross-crate tests.
#![warn(missing_docs)]

use serde_json::Value;

/// Rounds every float in `v` to `digits` decimals, so snapshots do not depend on the last
/// bits of floating-point arithmetic.
pub fn round_floats(v: &Value, digits: i32) -> Value {
    match v {
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(0.0);
            let k = 10f64.powi(digits);
            let r = (x * k).round() / k;
            // -0.0 and 0.0 print differently; normalise.
            serde_json::json!(if r == 0.0 { 0.0 } else { r })
        }
        Value::Array(a) => Value::Array(a.iter().map(|x| round_floats(x, digits)).collect()),
        Value::Object(o) => Value::Object(
            o.iter()
                .map(|(k, x)| (k.clone(), round_floats(x, digits)))
                .collect(),
        ),
        other => other.clone(),
    }
}
