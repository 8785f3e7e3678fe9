//! Criterion benchmarks: `cargo bench -p pbrl-benches`.

use criterion::{criterion_group, criterion_main, Criterion};

mod chain;

criterion_group!(benches, chain::bench);
criterion_main!(benches);
