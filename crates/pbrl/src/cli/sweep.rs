//! `pbrl run` and the sweeps (`demo`, `ablate`, `queries`, `table`): one cell, or methods ×
//! tasks × seeds into a resumable results directory.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use clap::Args;

use super::settings::SettingsArgs;
use super::slurm::{Executor, ExecutorArgs};
use crate::report;

/// Flags of the sweeps (`pbrl demo`, `ablate`, `queries`).
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Results directory (cells are kept; a re-run resumes). Default `results/<command>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Scale: `cpu` (reduced; stated in the table header), `paper` or `tiny` (smoke test).
    #[arg(long, default_value = "cpu")]
    pub scale: oprl_baselines::Scale,
    /// Changes to the scale's settings.
    #[command(flatten)]
    pub settings: SettingsArgs,
    /// Seeds per cell (default: the scale's own, `seeds` in its settings: 5 for `cpu` and
    /// `paper`, 2 for `tiny`).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Tasks (comma-separated).
    #[arg(long, default_value = "maze-umaze,maze-medium", value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Methods (comma-separated names or .json files; default: every built-in method).
    #[arg(long, value_delimiter = ',')]
    pub methods: Vec<String>,
    /// Worker threads, one cell each (0: one per core).
    ///
    /// With several workers each cell's kernels get one thread; one worker gives its kernels
    /// every core. With another pbrl process on the same machine, set `RAYON_NUM_THREADS=1`
    /// for each (the numbers do not depend on threads), or the two oversubscribe the cores.
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
    /// Local, or a Slurm job array.
    #[command(flatten)]
    pub executor: ExecutorArgs,
}

/// Flags of `pbrl run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Method: a built-in name (see `pbrl methods`) or a .json method file.
    #[arg(long)]
    pub method: String,
    /// Task, e.g. `maze-umaze`.
    #[arg(long, default_value = "maze-umaze")]
    pub task: String,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scale: `cpu` (reduced, stated in every report), `paper` or `tiny`.
    #[arg(long, default_value = "cpu")]
    pub scale: oprl_baselines::Scale,
    /// Changes to the scale's settings.
    #[command(flatten)]
    pub settings: SettingsArgs,
    /// Parent directory of the run directory `<out>/<method>__<task>__s<seed>/`.
    #[arg(long, default_value = "results/runs")]
    pub out: PathBuf,
}

/// The paper's tables that run here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PaperTable {
    /// Table 1: the ten Meta-World tasks.
    #[value(name = "1")]
    One,
    /// Table 2: the six D4RL AntMaze datasets (files you have: `--data-dir`).
    #[value(name = "2")]
    Two,
    /// Table 3: the thirty Meta-World tasks.
    #[value(name = "3")]
    Three,
}

/// `pbrl table N`: the table's methods ([`TABLE_METHODS`]) on its tasks.
pub(super) fn table(
    table: PaperTable,
    out: Option<&std::path::Path>,
    scale: oprl_baselines::Scale,
    settings: &SettingsArgs,
    (seeds, workers): (Option<u64>, usize),
    executor: &ExecutorArgs,
) -> anyhow::Result<()> {
    let (number, tasks): (u8, Vec<String>) = match table {
        // Table 1 is the first ten rows of Table 3, in the paper's order.
        PaperTable::One => (1, names(&oprl_baselines::TABLE_1_TASKS)),
        PaperTable::Three => (3, names(&oprl_baselines::TABLE_3_TASKS)),
        PaperTable::Two => (2, antmaze_tasks(settings)?),
    };
    let args = SweepArgs {
        out: Some(
            out.map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from(format!("results/table{number}"))),
        ),
        scale,
        settings: settings.clone(),
        seeds,
        tasks,
        methods: Vec::new(),
        workers,
        executor: executor.clone(),
    };
    sweep("table", &args, resolve_methods(&TABLE_METHODS)?, None)
}

/// The tables' methods: the paper's columns, with OPRIDE's best variant beside the literal
/// method (centred VD with {0, 1} weights: the best OPRIDE form on the native maze, see the
/// book's maze results).
const TABLE_METHODS: [&str; 6] = [
    "oprl",
    "pt",
    "pt-pds",
    "opride",
    "opride-centred-bernoulli",
    "true-reward",
];

fn names(tasks: &[&str]) -> Vec<String> {
    tasks.iter().map(|t| t.to_string()).collect()
}

