//! Criterion benchmarks: `cargo bench -p pbrl-benches`.
#![allow(missing_docs)] // criterion's macros generate undocumented items

use criterion::{criterion_group, criterion_main};

mod chain;
mod iql;
mod reward_model;

criterion_group!(benches, chain::bench, iql::bench, reward_model::bench);
criterion_main!(benches);
