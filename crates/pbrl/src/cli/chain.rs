//! `pbrl chain`: the didactic chain-MDP figures.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use oprl_baselines::{run_chain_figure, ChainExperimentConfig, ChainFigure};

use crate::report;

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
                datasets::json::from_str(&text)
                    .map_err(|e| anyhow::anyhow!("parsing chain config {}: {e}", path.display()))?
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

pub(super) fn chain(args: &ChainArgs) -> anyhow::Result<()> {
    let base = args.config()?;
    for figure in args.figure.figures() {
        let started = Instant::now();
        let results = run_chain_figure(figure, &base, args.threads)?;
        let dir = args.out.join(format!("fig-{}", figure.id()));
        let written = report::write_figure(&results, &dir)?;
        say!("{}", report::markdown(&results));
        say!(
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
