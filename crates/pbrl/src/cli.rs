//! Command-line interface of `pbrl`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use oprl_baselines::{run_chain_figure, ChainExperimentConfig, ChainFigure};

use crate::report;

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
    /// Tables 1 and 3 of the paper: OPRL, PT, PT+PDS, OPRIDE and True Reward on the Meta-World
    /// tasks (through the bridge), with the paper's numbers beside ours. Table 2 (AntMaze)
    /// needs D4RL's files.
    Table {
        /// 1 (10 Meta-World tasks), 2 (AntMaze), 3 (30 Meta-World tasks).
        table: u8,
        /// Results directory (resumable). Default `results/table<N>`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Scale: `cpu` (reduced; stated in the table header), `paper` or `tiny`.
        #[arg(long, default_value = "cpu")]
        scale: oprl_baselines::Scale,
        /// Changes to the scale's settings.
        #[command(flatten)]
        settings: SettingsArgs,
        /// Seeds per cell (the paper: 5).
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Worker threads, one cell each (0: one per core).
        #[arg(long, default_value_t = 0)]
        workers: usize,
    },
    /// One cell: dataset → queries → reward → IQL → evaluation, into a run directory.
    Run(RunArgs),
    /// Generates a dataset: Meta-World (scripted expert + noise, through the bridge) or the
    /// native point maze; writes the D4RL HDF5 layout (or .npz by extension).
    #[command(subcommand)]
    Datagen(DatagenCommand),
    /// Lists the built-in methods.
    Methods,
    /// The Python simulator environment (Meta-World) behind the bridge.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Markdown table (mean ± std over seeds) of a results directory.
    Report {
        /// A sweep's directory (`pbrl demo`, `ablate`, `queries`) or the parent of `pbrl run`
        /// directories (`results/runs`).
        #[arg(long, default_value = "results/demo")]
        dir: PathBuf,
        /// `markdown` (the score table with the paper's numbers beside ours, then the IQM,
        /// reward diagnostics and time per method) or `latex` (the score table).
        #[arg(long, default_value = "markdown", value_parser = ["markdown", "latex"])]
        format: String,
        /// Also write the plot here as SVG: score against the number of queries (Fig. 4)
        /// when the results sweep the budget, else the learning curves (Fig. 3 style).
        #[arg(long)]
        svg: Option<PathBuf>,
    },
    /// The didactic chain MDP (Appendix E): weighted vs unweighted random queries.
    Chain(ChainArgs),
    /// Speed figures, each measured against its baseline in the same run.
    #[command(subcommand)]
    Bench(BenchCommand),
}

/// What `pbrl bench` measures.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Reward-model training steps/s (MLP, PT paper, PT cpu preset), batched vs sequential
    /// ensemble members, relabelling throughput.
    RewardModel(RewardModelBenchArgs),
    /// One OPRIDE selection round (|D_aug| ≈ 10 000, M PT members at the CPU preset), reward
    /// inference and selection timed apart.
    OprideSelection {
        /// Ensemble members.
        #[arg(long, default_value_t = 5)]
        members: usize,
    },
    /// Simulator bridge steps/s, one and several environments per call, against raw Python
    /// stepping of the same environment; evaluation wall time.
    Sim {
        /// A Meta-World task (`push-v3`) or a Gymnasium id (`AntMaze_UMaze-v4`).
        #[arg(long, default_value = "push-v3")]
        task: String,
        /// Environment steps per measurement.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Environments per call in the batched measurement.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Episodes of the timed evaluation (0: skip it).
        #[arg(long, default_value_t = 50)]
        eval_episodes: usize,
    },
    /// IQL updates/s at the Meta-World sizes: K = 1, K batched agents vs K sequential runs,
    /// one agent per core, FLOP rate vs the machine's sgemm, and the PyTorch reference.
    Iql {
        /// Timed updates of the K = 1 run.
        #[arg(long, default_value_t = 300)]
        steps: usize,
        /// Agents of the batched run.
        #[arg(long, default_value_t = 5)]
        agents: usize,
    },
}

