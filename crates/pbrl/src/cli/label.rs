//! `pbrl label serve`: a person labels a method's queries in the browser, live.

use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::settings::SettingsArgs;

/// Labelling with people.
#[derive(Debug, Subcommand)]
pub enum LabelCommand {
    /// Serve a labelling session on 127.0.0.1: the method's query loop with you answering
    /// in the browser (clips of both segments, weights under them, keys ← → = s). Every
    /// answer is journalled before it is acknowledged; re-running on the same `--out`
    /// resumes at the next unanswered query. At the end the labels are saved (`labels.json`,
    /// PT and Uni-RLHF files) and the command to train a policy on them is printed.
    Serve(ServeArgs),
}

/// Flags of `pbrl label serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Task, e.g. `maze-medium` or `push-v3`.
    #[arg(long)]
    pub task: String,
    /// Method whose strategy chooses the queries: a query-loop method (`pt`, `pt-ob-vd`,
    /// `opride`, `opride-centred-bernoulli`, …) or a .json method file.
    #[arg(long, default_value = "opride")]
    pub method: String,
    /// Queries to answer (default: the method's, 10).
    #[arg(long)]
    pub budget: Option<usize>,
    /// Seed (the dataset's candidate pool, the ensemble, the strategy's draws).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scale: `cpu`, `paper` or `tiny`.
    #[arg(long, default_value = "cpu")]
    pub scale: oprl_baselines::Scale,
    /// Changes to the scale's settings.
    #[command(flatten)]
    pub settings: SettingsArgs,
    /// Session directory (journal, labels, exports). Default `labels/<method>__<task>__s<seed>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Port on 127.0.0.1 (0: one the system picks).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// Who labels, recorded with every label as `human:<who>`.
    #[arg(long, default_value = "web")]
    pub who: String,
    /// Stop the server once the labels are saved (default: keep serving the final page
    /// until Ctrl-C).
    #[arg(long)]
    pub exit_when_done: bool,
}

pub(super) fn label(cmd: &LabelCommand) -> anyhow::Result<()> {
    let LabelCommand::Serve(args) = cmd;
    let mut method = oprl_baselines::MethodConfig::resolve(&args.method)?;
    if let (Some(k), oprl_baselines::RewardSpec::Learned { budget, .. }) =
        (args.budget, &mut method.reward)
    {
        anyhow::ensure!(
            (1..=oprl_baselines::method::MAX_BUDGET).contains(&k),
            "--budget must lie in 1..={}, found {k}",
            oprl_baselines::method::MAX_BUDGET
        );
        *budget = k;
    }
    let spec = oprl_baselines::CellSpec {
        method,
        task: oprl_baselines::Task::parse(&args.task)?,
        seed: args.seed,
        scale: args.scale,
        overrides: args.settings.overrides()?,
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("labels").join(spec.id()));
    let mut running = label_app::start(label_app::ServeConfig {
        spec,
        out: out.clone(),
        port: args.port,
        who: args.who.clone(),
    })?;
    say!("pbrl label: open {}", running.url());
    say!("pbrl label: session directory {}", out.display());
    let finished = running.wait()?;
    say!("pbrl label: labels saved to {}", finished.labels.display());
    match (&finished.pt, &finished.unirlhf) {
        (Some(pt), Some(uni)) => say!(
            "pbrl label: {} unweighted labels also in PT's files ({}) and Uni-RLHF's ({})",
            finished.exported,
            pt.display(),
            uni.display()
        ),
        _ => say!(
            "pbrl label: every label is a weighted comparison, which PT's and Uni-RLHF's files \
             cannot hold: no export written"
        ),
    }
    say!("pbrl label: train a policy on them: {}", finished.next);
    if !args.exit_when_done {
        note!("pbrl label: the page stays up until Ctrl-C");
        loop {
            std::thread::park();
        }
    }
    Ok(())
}