/// Table 2's tasks: the AntMaze datasets found under `--data-dir` (what is missing is said,
/// with where it was looked for; none found is an error).
fn antmaze_tasks(settings: &SettingsArgs) -> anyhow::Result<Vec<String>> {
    let overrides = settings.overrides()?;
    let Some(dir) = &overrides.data_dir else {
        anyhow::bail!(
            "table 2 runs on the D4RL AntMaze datasets you have: name their directory with \
             --data-dir DIR (D4RL files such as antmaze-umaze-v2.hdf5, or a Minari datasets \
             root holding D4RL/antmaze/umaze-v1 …); the native point-maze comparison is \
             `pbrl demo`"
        )
    };
    let mut found = Vec::new();
    for d in oprl_baselines::ANTMAZE_DATASETS {
        match d.find(dir) {
            Some(f) => match &overrides.labels {
                Some(labels) if !labels.has(d.d4rl) => note!(
                    "pbrl table: {}: no recorded labels (looked for {}); its row is left out",
                    d.d4rl,
                    labels.folder(d.d4rl).display()
                ),
                _ => {
                    note!("pbrl table: {}: {}", d.d4rl, f.path.display());
                    found.push(d.d4rl.to_string());
                }
            },
            None => note!(
                "pbrl table: {}: not found (looked for {}); its row is left out",
                d.d4rl,
                d.candidates(dir)
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    }
    anyhow::ensure!(
        !found.is_empty(),
        "--data-dir {}: none of Table 2's six AntMaze datasets is there{} (see above)",
        dir.display(),
        if overrides.labels.is_some() {
            " with its recorded labels"
        } else {
            ""
        }
    );
    Ok(found)
}

pub(super) fn resolve_methods(names: &[&str]) -> anyhow::Result<Vec<oprl_baselines::MethodConfig>> {
    Ok(names
        .iter()
        .map(|m| oprl_baselines::MethodConfig::resolve(m))
        .collect::<Result<Vec<_>, _>>()?)
}

pub(super) fn sweep(
    command: &str,
    args: &SweepArgs,
    default_methods: Vec<oprl_baselines::MethodConfig>,
    budgets: Option<&[usize]>,
) -> anyhow::Result<()> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(command));
    let scale = args.scale;
    let overrides = args.settings.overrides()?;
    let settings = scale.settings().with(&overrides)?;
    let seeds = args.seeds.unwrap_or(settings.seeds as u64);
    anyhow::ensure!(seeds >= 1, "--seeds must be at least 1");
    let methods = if args.methods.is_empty() {
        default_methods
    } else {
        args.methods
            .iter()
            .map(|m| oprl_baselines::MethodConfig::resolve(m))
            .collect::<Result<Vec<_>, _>>()?
    };
    let mut tasks: Vec<oprl_baselines::Task> = Vec::new();
    for t in &args.tasks {
        let task = oprl_baselines::Task::parse(t)?;
        if tasks.contains(&task) {
            note!("pbrl {command}: task `{t}` is listed twice; it runs once");
        } else {
            tasks.push(task);
        }
    }
    // One name, one configuration: a repeat runs once; two different methods under one name
    // (two method files, say) would share cell directories, so they are refused.
    let mut unique: Vec<oprl_baselines::MethodConfig> = Vec::new();
    for m in methods {
        match unique.iter().find(|u| u.name == m.name) {
            Some(u) if *u == m => note!(
                "pbrl {command}: method `{}` is listed twice; it runs once",
                m.name
            ),
            Some(_) => anyhow::bail!(
                "two different methods are both named `{}` (a method file's `name` must be unique); rename one",
                m.name
            ),
            None => unique.push(m),
        }
    }
    let mut methods = unique;
    if let Some(budgets) = budgets {
        methods = methods
            .iter()
            .flat_map(|m| budgets.iter().map(move |&b| m.with_budget(b)))
            .collect::<Result<Vec<_>, _>>()?;
        methods.dedup_by(|a, b| a.label() == b.label());
    }
    let spec = oprl_baselines::SweepSpec {
        methods,
        tasks,
        seeds: (0..seeds).collect(),
        scale,
        overrides,
    };
    if args.executor.executor == Executor::Slurm {
        // Each task generates or reads the cached data itself (under the cache's lock).
        return super::slurm::submit_sweep(command, &out, &spec.cells(), &args.executor.slurm);
    }
    oprl_baselines::workers::one_thread_per_worker(args.workers);
    // Simulated tasks' data first, once each, every core generating (cells share it).
    for task in spec.tasks.iter().filter(|t| t.needs_simulator()) {
        let t = Instant::now();
        let (data, success) = task.dataset(&settings)?;
        note!(
            "pbrl {command}: {} dataset ready: {} transitions, success rate {:.0}% ({:.0} s)",
            task.name(),
            data.len(),
            100.0 * success,
            t.elapsed().as_secs_f64()
        );
    }
    let started = Instant::now();
    let cells = spec.cells().len();
    note!(
        "pbrl {command}: {cells} cells ({} methods x {} tasks x {} seeds), scale {}{}, into {}",
        spec.methods.len(),
        spec.tasks.len(),
        spec.seeds.len(),
        scale.name(),
        if spec.overrides.is_empty() {
            String::new()
        } else {
            format!(" with {}", spec.overrides.describe())
        },
        out.display()
    );
    let (computed, elsewhere) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let on_failure = if args.executor.keep_going {
        oprl_baselines::workers::OnFailure::KeepGoing
    } else {
        oprl_baselines::workers::OnFailure::Stop
    };
    let swept = oprl_baselines::run_sweep(&spec, &out, args.workers, on_failure, &|p| {
        computed.fetch_max(p.computed, Ordering::SeqCst);
        elsewhere.fetch_max(p.elsewhere, Ordering::SeqCst);
        note!(
            "  [{}/{}] {:.0}s elapsed, about {:.0}s left{}",
            p.done,
            p.total,
            started.elapsed().as_secs_f64(),
            p.eta_seconds,
            if p.elsewhere > 0 {
                format!(" ({} finished by another process)", p.elsewhere)
            } else {
                String::new()
            }
        );
    });
    // The directory's table, not this invocation's: a sweep resumed with other methods, tasks
    // or seeds (or sharing the directory with another process) keeps every finished cell in
    // it, exactly as `pbrl report --dir <out>` prints it. Written after failed cells too, for
    // the ones that finished; the cells' failure is the error that stands.
    let table = report::load_reported(std::slice::from_ref(&out))
        .and_then(|results| report::markdown_report(&results, &[]));
    let results = match (swept, table) {
        (swept, Ok(table)) => {
            // Atomically: a kill mid-write leaves the previous table, never an empty one.
            datasets::write_atomic(&out.join("table.md"), table.as_bytes())
                .with_context(|| format!("writing {}", out.join("table.md").display()))?;
            say!("{}", table.trim_end());
            swept?
        }
        (Err(failed), Err(_)) => return Err(failed.into()),
        (Ok(_), Err(e)) => return Err(e),
    };
    note!(
        "done in {:.0}s: {} cells computed here, {} by another process sharing the directory, \
         {} finished before; the table of every finished cell in the directory in {}",
        started.elapsed().as_secs_f64(),
        computed.load(Ordering::SeqCst),
        elsewhere.load(Ordering::SeqCst),
        results.len() - computed.load(Ordering::SeqCst) - elsewhere.load(Ordering::SeqCst),
        out.join("table.md").display()
    );
    Ok(())
}