/// Flags of `pbrl bench reward-model`.
#[derive(Debug, Args)]
pub struct RewardModelBenchArgs {
    /// Timed training steps per measurement (after one warm-up step).
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// Interleaved rounds of ours and PyTorch's per size (medians are reported).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Ensemble members for the batched-vs-sequential comparison.
    #[arg(long, default_value_t = 5)]
    pub members: usize,
    /// Only the models whose name contains this (e.g. `mlp`, `pt cpu`).
    #[arg(long)]
    pub only: Option<String>,
    /// Also time the PyTorch reference under torch.compile (slow to compile).
    #[arg(long)]
    pub torch_compile: bool,
    /// Also write the Markdown report here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Which chain figure(s) to reproduce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FigureChoice {
    /// Fig. 2d (default): d = 16, N = 16, H = 32.
    #[value(name = "2d")]
    Fig2d,
    /// Fig. 7a: d ∈ {4, 8, 16, 32, 64}.
    #[value(name = "7a")]
    Fig7a,
    /// Fig. 7b: N ∈ {4, 8, 16, 32, 64}.
    #[value(name = "7b")]
    Fig7b,
    /// Fig. 10a: clipped vs unclipped Gaussian weights.
    #[value(name = "10a")]
    Fig10a,
    /// Fig. 10b: every weight scheme.
    #[value(name = "10b")]
    Fig10b,
    /// Principled exploration: OPRIDE-VD and Algorithm 2 beside random queries.
    #[value(name = "explore")]
    Explore,
    /// All of them.
    All,
}

impl FigureChoice {
    fn figures(self) -> Vec<ChainFigure> {
        match self {
            FigureChoice::Fig2d => vec![ChainFigure::Fig2d],
            FigureChoice::Fig7a => vec![ChainFigure::Fig7a],
            FigureChoice::Fig7b => vec![ChainFigure::Fig7b],
            FigureChoice::Fig10a => vec![ChainFigure::Fig10a],
            FigureChoice::Fig10b => vec![ChainFigure::Fig10b],
            FigureChoice::Explore => vec![ChainFigure::Explore],
            FigureChoice::All => ChainFigure::ALL.to_vec(),
        }
    }
}

/// Flags of `pbrl chain`. Flags override the config file, which overrides the defaults.
#[derive(Debug, Args)]
pub struct ChainArgs {
    /// Figure to reproduce.
    #[arg(long, value_enum, default_value = "2d")]
    pub figure: FigureChoice,
    /// Output directory; each figure writes into `<out>/fig-<id>/`.
    #[arg(long, default_value = "results/chain")]
    pub out: PathBuf,
    /// JSON file with a `ChainExperimentConfig` (unknown fields are rejected).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Instances averaged over.
    #[arg(long)]
    pub instances: Option<usize>,
    /// Queries per instance.
    #[arg(long)]
    pub max_queries: Option<usize>,
    /// Master seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Feature dimension d (the base of the sweeps that do not vary it).
    #[arg(long)]
    pub feature_dim: Option<usize>,
    /// Trajectories / actions N.
    #[arg(long)]
    pub rows: Option<usize>,
    /// Horizon H.
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Worker threads (0: one per core). Results do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

impl ChainArgs {
    /// The base experiment config: defaults, then the file, then the flags.
    pub fn config(&self) -> anyhow::Result<ChainExperimentConfig> {
        let mut c = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading chain config {}", path.display()))?;
                serde_json::from_str(&text)
                    .with_context(|| format!("parsing chain config {}", path.display()))?
            }
            None => ChainExperimentConfig::default(),
        };
        if let Some(v) = self.instances {
            c.instances = v;
        }
        if let Some(v) = self.max_queries {
            c.max_queries = v;
            c.reference_queries = c.reference_queries.min(v);
        }
        if let Some(v) = self.seed {
            c.seed = v;
        }
        if let Some(v) = self.feature_dim {
            c.chain.feature_dim = v;
        }
        if let Some(v) = self.rows {
            c.chain.rows = v;
        }
        if let Some(v) = self.horizon {
            c.chain.horizon = v;
        }
        c.validate()?;
        Ok(c)
    }
}

