//! pbrl's benchmarks live in `bench_main.rs` (criterion, `harness = false`); run them with
//! `cargo bench -p pbrl-benches`. The PyTorch reference scripts go under `reference/`.
#![warn(missing_docs)]
