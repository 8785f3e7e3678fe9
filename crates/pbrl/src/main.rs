//! The `pbrl` binary: flags → validated configs → library calls.

use std::process::ExitCode;

use clap::Parser;

/// mimalloc keeps freed tensor buffers for reuse instead of returning them to the kernel
/// (glibc's malloc maps and unmaps large buffers, and every fresh page costs a fault).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use pbrl::cli::{is_closed_pipe, run, Cli};

/// The allocator's one setting: freed memory stays mapped for reuse.
mod allocator {
    #![allow(unsafe_code)]

    /// `mi_option_purge_delay` in mimalloc v3's `mi_option_e` (mimalloc.h; libmimalloc-sys
    /// names no constant for it): milliseconds before freed memory goes back to the kernel,
    /// -1 never.
    const MI_OPTION_PURGE_DELAY: std::ffi::c_int = 15;

    unsafe extern "C" {
        fn mi_option_set(option: std::ffi::c_int, value: std::ffi::c_long);
    }

    /// Keep freed memory mapped for reuse. By default mimalloc hands freed pages back to the
    /// kernel after a delay and the next training step's tensors of the same sizes fault them
    /// in again, zeroed: a paper-size PT step at 32 pairs × 50 faults in ≈ 2 400 pages, and
    /// `pbrl bench reward-model --only "pt paper"` spent 6.5 s of 76 s in the kernel (397 000
    /// faults; 1.1 s and 1 400 faults with this setting). A learner's working set is the same
    /// every step, so holding its peak costs nothing it would not need again.
    pub fn keep_freed_memory() {
        // SAFETY: mimalloc allows setting an option at any time; this one takes an integer.
        unsafe { mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
    }
}

fn main() -> ExitCode {
    allocator::keep_freed_memory();
    // Results name the commit this binary was built from (build.rs reads it from git).
    if let Some(commit) = option_env!("PBRL_BUILD_COMMIT") {
        oprl_baselines::provenance::record_build(
            commit,
            option_env!("PBRL_BUILD_DIRTY") == Some("1"),
        );
    }
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if is_closed_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            // Even with stderr closed the exit status says it failed.
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "error: {}", pbrl::cli::error_message(&e));
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use pbrl::bench::{synthetic_dataset, synthetic_labels};
    use pref_model::{
        NeuralConfig, NeuralRewardModel, PreferenceLearner, TrainConfig, TransformerConfig,
        TransformerNet,
    };

    /// Minor page faults of this process so far (`/proc/self/stat`, field 10).
    fn minor_faults() -> u64 {
        let stat = std::fs::read_to_string("/proc/self/stat").expect("/proc/self/stat");
        // The fields after the command name, which is parenthesised and may hold spaces.
        let rest = &stat[stat.rfind(')').expect("stat has a command name") + 2..];
        rest.split(' ')
            .nth(7)
            .expect("minflt")
            .parse()
            .expect("minflt is a number")
    }

    /// The paper-size PT at 32 pairs × 50 steps allocates activations of 26 MB: without the
    /// setting each step faults in thousands of pages that the step before had freed.
    #[test]
    fn training_steps_reuse_the_last_steps_memory_instead_of_faulting_it_in() {
        super::allocator::keep_freed_memory();
        let (pairs, steps) = (32, 2);
        let ds = synthetic_dataset(4, 0).unwrap();
        let labels = synthetic_labels(&ds, pairs, 50, 0).unwrap();
        let train = |steps| TrainConfig {
            steps,
            batch_pairs: pairs,
            eval_every: usize::MAX,
            ..TrainConfig::default()
        };
        let config = NeuralConfig {
            net: TransformerConfig {
                max_episode_steps: 500,
                ..TransformerConfig::paper()
            },
            members: 1,
            seed: 0,
            aggregate: Default::default(),
            train: train(1),
        };
        let mut model = NeuralRewardModel::<TransformerNet>::new(config, 39, 4).unwrap();
        model.fit(&ds, &labels).unwrap();
        *model.train_config_mut() = train(steps);
        let before = minor_faults();
        model.fit(&ds, &labels).unwrap();
        let per_step = (minor_faults() - before) / steps as u64;
        assert!(per_step < 100, "{per_step} page faults per training step");
    }
}