pub(super) fn run_one(args: &RunArgs) -> anyhow::Result<()> {
    let spec = oprl_baselines::CellSpec {
        method: oprl_baselines::MethodConfig::resolve(&args.method)?,
        task: oprl_baselines::Task::parse(&args.task)?,
        seed: args.seed,
        scale: args.scale,
        overrides: args.settings.overrides()?,
    };
    spec.settings()?;
    let dir = args.out.join(spec.id());
    let r = oprl_baselines::run_cell(&spec, Some(&dir))?;
    say!(
        "{} on {} (seed {}, scale {}): score {:.1} (dataset success rate {:.1})",
        r.spec.method.name,
        r.spec.task.name(),
        r.spec.seed,
        report::scale_label(std::slice::from_ref(&r)),
        r.score,
        100.0 * r.data_success_rate
    );
    if let Some(d) = &r.reward {
        say!(
            "reward model: {} labels, label accuracy {:.2}, held-out pair accuracy {:.2}, correlation with the true reward {:.3}",
            d.labels, d.label_accuracy, d.pair_accuracy, d.reward_correlation
        );
    }
    let t = r.timings;
    say!(
        "time: datagen {:.1}s, queries + reward training {:.1}s, relabel {:.1}s, IQL {:.1}s, evaluation {:.1}s, total {:.1}s",
        t.datagen, t.queries, t.relabel, t.iql, t.evaluation, t.total
    );
    say!("wrote {}", dir.display());
    Ok(())
}
