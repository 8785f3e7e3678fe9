//! A short seeded fuzz run of every reader (the CI share of `pbrl-fuzz`): no panic, no hang,
//! no allocation above the bound.
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

#[global_allocator]
static ALLOC: pbrl_fuzz::CountingAlloc = pbrl_fuzz::CountingAlloc;

#[test]
fn every_reader_survives_a_short_seeded_fuzz_run() {
    let out = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    for t in pbrl_fuzz::targets().unwrap() {
        let r = pbrl_fuzz::fuzz(&t, 1500, 60.0, 1, out.path()).unwrap();
        assert!(r.inputs > 0, "{}: no input ran", r.target);
        assert!(
            r.refused > 0,
            "{}: the mutations never broke a file: {r:?}",
            r.target
        );
        if r.panics + r.hangs + r.big_allocations > 0 {
            failures.push(format!("{r:?}"));
        }
    }
    assert!(
        failures.is_empty(),
        "findings (inputs under {}):\n{}",
        out.keep().display(),
        failures.join("\n")
    );
}
