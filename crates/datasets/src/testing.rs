//! Small fixtures for tests of this crate and of the crates above it.

use crate::dataset::{DatasetBuilder, OfflineDataset, Transition};

/// A 2-episode dataset (lengths 3 and 4) with rewards equal to 10·episode + step.
pub fn tiny() -> OfflineDataset {
    let mut b = DatasetBuilder::new(2, 1, true);
    for e in 0..2 {
        for t in 0..(3 + e) {
            let x = (10 * e + t) as f32;
            b.push(Transition {
                observation: &[x, -x],
                action: &[x / 10.0],
                next_observation: &[x + 1.0, -x - 1.0],
                reward: Some(x),
                terminal: false,
                timeout: t == 2 + e,
            })
            .expect("the fixture is valid");
        }
        b.end_episode();
    }
    b.finish("tiny", serde_json::json!({"kind": "test"}))
        .expect("the fixture is valid")
}
