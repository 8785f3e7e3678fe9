//! `pbrl-fuzz`: fuzzes the readers of untrusted files and prints what it found per reader.
//!
//! ```text
//! cargo run --release -p pbrl-fuzz -- --seconds 600            # every reader, 10 min each
//! cargo run --release -p pbrl-fuzz -- --target npz --iterations 100000 --seed 7
//! ```

use std::path::PathBuf;

use clap::Parser;

#[global_allocator]
static ALLOC: pbrl_fuzz::CountingAlloc = pbrl_fuzz::CountingAlloc;

/// Mutation fuzzing of pbrl's file readers.
#[derive(Debug, Parser)]
#[command(name = "pbrl-fuzz", version, about)]
struct Args {
    /// Readers to fuzz (comma-separated; default: all).
    #[arg(long, value_delimiter = ',')]
    target: Vec<String>,
    /// Seconds per reader.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Inputs per reader at most.
    #[arg(long, default_value_t = u64::MAX)]
    iterations: u64,
    /// The mutator's seed (a run is reproducible from it).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Runs the (one) `--target` reader once on this file and says what happened: a kept
    /// finding replayed.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Where findings and the current input go.
    #[arg(long, default_value = "target/fuzz")]
    out: PathBuf,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let all = pbrl_fuzz::targets()?;
    for t in &args.target {
        anyhow::ensure!(
            all.iter().any(|a| a.name == t),
            "unknown --target `{t}`; expected one of {}",
            all.iter().map(|a| a.name).collect::<Vec<_>>().join(", ")
        );
    }
    if let Some(file) = &args.replay {
        anyhow::ensure!(
            args.target.len() == 1,
            "--replay needs exactly one --target"
        );
        let t = all
            .iter()
            .find(|t| t.name == args.target[0])
            .expect("checked above");
        let r = pbrl_fuzz::replay(t, file);
        println!(
            "{}: {} in {:.3} s, largest allocation {:.1} MiB",
            file.display(),
            r.outcome,
            r.seconds,
            r.largest_allocation as f64 / (1 << 20) as f64
        );
        return Ok(());
    }
    println!(
        "| reader | inputs | inputs/s | accepted | refused | panics | hangs (> {} s) | allocations > {} MiB | largest allocation | slowest input |",
        pbrl_fuzz::HANG_SECONDS,
        pbrl_fuzz::ALLOCATION_BOUND >> 20
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut findings = 0;
    for t in all
        .iter()
        .filter(|t| args.target.is_empty() || args.target.iter().any(|n| n == t.name))
    {
        let r = pbrl_fuzz::fuzz(t, args.iterations, args.seconds, args.seed, &args.out)?;
        findings += r.panics + r.hangs + r.big_allocations;
        println!(
            "| {} | {} | {:.0} | {} | {} | {} | {} | {} | {:.1} MiB | {:.3} s |",
            r.target,
            r.inputs,
            r.inputs as f64 / r.seconds.max(1e-9),
            r.accepted,
            r.refused,
            r.panics,
            r.hangs,
            r.big_allocations,
            r.largest_allocation as f64 / (1 << 20) as f64,
            r.slowest_seconds
        );
    }
    anyhow::ensure!(
        findings == 0,
        "{findings} findings; inputs kept under {}",
        args.out.display()
    );
    Ok(())
}
