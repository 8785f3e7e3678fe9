//! Command-line interface of `pbrl`: the top-level flags and the dispatch here, each
//! subcommand family's flags and driver in a module of its own.

/// `println!` that returns an error instead of panicking when standard output is closed
/// (`pbrl report | head -1`) or full (`> /dev/full`); `main` ends quietly on the first and
/// reports the second.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        use anyhow::Context as _;
        writeln!(std::io::stdout().lock(), $($arg)*).context("writing to standard output")?
    }};
}

/// Progress and notes on standard error. A closed or full stderr (`2>&1 | head`) must not
/// stop a sweep: what fails to print is dropped, the work goes on.
macro_rules! note {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($arg)*);
    }};
}

mod bench;
mod chain;
mod datagen;
mod label;
mod reporting;
mod settings;
mod slurm;
mod sweep;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

pub use bench::{BenchCommand, RewardModelBenchArgs};
pub use chain::{ChainArgs, FigureChoice};
pub use datagen::{DatagenCommand, SimCommand};
pub use label::{LabelCommand, ServeArgs};
pub use reporting::ReportFormat;
pub use settings::SettingsArgs;
pub use slurm::{Executor, ExecutorArgs, SlurmArgs, SweepCommand};
pub use sweep::{PaperTable, RunArgs, SweepArgs};

/// pbrl: offline preference-based RL with in-dataset exploration.
#[derive(Debug, Parser)]
#[command(name = "pbrl", version, about, long_about = None)]
pub struct Cli {
    /// More log output (-v: info, -vv: debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The whole comparison on the native point maze (no Python): every built-in method,
    /// a few seeds, CPU scale; prints the table. Resumable: re-running skips finished cells.
    Demo(SweepArgs),
    /// The modular ablation (Fig. 3/8/9): PT, PT (OB), PT (OB + VD), OPRIDE and its centred
    /// variants.
    Ablate(SweepArgs),
    /// Score against the number of queries (Fig. 4).
    Queries {
        /// The sweep.
        #[command(flatten)]
        sweep: SweepArgs,
        /// Query budgets.
        #[arg(long, value_delimiter = ',', default_value = "2,5,10,20")]
        budgets: Vec<usize>,
    },
    /// The paper's tables: OPRL, PT, PT+PDS, OPRIDE, its best variant and True Reward, with
    /// the paper's numbers beside ours
    ///
    /// Tables 1 and 3 on Meta-World tasks (through the bridge); Table 2 on the D4RL AntMaze
    /// datasets you have (`--data-dir DIR`: D4RL files `antmaze-umaze-v2.hdf5` …, or a
    /// Minari datasets root holding `D4RL/antmaze/umaze-v1` …), evaluated in
    /// gymnasium-robotics' AntMaze.
    Table {
        /// 1 (10 Meta-World tasks), 2 (AntMaze), 3 (30 Meta-World tasks).
        #[arg(value_enum)]
        table: PaperTable,
        /// Results directory (resumable). Default `results/table<N>`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Scale: `cpu` (reduced; stated in the table header), `paper` or `tiny`.
        #[arg(long, default_value = "cpu")]
        scale: oprl_baselines::Scale,
        /// Changes to the scale's settings.
        #[command(flatten)]
        settings: SettingsArgs,
        /// Seeds per cell (default: the scale's own, 5 for `cpu` and `paper`, as the paper).
        #[arg(long)]
        seeds: Option<u64>,
        /// Worker threads, one cell each (0: one per core).
        ///
        /// With several workers each cell's kernels get one thread; one worker gives its kernels
        /// every core. With another pbrl process on the same machine, set `RAYON_NUM_THREADS=1`
        /// for each (the numbers do not depend on threads), or the two oversubscribe the cores.
        #[arg(long, default_value_t = 0)]
        workers: usize,
        /// Local, or a Slurm job array.
        #[command(flatten)]
        executor: ExecutorArgs,
    },
    /// One cell of a sweep directory's list (`cells.json`), as one Slurm array task runs
    /// it: atomic, skipped when finished or being computed elsewhere.
    Cell {
        /// The results directory.
        dir: PathBuf,
        /// The cell's index in its `cells.json`.
        index: usize,
    },
    /// A results directory's cells: status, resubmission to Slurm.
    #[command(subcommand)]
    Sweep(SweepCommand),
    /// One cell: dataset → queries → reward → IQL → evaluation, into a run directory.
    Run(RunArgs),
    /// Generates a dataset: Meta-World (scripted expert + noise, through the bridge) or the
    /// native point maze; writes the D4RL HDF5 layout (or .npz by extension).
    #[command(subcommand)]
    Datagen(DatagenCommand),
    /// Label with people: a local web page where you answer the queries an active strategy
    /// chooses, live.
    #[command(subcommand)]
    Label(LabelCommand),
    /// Lists the built-in methods.
    Methods,
    /// The Python simulator environment (Meta-World) behind the bridge.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Markdown table (mean ± std over seeds) of a results directory.
    Report {
        /// A sweep's directory (`pbrl demo`, `ablate`, `queries`) or the parent of `pbrl run`
        /// directories (`results/runs`). Repeat it to report several together: a method whose
        /// cells ran at different settings gets a row per setting, named by what differs.
        #[arg(long, default_value = "results/demo", num_args = 1)]
        dir: Vec<PathBuf>,
        /// `markdown` (the score table with the paper's numbers beside ours, the scores per
        /// seed, then the IQM, reward diagnostics and time per method) or `latex` (the score
        /// table).
        #[arg(long, value_enum, default_value = "markdown")]
        format: ReportFormat,
        /// Also write the plot here as SVG: score against the number of queries (Fig. 4)
        /// when the results sweep the budget, against the segment length (Fig. 8/9) when
        /// directories of several lengths are reported together, else the learning curves
        /// (Fig. 3 style).
        #[arg(long)]
        svg: Option<PathBuf>,
        /// Only these methods, their rows in this order (comma-separated names, every budget
        /// of each: `pt` keeps `pt-q5`); a name no cell has is an error listing the names the
        /// cells have.
        #[arg(long, value_delimiter = ',', value_name = "NAMES")]
        methods: Vec<String>,
        /// Only these tasks (comma-separated), as `--methods`.
        #[arg(long, value_delimiter = ',', value_name = "NAMES")]
        tasks: Vec<String>,
        /// Only these seeds (comma-separated, `0,1,2`; not a count, unlike a sweep's
        /// `--seeds`): compare columns of different directories on the seeds they share.
        #[arg(long, value_delimiter = ',', value_name = "SEEDS")]
        only_seeds: Vec<u64>,
        /// Paired differences to report (comma-separated `A:B`, method A against method B:
        /// `opride:pt-ob-vd,pt-ob:pt`): per contrast, and per budget or segment length where
        /// the results sweep one, the mean of A − B over every task and seed both have, with
        /// its 95% stratified-bootstrap interval and the pairs A won, tied and lost.
        #[arg(long, value_delimiter = ',', value_name = "A:B")]
        contrast: Vec<crate::report::Contrast>,
        /// Rewrite the report blocks of these book pages from the cells they name instead
        /// (a block: `<!-- pbrl report --dir DIR -->` … `<!-- end pbrl report -->`, DIR
        /// relative to the current directory; a marker may name `--svg`, `--methods`,
        /// `--tasks`, `--only-seeds` and `--contrast` too); repeatable.
        #[arg(
            long,
            value_name = "PAGE",
            conflicts_with_all = [
                "dir", "format", "svg", "methods", "tasks", "only_seeds", "contrast"
            ]
        )]
        update: Vec<PathBuf>,
    },
    /// The didactic chain MDP (Appendix E): weighted vs unweighted random queries.
    Chain(ChainArgs),
    /// Speed figures, each measured against its baseline in the same run.
    #[command(subcommand)]
    Bench(BenchCommand),
}