/// Changes to a scale's settings, shared by `run` and the sweeps: a JSON file of
/// `SettingsOverride` fields, then the flags (which win). Every cell saves what it ran with.
#[derive(Debug, Clone, Default, Args)]
pub struct SettingsArgs {
    /// JSON file of settings overrides (`{"iql_steps": 50000, "segment_length": 100}`;
    /// unknown fields are rejected).
    #[arg(long = "settings", value_name = "FILE")]
    pub file: Option<PathBuf>,
    /// Query segment length in steps (Fig. 8/9: 100 and 200).
    #[arg(long)]
    pub segment_length: Option<usize>,
    /// Stride between candidate windows (default: half the segment length).
    #[arg(long)]
    pub window_stride: Option<usize>,
    /// Candidate segments subsampled from the dataset's windows (0: all of them).
    #[arg(long)]
    pub pool: Option<usize>,
    /// Reward-model training steps per label gathered.
    #[arg(long)]
    pub steps_per_label: Option<usize>,
    /// Preference pairs per reward-model minibatch.
    #[arg(long)]
    pub batch_pairs: Option<usize>,
    /// Relabelling window: `blocks` or `sliding` (the official PT's).
    #[arg(long, value_parser = parse_relabel)]
    pub relabel: Option<oprl_baselines::RelabelMode>,
    /// IQL gradient steps.
    #[arg(long)]
    pub iql_steps: Option<u64>,
    /// IQL hidden widths (comma-separated, e.g. 256,256).
    #[arg(long, value_delimiter = ',')]
    pub iql_hidden: Option<Vec<usize>>,
    /// IQL standardises observations (true / false).
    #[arg(long)]
    pub normalize_observations: Option<bool>,
    /// Evaluation episodes.
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Episodes of generated data.
    #[arg(long)]
    pub dataset_episodes: Option<usize>,
}

fn parse_relabel(s: &str) -> Result<oprl_baselines::RelabelMode, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("expected `blocks` or `sliding`, found `{s}`"))
}

impl SettingsArgs {
    /// The overrides: the file's, then the flags'.
    pub fn overrides(&self) -> anyhow::Result<oprl_baselines::SettingsOverride> {
        let mut o: oprl_baselines::SettingsOverride = match &self.file {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading settings {}", path.display()))?;
                serde_json::from_str(&text)
                    .with_context(|| format!("parsing settings {}", path.display()))?
            }
            None => Default::default(),
        };
        macro_rules! flag {
            ($($flag:ident => $field:ident),*) => {$(
                if let Some(v) = &self.$flag {
                    o.$field = Some(v.clone());
                }
            )*};
        }
        flag!(
            segment_length => segment_length,
            window_stride => window_stride,
            pool => max_pool,
            steps_per_label => steps_per_label,
            batch_pairs => batch_pairs,
            relabel => relabel,
            iql_steps => iql_steps,
            iql_hidden => iql_hidden,
            normalize_observations => iql_normalize_observations,
            eval_episodes => eval_episodes,
            dataset_episodes => dataset_episodes
        );
        Ok(o)
    }
}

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
    /// Seeds per cell.
    #[arg(long, default_value_t = 2)]
    pub seeds: u64,
    /// Tasks (comma-separated).
    #[arg(long, default_value = "maze-umaze,maze-medium", value_delimiter = ',')]
    pub tasks: Vec<String>,
    /// Methods (comma-separated names or .json files; default: every built-in method).
    #[arg(long, value_delimiter = ',')]
    pub methods: Vec<String>,
    /// Worker threads, one cell each (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
}