/// The message of `e` and its causes, `: `-joined, each cause once: errors that print their
/// source in their own message (`<path>: <os error>`) are not followed by it again.
pub fn error_message(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.ends_with(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

/// Whether `e` is a write to a pipe whose reader has gone (as `head` closes it): not a
/// failure of the command, which ends quietly.
pub fn is_closed_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Runs a parsed command line.
pub fn run(cli: &Cli) -> anyhow::Result<()> {
    // A mistyped kernel cap would otherwise silently run on the detected path.
    nn_kernels::bf16::kernel_cap(std::env::var(nn_kernels::bf16::KERNELS_ENV).ok().as_deref())
        .map_err(anyhow::Error::msg)?;
    match &cli.command {
        Command::Demo(args) => sweep::sweep(
            "demo",
            args,
            oprl_baselines::MethodConfig::built_in()?,
            None,
        ),
        Command::Ablate(args) => sweep::sweep(
            "ablate",
            args,
            sweep::resolve_methods(&[
                "pt",
                "pt-ob",
                "pt-ob-vd",
                "opride",
                "opride-centred",
                "opride-centred-unweighted",
                "opride-centred-bernoulli",
            ])?,
            None,
        ),
        Command::Queries {
            sweep: args,
            budgets,
        } => {
            anyhow::ensure!(
                budgets.iter().all(|&b| b >= 1),
                "--budgets must be at least 1"
            );
            sweep::sweep(
                "queries",
                args,
                sweep::resolve_methods(&["opride", "oprl", "pt"])?,
                Some(budgets),
            )
        }
        Command::Table {
            table,
            out,
            scale,
            settings,
            seeds,
            workers,
            executor,
        } => sweep::table(
            *table,
            out.as_deref(),
            *scale,
            settings,
            (*seeds, *workers),
            executor,
        ),
        Command::Cell { dir, index } => slurm::cell(dir, *index),
        Command::Sweep(cmd) => slurm::sweep_command(cmd),
        Command::Run(args) => sweep::run_one(args),
        Command::Datagen(cmd) => datagen::datagen(cmd),
        Command::Label(cmd) => label::label(cmd),
        Command::Sim(SimCommand::Setup { python }) => {
            let cache = envs::sim::cache_dir();
            let py = envs::sim::setup(&cache, python, &|m| note!("pbrl sim setup: {m}"))?;
            say!("simulator python: {}", py.display());
            say!("use it with PBRL_SIM_PYTHON={}", py.display());
            Ok(())
        }
        Command::Methods => {
            let methods = oprl_baselines::MethodConfig::built_in()?;
            let width = methods.iter().map(|m| m.name.len()).max().unwrap_or(0);
            for m in methods {
                say!("{:<width$}  {}", m.name, m.description);
            }
            Ok(())
        }
        Command::Report {
            dir,
            format,
            svg,
            methods,
            tasks,
            only_seeds,
            contrast,
            update,
        } => {
            if update.is_empty() {
                let select = crate::report::Selection {
                    methods: methods.clone(),
                    tasks: tasks.clone(),
                    seeds: only_seeds.clone(),
                };
                reporting::report(dir, &select, contrast, *format, svg.as_deref())
            } else {
                reporting::update_pages(update)
            }
        }
        Command::Chain(args) => chain::chain(args),
        Command::Bench(cmd) => bench::run(cmd),
    }
}