/// `pbrl datagen` subcommands.
#[derive(Debug, Subcommand)]
pub enum DatagenCommand {
    /// A Meta-World MT1 task (e.g. `push-v3`) with the default noise mixture.
    Metaworld {
        /// The task.
        #[arg(long, default_value = "push-v3")]
        task: String,
        /// Episodes (500 steps each).
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file (`.hdf5` or `.npz`); default `data/<task>.hdf5`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The native point maze (`umaze`, `medium`, `large`).
    Maze {
        /// The layout.
        #[arg(long, default_value = "umaze")]
        layout: String,
        /// Episodes.
        #[arg(long, default_value_t = 150)]
        episodes: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file (`.hdf5` or `.npz`); default `data/maze-<layout>.hdf5`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn write_dataset(ds: &datasets::OfflineDataset, out: &std::path::Path) -> anyhow::Result<()> {
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    if out.extension().is_some_and(|e| e == "npz") {
        datasets::write_npz(ds, out, true)?;
    } else {
        datasets::write_d4rl_hdf5(ds, out)?;
    }
    Ok(())
}

fn datagen(cmd: &DatagenCommand) -> anyhow::Result<()> {
    let started = Instant::now();
    let (ds, success, out) = match cmd {
        DatagenCommand::Metaworld {
            task,
            episodes,
            seed,
            out,
        } => {
            let python = envs::sim::python(&|m| eprintln!("pbrl: {m}"))?;
            let cfg = envs::sim::MetaWorldDatagenConfig {
                task: task.clone(),
                episodes: *episodes,
                seed: *seed,
                ..Default::default()
            };
            let g = envs::sim::generate_metaworld_dataset(&cfg, &python, &|d, n| {
                eprintln!("  episode {d}/{n}, {:.0}s", started.elapsed().as_secs_f64());
            })?;
            let out = out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("data/{task}.hdf5")));
            (g.dataset, g.success_rate, out)
        }
        DatagenCommand::Maze {
            layout,
            episodes,
            seed,
            out,
        } => {
            let cfg = envs::MazeDatagenConfig {
                maze: envs::MazeConfig {
                    layout: layout.parse()?,
                    start: envs::MazeStart::Random,
                    ..Default::default()
                },
                episodes: *episodes,
                seed: *seed,
                ..Default::default()
            };
            let g = envs::generate_maze_dataset(&cfg)?;
            let out = out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("data/maze-{layout}.hdf5")));
            (g.dataset, g.success_rate, out)
        }
    };
    write_dataset(&ds, &out)?;
    println!("recipe: {}", ds.metadata().recipe["config"]);
    println!(
        "{} transitions in {} episodes, success rate {:.1}% (success at any step), content hash {}",
        ds.len(),
        ds.num_episodes(),
        100.0 * success,
        ds.hash()
    );
    println!(
        "wrote {} in {:.1}s",
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `pbrl sim` subcommands.
#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Creates the simulator venv under the cache directory (`$PBRL_CACHE`, default
    /// `~/.cache/pbrl`) with the pinned packages; reuses it when up to date.
    Setup {
        /// The interpreter that creates the venv.
        #[arg(long, default_value = "python3")]
        python: String,
    },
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

/// Table 1's Meta-World tasks (the first ten rows of Table 3), as `-v3` names.
const TABLE_1: [&str; 10] = [
    "assembly-v3",
    "basketball-v3",
    "button-press-wall-v3",
    "box-close-v3",
    "coffee-push-v3",
    "disassemble-v3",
    "door-close-v3",
    "handle-pull-side-v3",
    "peg-insert-side-v3",
    "push-v3",
];

/// Table 3's thirty Meta-World tasks, as `-v3` names.
const TABLE_3: [&str; 30] = [
    "assembly-v3",
    "basketball-v3",
    "bin-picking-v3",
    "button-press-wall-v3",
    "box-close-v3",
    "coffee-push-v3",
    "dial-turn-v3",
    "disassemble-v3",
    "door-close-v3",
    "door-unlock-v3",
    "drawer-open-v3",
    "faucet-close-v3",
    "hammer-v3",
    "hand-insert-v3",
    "handle-press-v3",
    "handle-pull-side-v3",
    "lever-pull-v3",
    "peg-insert-side-v3",
    "pick-place-v3",
    "plate-slide-v3",
    "push-v3",
    "push-back-v3",
    "push-wall-v3",
    "reach-v3",
    "shelf-place-v3",
    "soccer-v3",
    "stick-pull-v3",
    "sweep-into-v3",
    "sweep-v3",
    "window-close-v3",
];

fn one_thread_per_worker(workers: usize) {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let workers = if workers == 0 { cores } else { workers };
    if workers > 1 && std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // One single-threaded learner per core beats two threads per learner here; candle
        // reads this before its first parallel kernel.
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

fn resolve_methods(names: &[&str]) -> anyhow::Result<Vec<oprl_baselines::MethodConfig>> {
    Ok(names
        .iter()
        .map(|m| oprl_baselines::MethodConfig::resolve(m))
        .collect::<Result<Vec<_>, _>>()?)
}

fn sweep(
    command: &str,
    args: &SweepArgs,
    default_methods: Vec<oprl_baselines::MethodConfig>,
    budgets: Option<&[usize]>,
) -> anyhow::Result<()> {
    anyhow::ensure!(args.seeds >= 1, "--seeds must be at least 1");
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(command));
    let scale = args.scale;
    let overrides = args.settings.overrides()?;
    let settings = scale.settings().with(&overrides)?;
    let mut methods = if args.methods.is_empty() {
        default_methods
    } else {
        args.methods
            .iter()
            .map(|m| oprl_baselines::MethodConfig::resolve(m))
            .collect::<Result<Vec<_>, _>>()?
    };
    let tasks = args
        .tasks
        .iter()
        .map(|t| oprl_baselines::Task::parse(t))
        .collect::<Result<Vec<_>, _>>()?;
    if let Some(budgets) = budgets {
        methods = methods
            .iter()
            .flat_map(|m| budgets.iter().map(move |&b| m.with_budget(b)))
            .collect::<Result<Vec<_>, _>>()?;
        methods.dedup_by(|a, b| a.name == b.name);
    }
    let spec = oprl_baselines::SweepSpec {
        methods,
        tasks,
        seeds: (0..args.seeds).collect(),
        scale,
        overrides,
    };
    one_thread_per_worker(args.workers);
    // Simulated tasks' data first, once each, every core generating (cells share it).
    for task in spec.tasks.iter().filter(|t| t.needs_simulator()) {
        let t = Instant::now();
        let (data, success) = task.dataset(&settings)?;
        eprintln!(
            "pbrl {command}: {} dataset ready: {} transitions, success rate {:.0}% ({:.0} s)",
            task.name(),
            data.len(),
            100.0 * success,
            t.elapsed().as_secs_f64()
        );
    }
    let started = Instant::now();
    let cells = spec.cells().len();
    eprintln!(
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
    let results = oprl_baselines::run_sweep(&spec, &out, args.workers, &|p| {
        eprintln!(
            "  [{}/{}] {:.0}s elapsed, about {:.0}s left",
            p.done,
            p.total,
            started.elapsed().as_secs_f64(),
            p.eta_seconds
        );
    })?;
    let table = format!(
        "{}\n{}{}",
        report::score_table(&results, &report::scale_label(&results)),
        report::aggregate_table(&results),
        report::selection_table(&results)
            .map(|t| format!("\n{t}"))
            .unwrap_or_default()
    );
    std::fs::write(out.join("table.md"), &table)
        .with_context(|| format!("writing {}", out.join("table.md").display()))?;
    println!("{table}");
    eprintln!(
        "done in {:.0}s; table in {}",
        started.elapsed().as_secs_f64(),
        out.join("table.md").display()
    );
    Ok(())
}

fn run_one(args: &RunArgs) -> anyhow::Result<()> {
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
    println!(
        "{} on {} (seed {}, scale {}): score {:.1} (dataset success rate {:.1})",
        r.spec.method.name,
        r.spec.task.name(),
        r.spec.seed,
        report::scale_label(std::slice::from_ref(&r)),
        r.score,
        100.0 * r.data_success_rate
    );
    if let Some(d) = &r.reward {
        println!(
            "reward model: {} labels, label accuracy {:.2}, held-out pair accuracy {:.2}, correlation with the true reward {:.3}",
            d.labels, d.label_accuracy, d.pair_accuracy, d.reward_correlation
        );
    }
    let t = r.timings;
    println!(
        "time: datagen {:.1}s, queries + reward training {:.1}s, relabel {:.1}s, IQL {:.1}s, evaluation {:.1}s, total {:.1}s",
        t.datagen, t.queries, t.relabel, t.iql, t.evaluation, t.total
    );
    println!("wrote {}", dir.display());
    Ok(())
}

/// Runs a parsed command line.
pub fn run(cli: &Cli) -> anyhow::Result<()> {
    match &cli.command {
        Command::Demo(args) => sweep(
            "demo",
            args,
            oprl_baselines::MethodConfig::built_in()?,
            None,
        ),
        Command::Ablate(args) => sweep(
            "ablate",
            args,
            resolve_methods(&[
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
            sweep(
                "queries",
                args,
                resolve_methods(&["opride", "oprl", "pt"])?,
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
        } => {
            let tasks: Vec<String> = match table {
                // Table 1 is the first ten rows of Table 3, in the paper's order.
                1 => TABLE_1.iter().map(|t| t.to_string()).collect(),
                3 => TABLE_3.iter().map(|t| t.to_string()).collect(),
                2 => anyhow::bail!(
                    "table 2 is D4RL AntMaze, whose files cannot be downloaded here: read yours \
                     with datasets::read_d4rl_hdf5 (see the README); the native point-maze \
                     comparison is `pbrl demo`"
                ),
                _ => anyhow::bail!("the paper has tables 1, 2 and 3; found {table}"),
            };
            let args = SweepArgs {
                out: Some(
                    out.clone()
                        .unwrap_or_else(|| PathBuf::from(format!("results/table{table}"))),
                ),
                scale: *scale,
                settings: settings.clone(),
                seeds: *seeds,
                tasks,
                methods: Vec::new(),
                workers: *workers,
            };
            sweep(
                "table",
                &args,
                resolve_methods(&["oprl", "pt", "pt-pds", "opride", "true-reward"])?,
                None,
            )
        }
        Command::Run(args) => run_one(args),
        Command::Datagen(cmd) => datagen(cmd),
        Command::Sim(SimCommand::Setup { python }) => {
            let cache = envs::sim::cache_dir();
            let py = envs::sim::setup(&cache, python, &|m| eprintln!("pbrl sim setup: {m}"))?;
            println!("simulator python: {}", py.display());
            println!("use it with PBRL_SIM_PYTHON={}", py.display());
            Ok(())
        }
        Command::Methods => {
            for m in oprl_baselines::MethodConfig::built_in()? {
                println!("{:<12} {}", m.name, m.description);
            }
            Ok(())
        }
        Command::Report { dir, format, svg } => {
            let results = report::load_results(dir)?;
            anyhow::ensure!(
                !results.is_empty(),
                "no finished cells under {} (expected <dir>/cells/*/result.json or <dir>/*/result.json)",
                dir.display()
            );
            let scale = report::scale_label(&results);
            if format == "latex" {
                println!("{}", report::latex_table(&results, &scale));
            } else {
                println!("{}", report::score_table(&results, &scale));
                println!("{}", report::aggregate_table(&results));
                if let Some(t) = report::selection_table(&results) {
                    println!("{t}");
                }
                if let Some(t) = report::queries_table(&results) {
                    println!("{t}");
                }
            }
            if let Some(path) = svg {
                let plot = report::results_svg(&results).ok_or_else(|| {
                    anyhow::anyhow!(
                        "nothing to plot under {}: no method at two or more budgets and no \
                         learning curve with two or more points",
                        dir.display()
                    )
                })?;
                std::fs::write(path, plot)
                    .with_context(|| format!("writing {}", path.display()))?;
                eprintln!("plot written to {}", path.display());
            }
            Ok(())
        }
        Command::Chain(args) => chain(args),
        Command::Bench(BenchCommand::OprideSelection { members }) => {
            anyhow::ensure!(*members >= 1, "--members must be at least 1");
            println!("{}", crate::bench::opride_selection(*members)?);
            Ok(())
        }
        Command::Bench(BenchCommand::Sim {
            task,
            steps,
            batch,
            eval_episodes,
        }) => {
            anyhow::ensure!(
                *steps >= 1 && *batch >= 1,
                "--steps and --batch must be at least 1"
            );
            println!(
                "{}",
                crate::bench::sim(task, *steps, *batch, *eval_episodes)?
            );
            Ok(())
        }
        Command::Bench(BenchCommand::Iql { steps, agents }) => {
            anyhow::ensure!(
                *steps >= 1 && *agents >= 1,
                "--steps and --agents must be at least 1"
            );
            println!("{}", crate::bench::iql(*steps, *agents)?);
            Ok(())
        }
        Command::Bench(BenchCommand::RewardModel(a)) => {
            anyhow::ensure!(
                a.steps >= 1 && a.members >= 1 && a.rounds >= 1,
                "--steps, --rounds and --members must be at least 1"
            );
            let report = crate::bench::reward_model(
                a.steps,
                a.rounds,
                a.members,
                a.only.as_deref(),
                a.torch_compile,
            )?;
            println!("{report}");
            if let Some(path) = &a.out {
                std::fs::write(path, &report)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(())
        }
    }
}

fn chain(args: &ChainArgs) -> anyhow::Result<()> {
    let base = args.config()?;
    for figure in args.figure.figures() {
        let started = Instant::now();
        let results = run_chain_figure(figure, &base, args.threads)?;
        let dir = args.out.join(format!("fig-{}", figure.id()));
        let written = report::write_figure(&results, &dir)?;
        println!("{}", report::markdown(&results));
        println!(
            "wrote {}, {}, {}, {} ({:.1} s)\n",
            written.json.display(),
            written.csv.display(),
            written.markdown.display(),
            written.svg.display(),
            started.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tables_name_real_tasks_with_published_numbers() {
        for t in TABLE_3 {
            oprl_baselines::Task::parse(t).expect("a Meta-World task");
            assert!(oprl_baselines::paper_score(t, "opride").is_some(), "{t}");
        }
        assert!(TABLE_1.iter().all(|t| TABLE_3.contains(t)));
    }
}
