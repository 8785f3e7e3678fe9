//! Result files of the chain experiment: JSON (with the config), CSV, Markdown and SVG.

use oprl_baselines::stats::mean_std_se;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use oprl_baselines::FigureResults;

use crate::plot::{render_svg, Chart, Series};

/// Query counts shown as table columns (those within `max_queries`, plus `max_queries`).
fn columns(max_queries: usize) -> Vec<usize> {
    let mut c: Vec<usize> = [0, 4, 8, 16, 32, 64, 128]
        .into_iter()
        .filter(|&q| q < max_queries)
        .collect();
    c.push(max_queries);
    c
}

/// The Markdown report: one table of curves, one of weighted-vs-unweighted comparisons.
pub fn markdown(fig: &FigureResults) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# {}\n", fig.title);
    if let Some(first) = fig.panels.first() {
        let c = &first.results.config;
        let _ = writeln!(
            s,
            "Chain MDP (Appendix E), {} instances per panel, master seed {}, up to {} queries, \
             linear Bradley–Terry reward (L2 λ = {}), scripted teacher. Entries: mean \
             sub-optimality V*(s₁) − V^π̂(s₁) under the true θ ± standard error.\n",
            c.instances, c.seed, c.max_queries, c.model.l2
        );
    }
    let max_q = fig
        .panels
        .iter()
        .map(|p| p.results.config.max_queries)
        .max()
        .unwrap_or(0);
    let cols = columns(max_q);
    let _ = write!(s, "| panel | arm | mean V* | random-policy gap |");
    for q in &cols {
        let _ = write!(s, " q = {q} |");
    }
    let _ = writeln!(s, " pool ran out |");
    let _ = writeln!(s, "|{}", "---|".repeat(5 + cols.len()));
    for p in &fig.panels {
        let r = &p.results;
        for a in &r.arms {
            let _ = write!(
                s,
                "| {} | {} | {:.2} | {:.2} |",
                p.label, a.label, r.mean_optimal_value, r.mean_random_policy_suboptimality
            );
            for &q in &cols {
                match a.mean.get(q) {
                    Some(m) => {
                        let _ = write!(s, " {m:.3} ± {:.3} |", a.stderr[q]);
                    }
                    None => s.push_str(" – |"),
                }
            }
            let _ = writeln!(s, " {} / {} |", a.exhausted_instances, r.config.instances);
        }
    }
    let comparisons: Vec<_> = fig
        .panels
        .iter()
        .flat_map(|p| p.results.comparisons.iter().map(move |c| (p, c)))
        .collect();
    if !comparisons.is_empty() {
        let _ = writeln!(s, "\n## Against unweighted random queries\n");
        let _ = writeln!(
            s,
            "| panel | arm | unweighted at q = ref | arm at q = ref | queries to match | fewer queries |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|");
        for (p, c) in comparisons {
            let reference = p.results.config.reference_queries;
            let _ = writeln!(
                s,
                "| {} | {} | {:.3} (ref = {reference}) | {:.3} | {} | {} |",
                p.label,
                c.label,
                c.unweighted_at_reference,
                c.weighted_at_reference,
                c.queries_to_match
                    .map_or("not reached".into(), |q| q.to_string()),
                c.query_savings.map_or("–".into(), |x| format!("{x:.1}×")),
            );
        }
    }
    s
}

/// The CSV: one row per (panel, arm, query count).
pub fn csv(fig: &FigureResults) -> String {
    let mut s = String::from("figure,panel,arm,scheme,queries,mean_suboptimality,stderr\n");
    for p in &fig.panels {
        for a in &p.results.arms {
            for (q, (m, e)) in a.mean.iter().zip(&a.stderr).enumerate() {
                let _ = writeln!(
                    s,
                    "{},\"{}\",\"{}\",{},{q},{m:.6},{e:.6}",
                    fig.figure.id(),
                    p.label,
                    a.label,
                    a.scheme
                );
            }
        }
    }
    s
}

/// The SVG plot: one panel per experiment, mean ± standard error per arm.
pub fn svg(fig: &FigureResults) -> String {
    let charts: Vec<Chart> = fig
        .panels
        .iter()
        .map(|p| Chart {
            title: p.label.clone(),
            x_label: "number of queries".into(),
            y_label: "sub-optimality".into(),
            series: p
                .results
                .arms
                .iter()
                .map(|a| Series {
                    label: a.label.clone(),
                    points: a
                        .mean
                        .iter()
                        .enumerate()
                        .map(|(q, &m)| (q as f64, m))
                        .collect(),
                    band: Some(a.stderr.clone()),
                })
                .collect(),
        })
        .collect();
    render_svg(&fig.title, &charts, 3)
}

/// Paths of the files written for one figure.
#[derive(Debug, Clone)]
pub struct Written {
    /// results.json
    pub json: PathBuf,
    /// curves.csv
    pub csv: PathBuf,
    /// table.md
    pub markdown: PathBuf,
    /// plot.svg
    pub svg: PathBuf,
}

/// Writes `text` to `path` atomically, the error naming the file.
pub(crate) fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    datasets::write_atomic(path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes results.json, curves.csv, table.md and plot.svg under `dir`.
pub fn write_figure(fig: &FigureResults, dir: &Path) -> anyhow::Result<Written> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let w = Written {
        json: dir.join("results.json"),
        csv: dir.join("curves.csv"),
        markdown: dir.join("table.md"),
        svg: dir.join("plot.svg"),
    };
    write_atomic(&w.json, &(serde_json::to_string_pretty(fig)? + "\n"))?;
    write_atomic(&w.csv, &csv(fig))?;
    write_atomic(&w.markdown, &markdown(fig))?;
    write_atomic(&w.svg, &svg(fig))?;
    Ok(w)
}

/// Finished cells under `<dir>/cells/*/result.json` (a sweep's directory) or, when there is
/// no `cells` folder, `<dir>/*/result.json` (the parent of `pbrl run` directories), sorted by
/// cell id. Cells still in flight (no `result.json` yet) are not results and are left out.
pub fn load_results(dir: &Path) -> anyhow::Result<Vec<oprl_baselines::CellResult>> {
    load_results_where(dir, &|_| true)
}

/// [`load_results`], keeping only the cells whose `result.json` path `keep` accepts (the book
/// test holds pages to the committed cells, not to those a running sweep just wrote).
pub fn load_results_where(
    dir: &Path,
    keep: &dyn Fn(&Path) -> bool,
) -> anyhow::Result<Vec<oprl_baselines::CellResult>> {
    let cells = if dir.join("cells").is_dir() {
        dir.join("cells")
    } else {
        dir.to_path_buf()
    };
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(&cells) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(anyhow::anyhow!("reading {}: {e}", cells.display())),
    };
    let mut folders: Vec<_> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    folders.sort();
    for folder in folders {
        let p = folder.join("result.json");
        if !keep(&p) {
            continue;
        }
        let text = match std::fs::read_to_string(&p) {
            Ok(t) => t,
            // A cell still running (or never started) has no result yet.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => anyhow::bail!("reading {}: {e}", p.display()),
        };
        let r = oprl_baselines::CellResult::from_json(&text)
            .with_context(|| format!("parsing {}", p.display()))?;
        let name = folder.file_name().map(|n| n.to_string_lossy().into_owned());
        if name.as_deref() != Some(r.spec.id().as_str()) {
            anyhow::bail!(
                "{} holds the result of cell `{}`, not of its folder `{}` (copied or moved by \
                 hand?); move it to its own folder or delete it",
                p.display(),
                r.spec.id(),
                name.unwrap_or_default()
            );
        }
        out.push(r);
    }
    Ok(out)
}

/// Which cells of the reported directories a report keeps: those of the named methods (every
/// budget of each: `pt` keeps `pt-q5` and `pt-q20` too), tasks and seeds; an empty list
/// keeps all.
/// A figure that shares cells with another (Fig. 4's 10-query column is Fig. 3's cells)
/// reports both directories with the methods it shows.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    /// Method names (a cell's `method.name`), in the order the tables list their rows.
    pub methods: Vec<String>,
    /// Task names (`push-v3`, `maze-medium`).
    pub tasks: Vec<String>,
    /// Seeds (`0, 1, 2`): a figure whose columns come from directories of different seed
    /// counts compares them on the seeds they share.
    pub seeds: Vec<u64>,
}

impl Selection {
    /// Every cell.
    pub fn all() -> Self {
        Self::default()
    }

    /// The cells of `results` it keeps. A method or task it names that no cell has is an
    /// error listing what the cells have (a typo would otherwise drop a row in silence).
    pub fn apply(
        &self,
        results: Vec<oprl_baselines::CellResult>,
        dirs: &[PathBuf],
    ) -> anyhow::Result<Vec<oprl_baselines::CellResult>> {
        let where_ = || {
            dirs.iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let check = |what: &str, wanted: &[String], have: Vec<String>| -> anyhow::Result<()> {
            if let Some(w) = wanted.iter().find(|w| !have.contains(w)) {
                let mut have = have;
                have.sort();
                have.dedup();
                anyhow::bail!(
                    "--{what}: no cell of `{w}` under {} (its cells have: {})",
                    where_(),
                    have.join(", ")
                );
            }
            Ok(())
        };
        check(
            "methods",
            &self.methods,
            results.iter().map(|r| r.spec.method.name.clone()).collect(),
        )?;
        check(
            "tasks",
            &self.tasks,
            results.iter().map(|r| r.spec.task.name()).collect(),
        )?;
        check(
            "only-seeds",
            &self.seeds.iter().map(u64::to_string).collect::<Vec<_>>(),
            results.iter().map(|r| r.spec.seed.to_string()).collect(),
        )?;
        let mut kept: Vec<_> = results
            .into_iter()
            .filter(|r| self.methods.is_empty() || self.methods.contains(&r.spec.method.name))
            .filter(|r| self.tasks.is_empty() || self.tasks.contains(&r.spec.task.name()))
            .filter(|r| self.seeds.is_empty() || self.seeds.contains(&r.spec.seed))
            .collect();
        // Rows in the order named (a stable sort: each method's cells keep theirs).
        kept.sort_by_key(|r| self.methods.iter().position(|m| *m == r.spec.method.name));
        Ok(kept)
    }
}

/// The finished cells of every directory in `dirs`: what `pbrl report` reports. A directory
/// without a finished cell is an error naming it.
pub fn load_reported(dirs: &[PathBuf]) -> anyhow::Result<Vec<oprl_baselines::CellResult>> {
    load_reported_where(dirs, &Selection::all(), &|_| true)
}

/// [`load_reported`] of the cells `select` keeps whose `result.json` path `keep` accepts.
pub fn load_reported_where(
    dirs: &[PathBuf],
    select: &Selection,
    keep: &dyn Fn(&Path) -> bool,
) -> anyhow::Result<Vec<oprl_baselines::CellResult>> {
    let mut results = Vec::new();
    for dir in dirs {
        let found = load_results_where(dir, keep)?;
        anyhow::ensure!(
            !found.is_empty(),
            "no finished cells under {} (expected <dir>/cells/*/result.json or <dir>/*/result.json)",
            dir.display()
        );
        results.extend(found);
    }
    select.apply(results, dirs)
}

/// `pbrl report`'s Markdown: the score table, the scores per seed, the IQM and reward
/// diagnostics, the paired differences of `contrasts` ([`contrast_table`]), the
/// reward-quality line, the selection diagnostics and the table against the swept setting
/// (Fig. 4's budgets, Fig. 8/9's segment lengths) where the results have them, and the
/// provenance line, separated by blank lines. A method whose cells ran at different settings
/// has a row per setting, named by what differs. A contrast naming a method no cell has is an
/// error.
pub fn markdown_report(
    results: &[oprl_baselines::CellResult],
    contrasts: &[Contrast],
) -> anyhow::Result<String> {
    let rows = named_rows(results);
    // The swept setting and the scores along it, grouped once for both tables that use it.
    let sweep = swept_scores(results);
    let mut parts = vec![score_table(&rows, &scale_label(&rows))];
    parts.extend(seeds_table(&rows));
    parts.push(aggregate_table(&rows));
    parts.extend(contrast_table_along(
        results,
        contrasts,
        sweep.as_ref().map(|(swept, _)| *swept),
    )?);
    parts.extend(reward_and_score_line(&rows));
    parts.extend(selection_table(&rows));
    parts.extend(sweep.map(|(swept, by)| swept_table_of(swept, &by)));
    parts.extend(provenance_line(&rows));
    Ok(parts
        .iter()
        .map(|p| p.trim_end())
        .collect::<Vec<_>>()
        .join("\n\n")
        + "\n")
}

/// Methods and tasks of `results` in first-seen order.
fn rows_and_columns(summary: &[oprl_baselines::ScoreSummary]) -> (Vec<String>, Vec<String>) {
    let mut methods: Vec<String> = Vec::new();
    let mut tasks: Vec<String> = Vec::new();
    for s in summary {
        if !methods.contains(&s.method) {
            methods.push(s.method.clone());
        }
        if !tasks.contains(&s.task) {
            tasks.push(s.task.clone());
        }
    }
    (methods, tasks)
}

/// "N seeds", or for a partly computed sweep "a–b seeds (entries of fewer than b marked [n =
/// …])": the tables that say it mark every entry of fewer seeds than the most.
fn over_seeds(fewest: usize, most: usize) -> String {
    if fewest == most {
        format!("{most} seed{}", if most == 1 { "" } else { "s" })
    } else {
        format!("{fewest}–{most} seeds (entries of fewer than {most} marked [n = …])")
    }
}

/// The comparison table: one row per method, one column per task, mean ± std over seeds,
/// with the scale in the header and the wall time per cell; where the paper published the
/// same row, its number follows in parentheses.
pub fn score_table(results: &[oprl_baselines::CellResult], scale: &str) -> String {
    let summary = oprl_baselines::summarize(results);
    let (methods, tasks) = rows_and_columns(&summary);
    let mut out = String::new();
    let seeds = summary.iter().map(|s| s.seeds).max().unwrap_or(0);
    let fewest = summary.iter().map(|s| s.seeds).min().unwrap_or(0);
    let over = over_seeds(fewest, seeds);
    let _ = writeln!(
        out,
        "Score (success rate x 100), mean ± std over {over}, scale `{scale}` (reduced steps and networks: not the paper's numbers)\n"
    );
    let any_paper = methods.iter().any(|m| {
        tasks
            .iter()
            .any(|t| oprl_baselines::paper_score(t, m).is_some())
    });
    let _ = writeln!(out, "| method | {} | s / cell |", tasks.join(" | "));
    let _ = writeln!(out, "|---|{}---|", "---|".repeat(tasks.len()));
    for m in &methods {
        let mut row = format!("| {m} |");
        let mut secs = Vec::new();
        for t in &tasks {
            match summary.iter().find(|s| &s.method == m && &s.task == t) {
                Some(s) => {
                    let _ = write!(row, " {:.1} ± {:.1}", s.mean, s.std);
                    if s.seeds < seeds {
                        let _ = write!(row, " [n = {}]", s.seeds);
                    }
                    if let Some((pm, ps)) = oprl_baselines::paper_score(t, m) {
                        let _ = write!(row, " ({pm:.1} ± {ps:.1})");
                    }
                    row.push_str(" |");
                    secs.push(s.seconds);
                }
                None => row.push_str(" – |"),
            }
        }
        let mean_secs = secs.iter().sum::<f64>() / secs.len().max(1) as f64;
        let _ = write!(row, " {mean_secs:.0} |");
        let _ = writeln!(out, "{row}");
    }
    if any_paper {
        let mut sources: Vec<&str> = Vec::new();
        for source in tasks.iter().filter_map(|t| oprl_baselines::paper_source(t)) {
            if !sources.contains(&source) {
                sources.push(source);
            }
        }
        let _ = writeln!(
            out,
            "\nIn parentheses: the paper's number for the same method and task ({}).",
            sources.join("; ")
        );
    }
    out
}

/// Every cell's score by seed: one row per method, one column per task, the scores in seed
/// order with `–` where a seed of the sweep has no result (yet), so that a page's prose about
/// single seeds, and a reader's own statistics, start from the numbers themselves. `None`
/// when no entry has more than one seed (the score table then holds every number).
pub fn seeds_table(results: &[oprl_baselines::CellResult]) -> Option<String> {
    let summary = oprl_baselines::summarize(results);
    if summary.iter().all(|s| s.seeds < 2) {
        return None;
    }
    let (methods, tasks) = rows_and_columns(&summary);
    let mut seeds: Vec<u64> = results.iter().map(|r| r.spec.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    let listed = if seeds.iter().zip(0..).all(|(&s, i)| s == i) {
        format!("seeds 0–{}", seeds.len() - 1)
    } else {
        let names: Vec<String> = seeds.iter().map(u64::to_string).collect();
        format!("seeds {}", names.join(", "))
    };
    let mut out = format!(
        "Score per seed ({listed}, in that order; – not computed):\n\n| method | {} |\n|---|{}\n",
        tasks.join(" | "),
        "---|".repeat(tasks.len())
    );
    for m in &methods {
        let mut row = format!("| {m} |");
        for t in &tasks {
            let entry: Vec<String> = seeds
                .iter()
                .map(|&seed| {
                    results
                        .iter()
                        .find(|r| {
                            r.spec.seed == seed
                                && &r.spec.method.label() == m
                                && &r.spec.task.name() == t
                        })
                        .map_or_else(|| "–".to_string(), |r| seed_score(r.score))
                })
                .collect();
            let _ = write!(row, " {} |", entry.join(" "));
        }
        let _ = writeln!(out, "{row}");
    }
    Some(out)
}

/// A score as the per-seed table prints it: whole numbers without a decimal (a success rate
/// of 50 episodes is a whole percentage; `28.000000000000004` is 28), others to one decimal.
fn seed_score(score: f64) -> String {
    if (score - score.round()).abs() < 1e-6 {
        format!("{score:.0}")
    } else {
        format!("{score:.1}")
    }
}

/// The IQM of every run of `groups` (one group per task: its seeds) with its 95%
/// stratified-bootstrap interval, as the tables print it: `56.0 [41.0, 62.3]`. Resampling
/// within a task of one seed always draws that seed, so where a task has a single run the
/// bootstrap cannot see its spread and its interval would be too narrow (`[56.0, 56.0]` for
/// one seed everywhere): the tables print no interval then, and say why.
fn iqm_with_interval(groups: &[Vec<f64>]) -> String {
    with_interval(groups, oprl_baselines::iqm)
}

/// [`iqm_with_interval`] for any statistic of the runs.
fn with_interval(groups: &[Vec<f64>], statistic: impl Fn(&[f64]) -> f64) -> String {
    let (p, lo, hi) = oprl_baselines::stratified_bootstrap(groups, statistic, 2000, 0.95, 0);
    let single = groups.iter().filter(|g| g.len() == 1).count();
    if single == 0 {
        return format!("{p:.1} [{lo:.1}, {hi:.1}]");
    }
    let tasks = groups.iter().filter(|g| !g.is_empty()).count();
    if single == tasks {
        format!("{p:.1} [no interval: 1 seed]")
    } else {
        format!("{p:.1} [no interval: 1 seed on {single} of {tasks} tasks]")
    }
}

/// Per method: the IQM of every run (all tasks and seeds) with its 95% stratified-bootstrap
/// interval, the data's and the learned reward's diagnostics, and where the time of a cell
/// goes.
pub fn aggregate_table(results: &[oprl_baselines::CellResult]) -> String {
    let summary = oprl_baselines::summarize(results);
    let (methods, tasks) = rows_and_columns(&summary);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "| method | IQM [95% CI] | label acc. | held-out pair acc. | reward corr. | s queries | s IQL | s eval | s total |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|");
    for m in &methods {
        let runs: Vec<&oprl_baselines::CellResult> = results
            .iter()
            .filter(|r| &r.spec.method.label() == m)
            .collect();
        let groups: Vec<Vec<f64>> = tasks
            .iter()
            .map(|t| {
                runs.iter()
                    .filter(|r| &r.spec.task.name() == t)
                    .map(|r| r.score)
                    .collect()
            })
            .collect();
        let iqm = iqm_with_interval(&groups);
        let n = runs.len().max(1) as f64;
        let mean = |f: &dyn Fn(&oprl_baselines::CellResult) -> f64| {
            runs.iter().map(|r| f(r)).sum::<f64>() / n
        };
        let reward = |f: &dyn Fn(&oprl_baselines::RewardDiagnostics) -> f64| -> String {
            // Non-finite: a diagnostic the result's version did not record.
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.reward.as_ref().map(f))
                .filter(|x| x.is_finite())
                .collect();
            if v.is_empty() {
                "–".into()
            } else {
                format!("{:.2}", v.iter().sum::<f64>() / v.len() as f64)
            }
        };
        let _ = writeln!(
            out,
            "| {m} | {iqm} | {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.0} |",
            reward(&|d| d.label_accuracy),
            reward(&|d| d.pair_accuracy),
            reward(&|d| d.reward_correlation),
            mean(&|r| r.timings.queries + r.timings.relabel),
            mean(&|r| r.timings.iql),
            mean(&|r| r.timings.evaluation),
            mean(&|r| r.timings.total),
        );
    }
    out
}

/// How far the learned reward's quality goes with the score, task by task (tasks differ in
/// difficulty, so cells of different tasks are not ranked together): over each task's
/// learned-reward cells (every method and seed), Spearman's ρ of the score with the held-out
/// pair accuracy and with the reward correlation. Where ρ is high the score follows what the
/// labels taught, and a method's reward diagnostics are a quieter read of it than its score;
/// where it is low, IQL or evaluation noise decides. Tasks of fewer than five such cells are
/// left out; `None` when none is left.
pub fn reward_and_score_line(results: &[oprl_baselines::CellResult]) -> Option<String> {
    let mut tasks: Vec<String> = Vec::new();
    for r in results {
        if !tasks.contains(&r.spec.task.name()) {
            tasks.push(r.spec.task.name());
        }
    }
    let rho = |x: &[f64], y: &[f64]| {
        oprl_baselines::spearman(x, y)
            .map_or("undefined (constant)".to_string(), |r| format!("{r:.2}"))
    };
    let mut entries = Vec::new();
    for t in &tasks {
        let cells: Vec<(f64, f64, f64)> = results
            .iter()
            .filter(|r| &r.spec.task.name() == t)
            .filter_map(|r| {
                let d = r.reward.as_ref()?;
                (d.pair_accuracy.is_finite() && d.reward_correlation.is_finite()).then_some((
                    r.score,
                    d.pair_accuracy,
                    d.reward_correlation,
                ))
            })
            .collect();
        if cells.len() < 5 {
            continue;
        }
        let column = |i: usize| -> Vec<f64> { cells.iter().map(|c| [c.0, c.1, c.2][i]).collect() };
        let score = column(0);
        entries.push(format!(
            "{t} {} / {} (n = {})",
            rho(&column(1), &score),
            rho(&column(2), &score),
            cells.len()
        ));
    }
    if entries.is_empty() {
        return None;
    }
    Some(format!(
        "Reward quality and score, per task over its learned-reward cells: Spearman ρ of the \
         score with the held-out pair accuracy / with the reward correlation: {}.",
        entries.join("; ")
    ))
}

/// Which code and CPUs computed the cells, with a count each: `"Computed at 274aa98 (12
/// cells), not recorded (128 cells); on AMD EPYC 7B13, avx512f kernels (12 cells)."` ("not
/// recorded": cells written before results carried their provenance; a CPU without its
/// kernel family: cells written before that was recorded). `None` when no cell records it.
pub fn provenance_line(results: &[oprl_baselines::CellResult]) -> Option<String> {
    /// "key (n cells)" for each distinct key, the most cells first (then by name), the
    /// unrecorded last.
    fn phrase(keys: impl Iterator<Item = Option<String>>) -> String {
        const UNRECORDED: &str = "not recorded";
        let mut list: Vec<(String, usize)> = Vec::new();
        for k in keys {
            *slot(&mut list, k.unwrap_or_else(|| UNRECORDED.into())) += 1;
        }
        list.sort_by(|a, b| {
            let order = |(k, n): &(String, usize)| (k == UNRECORDED, std::cmp::Reverse(*n));
            order(a).cmp(&order(b)).then_with(|| a.0.cmp(&b.0))
        });
        list.iter()
            .map(|(k, n)| match n {
                1 => format!("{k} (1 cell)"),
                n => format!("{k} ({n} cells)"),
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
    if results.iter().all(|r| r.provenance.is_none()) {
        return None;
    }
    let code = phrase(
        results
            .iter()
            .map(|r| r.provenance.as_ref().map(|p| p.code_label())),
    );
    let cpus = phrase(
        results
            .iter()
            .filter_map(|r| r.provenance.as_ref())
            .map(|p| p.machine_label()),
    );
    Some(format!("Computed at {code}; on {cpus}."))
}

/// The selection diagnostics per method (means over its cells), for results that carry
/// them: the pool sizes actually built, the chosen items' mean `|Σw|` against the pool's,
/// the share of decided labels won by the larger `Σw`, ties, reuse and distinct segments.
/// `None` when no result has them (cells of earlier versions).
pub fn selection_table(results: &[oprl_baselines::CellResult]) -> Option<String> {
    let summary = oprl_baselines::summarize(results);
    let (methods, _) = rows_and_columns(&summary);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Selection diagnostics (means over cells): the candidate segments and pool items \
         actually built, mean |Σw| of the chosen items against the pool's, the share of \
         decided labels won by the item with the larger Σw, ties, the most labels one item \
         was in, distinct segments asked, queries comparing one segment with itself.\n"
    );
    let _ = writeln!(
        out,
        "| method | candidates | pool items | chosen \\|Σw\\| | pool \\|Σw\\| | larger Σw wins | ties | max reuse | distinct segments | same-segment pairs |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|");
    let mut any = false;
    for m in &methods {
        let d: Vec<&query_strategy::SelectionDiagnostics> = results
            .iter()
            .filter(|r| &r.spec.method.label() == m)
            .filter_map(|r| r.selection.as_ref())
            .collect();
        if d.is_empty() {
            continue;
        }
        any = true;
        let mean = |f: &dyn Fn(&query_strategy::SelectionDiagnostics) -> f64| {
            d.iter().map(|x| f(x)).sum::<f64>() / d.len() as f64
        };
        let wins: Vec<f64> = d.iter().filter_map(|x| x.larger_weight_sum_wins).collect();
        let wins = if wins.is_empty() {
            "–".to_string()
        } else {
            format!("{:.2}", wins.iter().sum::<f64>() / wins.len() as f64)
        };
        let _ = writeln!(
            out,
            "| {m} | {:.0} | {:.0} | {:.2} | {:.2} | {wins} | {:.2} | {:.1} | {:.1} | {:.1} |",
            mean(&|x| x.candidate_segments as f64),
            mean(&|x| x.pool_items as f64),
            mean(&|x| x.chosen_mean_abs_weight_sum),
            mean(&|x| x.pool_mean_abs_weight_sum),
            mean(&|x| x.tie_share),
            mean(&|x| x.max_item_reuse as f64),
            mean(&|x| x.distinct_segments as f64),
            mean(&|x| x.same_segment_pairs as f64),
        );
    }
    any.then_some(out)
}

/// The score table as a LaTeX `tabular` (booktabs), mean ± std over seeds.
pub fn latex_table(results: &[oprl_baselines::CellResult], scale: &str) -> String {
    let summary = oprl_baselines::summarize(results);
    let (methods, tasks) = rows_and_columns(&summary);
    let esc = |x: &str| x.replace('_', "\\_");
    let mut out = String::new();
    let _ = writeln!(
        out,
        "% pbrl report, scale {scale}: success rate x 100, mean ± std over seeds"
    );
    let _ = writeln!(out, "\\begin{{tabular}}{{l{}}}", "c".repeat(tasks.len()));
    let _ = writeln!(out, "\\toprule");
    let _ = writeln!(
        out,
        "Method & {} \\\\",
        tasks.iter().map(|t| esc(t)).collect::<Vec<_>>().join(" & ")
    );
    let _ = writeln!(out, "\\midrule");
    for m in &methods {
        let cells: Vec<String> = tasks
            .iter()
            .map(
                |t| match summary.iter().find(|s| &s.method == m && &s.task == t) {
                    Some(s) => format!("${:.1} \\pm {:.1}$", s.mean, s.std),
                    None => "--".into(),
                },
            )
            .collect();
        let _ = writeln!(out, "{} & {} \\\\", esc(m), cells.join(" & "));
    }
    let _ = writeln!(out, "\\bottomrule\n\\end{{tabular}}");
    out
}

/// The settings a cell ran at, as (key, value) pairs: its scale and each override.
fn setting_pairs(r: &oprl_baselines::CellResult) -> Vec<(String, String)> {
    let mut pairs = vec![("scale".to_string(), r.spec.scale.name().to_string())];
    if let Ok(serde_json::Value::Object(map)) = serde_json::to_value(&r.spec.overrides) {
        for (k, v) in map {
            let value = match v.as_str() {
                Some(text) => text.to_string(),
                None => v.to_string(),
            };
            pairs.push((k, value));
        }
    }
    pairs
}

/// Per cell, the settings it ran at beyond those every cell shares, leaving out the keys
/// `joined` (settings a table puts in one row): empty for every cell when they share their
/// settings (one directory).
fn extra_settings(
    results: &[oprl_baselines::CellResult],
    joined: &[&str],
) -> Vec<Vec<(String, String)>> {
    let pairs: Vec<Vec<(String, String)>> = results
        .iter()
        .map(|r| {
            let mut p = setting_pairs(r);
            p.retain(|(k, _)| !joined.contains(&k.as_str()));
            p
        })
        .collect();
    let Some(first) = pairs.first() else {
        return Vec::new();
    };
    let common: Vec<&(String, String)> = first
        .iter()
        .filter(|p| pairs.iter().all(|q| q.contains(p)))
        .collect();
    pairs
        .iter()
        .map(|q| q.iter().filter(|p| !common.contains(p)).cloned().collect())
        .collect()
}

/// The tag naming `extra` settings in a row's name: `[precision=bf16, segment_length=100]`.
fn settings_tag(extra: &[(String, String)]) -> String {
    let pairs: Vec<String> = extra.iter().map(|(k, v)| format!("{k}={v}")).collect();
    format!("[{}]", pairs.join(", "))
}

/// A row's name without its budget: the method's, followed by a tag of the `extra` settings
/// ([`extra_settings`]), e.g. `pt-ob-vd [precision=bf16]`.
fn row_stem(m: &oprl_baselines::MethodConfig, extra: &[(String, String)]) -> String {
    if extra.is_empty() {
        return m.base_name().to_string();
    }
    let tag = settings_tag(extra);
    match m.budget() {
        Some(b) if b != oprl_baselines::method::PAPER_BUDGET => {
            format!("{} {tag}", m.base_name())
        }
        _ => format!("{} {tag}", m.name),
    }
}

/// A row's name: [`row_stem`] and, as [`oprl_baselines::MethodConfig::label`] writes it, the
/// budget when it is not the paper's (`pt [precision=bf16]-q5`).
fn row_name(m: &oprl_baselines::MethodConfig, extra: &[(String, String)]) -> String {
    if extra.is_empty() {
        return m.label();
    }
    match m.budget() {
        Some(b) if b != oprl_baselines::method::PAPER_BUDGET => {
            format!("{}-q{b}", row_stem(m, extra))
        }
        _ => row_stem(m, extra),
    }
}

/// The cells with each method renamed to its row: where one method's cells ran at different
/// settings (several directories reported together: `pbrl report --dir A --dir B`), each
/// setting gets its own row, the method's name followed by the settings its cells have beyond
/// those every cell shares, e.g. `pt-ob-vd [precision=bf16]` beside `pt-ob-vd`. When every
/// cell shares its settings (one directory), nothing is renamed.
fn named_rows(results: &[oprl_baselines::CellResult]) -> Vec<oprl_baselines::CellResult> {
    let mut rows = results.to_vec();
    for (r, extra) in rows.iter_mut().zip(extra_settings(results, &[])) {
        if !extra.is_empty() {
            // `label()` then reads the row's name, as an untagged row's does.
            r.spec.method.name = row_name(&r.spec.method, &extra);
        }
    }
    rows
}

/// The scale the results ran at, for table headers: its name, the settings overrides when
/// there are any, and every distinct one (in first-seen order) when the cells differ.
pub fn scale_label(results: &[oprl_baselines::CellResult]) -> String {
    let mut labels: Vec<String> = Vec::new();
    for r in results {
        let o = &r.spec.overrides;
        let label = if o.is_empty() {
            r.spec.scale.name().to_string()
        } else {
            format!("{} with {}", r.spec.scale.name(), o.describe())
        };
        if !labels.contains(&label) {
            labels.push(label);
        }
    }
    match labels.len() {
        1 => labels.remove(0),
        _ => format!("mixed: {}", labels.join("; ")),
    }
}

/// The entry of `key` in a first-seen-order association list, added empty if missing.
fn slot<K: PartialEq, V: Default>(list: &mut Vec<(K, V)>, key: K) -> &mut V {
    let i = match list.iter().position(|(k, _)| *k == key) {
        Some(i) => i,
        None => {
            list.push((key, V::default()));
            list.len() - 1
        }
    };
    &mut list[i].1
}

/// The segment length `r`'s queries compared: its recorded settings', else its scale's with its
/// overrides; `None` when neither can be read.
fn segment_length(r: &oprl_baselines::CellResult) -> Option<usize> {
    match &r.settings {
        Some(s) => Some(s.segment_length),
        None => Some(r.spec.settings().ok()?.segment_length),
    }
}

/// A setting the tables and plots can put on their x axis: Fig. 4's query budget
/// (`pbrl queries`) or Fig. 8/9's segment length (directories of `pbrl ablate` at several
/// `--segment-length`s reported together).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Swept {
    Budget,
    SegmentLength,
}

/// Settings left out of a row's name where the segment length is swept, so that a method's
/// cells at every length share a row: the length itself, and `eval_until_success`, which ends
/// an episode at its first success and so leaves the success rate as it is.
const JOINED_ACROSS_LENGTHS: &[&str] = &["segment_length", "eval_until_success"];

impl Swept {
    /// The settings a row joins: its cells differ in them.
    fn joined(self) -> &'static [&'static str] {
        match self {
            Swept::Budget => &[],
            Swept::SegmentLength => JOINED_ACROSS_LENGTHS,
        }
    }

    /// The row of `r`, whose settings beyond every cell's are `extra`
    /// ([`extra_settings`] without [`Swept::joined`]), and its value of the setting; `None`
    /// for True Reward (no queries, no segments) and for a result that records no settings.
    fn point(
        self,
        r: &oprl_baselines::CellResult,
        extra: &[(String, String)],
    ) -> Option<(String, usize)> {
        let budget = r.spec.method.budget()?;
        match self {
            Swept::Budget => Some((row_stem(&r.spec.method, extra), budget)),
            Swept::SegmentLength => Some((row_name(&r.spec.method, extra), segment_length(r)?)),
        }
    }

    /// What the tables and the plot call this setting.
    fn words(self) -> &'static SweptWords {
        match self {
            Swept::Budget => &SweptWords {
                title: "Score against the number of queries",
                figure: "Fig. 4",
                noun: "budget",
                axis: "number of queries",
            },
            Swept::SegmentLength => &SweptWords {
                title: "Score against the segment length",
                figure: "Fig. 8/9",
                noun: "length",
                axis: "segment length (steps)",
            },
        }
    }

    /// A column header.
    fn column(self, value: usize) -> String {
        match self {
            Swept::Budget => format!("{value} queries"),
            Swept::SegmentLength => format!("length {value}"),
        }
    }
}

/// The words of a [`Swept`] setting.
struct SweptWords {
    /// The plot's title, and the table's with the paper's figure after it.
    title: &'static str,
    /// The paper's figure of this sweep.
    figure: &'static str,
    /// One value of the setting, in words.
    noun: &'static str,
    /// The plot's x axis.
    axis: &'static str,
}

/// Scores grouped by task, then row, then value of the swept setting, in first-seen order.
type BySetting = Vec<(String, Vec<RowPoints>)>;

/// One row's scores per value of the swept setting: (row, [(value, scores)]).
type RowPoints = (String, Vec<(usize, Vec<f64>)>);

fn scores_by(results: &[oprl_baselines::CellResult], swept: Swept) -> BySetting {
    let mut out: BySetting = Vec::new();
    for (r, extra) in results.iter().zip(extra_settings(results, swept.joined())) {
        let Some((row, value)) = swept.point(r, &extra) else {
            continue;
        };
        let rows = slot(&mut out, r.spec.task.name());
        let values = slot(rows, row);
        match values.iter_mut().find(|(v, _)| *v == value) {
            Some((_, scores)) => scores.push(r.score),
            None => values.push((value, vec![r.score])),
        }
    }
    for (_, rows) in &mut out {
        for (_, values) in rows.iter_mut() {
            values.sort_by_key(|(v, _)| *v);
        }
    }
    out
}

/// The setting `results` sweep (some row ran at two or more of its values) and their scores
/// along it; the budget first.
fn swept_scores(results: &[oprl_baselines::CellResult]) -> Option<(Swept, BySetting)> {
    [Swept::Budget, Swept::SegmentLength]
        .into_iter()
        .map(|swept| (swept, scores_by(results, swept)))
        .find(|(_, by)| {
            by.iter()
                .any(|(_, rows)| rows.iter().any(|(_, values)| values.len() > 1))
        })
}

/// Fig. 4's table — score against the number of queries, one table per task, mean ± std over
/// seeds, then the IQM over the tasks — when the results sweep the budget (`pbrl queries`), or
/// the same against the segment length (Fig. 8/9) when they sweep that instead; `None` when
/// they sweep neither.
pub fn swept_table(results: &[oprl_baselines::CellResult]) -> Option<String> {
    swept_scores(results).map(|(swept, by)| swept_table_of(swept, &by))
}

/// [`swept_table`] of scores already grouped along the `swept` setting.
fn swept_table_of(swept: Swept, by: &BySetting) -> String {
    let counts = by
        .iter()
        .flat_map(|(_, m)| m.iter().flat_map(|(_, b)| b.iter().map(|(_, v)| v.len())));
    let most = counts.clone().max().unwrap_or(0);
    let fewest = counts.min().unwrap_or(0);
    // Columns can differ in seeds (Fig. 4's 10-query column may be another figure's cells).
    let mut out = format!(
        "{} ({}), mean ± std over {}\n",
        swept.words().title,
        swept.words().figure,
        over_seeds(fewest, most)
    );
    if swept == Swept::SegmentLength {
        out.push_str(
            "\nA row joins one method's cells at every length (the score table names each \
             directory's settings; `eval_until_success` does not change a success rate).\n",
        );
    }
    // The values of some rows, ascending; a table's header over them.
    let values_of = |rows: &[&RowPoints]| -> Vec<usize> {
        let mut values: Vec<usize> = rows
            .iter()
            .flat_map(|(_, b)| b.iter().map(|x| x.0))
            .collect();
        values.sort_unstable();
        values.dedup();
        values
    };
    let header = |out: &mut String, values: &[usize]| {
        out.push_str("| method |");
        for v in values {
            let _ = write!(out, " {} |", swept.column(*v));
        }
        let _ = write!(out, "\n|---|{}\n", "---|".repeat(values.len()));
    };
    for (task, rows) in by {
        let values = values_of(&rows.iter().collect::<Vec<_>>());
        let _ = write!(out, "\n{task}\n\n");
        header(&mut out, &values);
        for (row, b) in rows {
            let _ = write!(out, "| {row} |");
            for value in &values {
                match b.iter().find(|x| x.0 == *value) {
                    Some((_, v)) => {
                        let (m, s, _) = mean_std_se(v);
                        let _ = write!(out, " {m:.1} ± {s:.1}");
                        if v.len() < most {
                            let _ = write!(out, " [n = {}]", v.len());
                        }
                        out.push_str(" |");
                    }
                    None => out.push_str(" – |"),
                }
            }
            out.push('\n');
        }
    }
    // Over the tasks: per row and value, the IQM of every cell (all tasks and seeds) with
    // its 95% stratified-bootstrap interval, as the aggregate table gives it per row.
    let mut names: Vec<&str> = Vec::new();
    for (_, rows) in by {
        for (name, _) in rows {
            if !names.contains(&name.as_str()) {
                names.push(name);
            }
        }
    }
    let all: Vec<&RowPoints> = by.iter().flat_map(|(_, m)| m).collect();
    let values = values_of(&all);
    let _ = write!(
        out,
        "\nOver the {} task{}: IQM [95% CI] of every cell of a method and {} (n: cells)\n\n",
        by.len(),
        if by.len() == 1 { "" } else { "s" },
        swept.words().noun
    );
    header(&mut out, &values);
    for name in names {
        let _ = write!(out, "| {name} |");
        for value in &values {
            let groups: Vec<Vec<f64>> = by
                .iter()
                .filter_map(|(_, m)| m.iter().find(|(row, _)| row == name))
                .filter_map(|(_, b)| b.iter().find(|x| x.0 == *value).map(|x| x.1.clone()))
                .collect();
            let n: usize = groups.iter().map(Vec::len).sum();
            if n == 0 {
                out.push_str(" – |");
                continue;
            }
            let _ = write!(out, " {} (n = {n}) |", iqm_with_interval(&groups));
        }
        out.push('\n');
    }
    out
}

/// A paired comparison of two methods, `a − b`, on the cells both have (`pbrl report
/// --contrast a:b`): the same task, seed and settings, so the same dataset, teacher and
/// evaluation episodes, and the difference leaves out what the task and seed add to both.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Contrast {
    /// The method whose gain it measures (`opride`).
    pub a: String,
    /// The method it is measured against (`pt-ob-vd`).
    pub b: String,
}

impl std::str::FromStr for Contrast {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text.split_once(':') {
            Some((a, b)) if !a.is_empty() && !b.is_empty() && !b.contains(':') => Ok(Contrast {
                a: a.to_string(),
                b: b.to_string(),
            }),
            _ => Err(format!(
                "`{text}`: expected a contrast `A:B`, method A against method B \
                 (`opride:pt-ob-vd`)"
            )),
        }
    }
}

/// The table of `contrasts` (`None` when there are none): per contrast, and per value of the
/// swept setting where the results sweep one ([`swept_table`]), the mean of the paired
/// differences A − B over every (task, seed) both methods have, with its 95%
/// stratified-bootstrap interval (seeds resampled within each task), and how many pairs A
/// won, tied and lost. A method without a budget (True Reward) pairs with the other's cells
/// at every budget and length. A contrast naming a method no cell has is an error listing
/// the methods the cells have.
pub fn contrast_table(
    results: &[oprl_baselines::CellResult],
    contrasts: &[Contrast],
) -> anyhow::Result<Option<String>> {
    let swept = match contrasts.is_empty() {
        true => None,
        false => swept_scores(results).map(|(swept, _)| swept),
    };
    contrast_table_along(results, contrasts, swept)
}

/// [`contrast_table`] with a column per value of `swept`, the setting the results sweep.
fn contrast_table_along(
    results: &[oprl_baselines::CellResult],
    contrasts: &[Contrast],
    swept: Option<Swept>,
) -> anyhow::Result<Option<String>> {
    if contrasts.is_empty() {
        return Ok(None);
    }
    let mut have: Vec<&str> = Vec::new();
    for r in results {
        if !have.contains(&r.spec.method.base_name()) {
            have.push(r.spec.method.base_name());
        }
    }
    for c in contrasts {
        if let Some(m) = [&c.a, &c.b]
            .into_iter()
            .find(|m| !have.contains(&m.as_str()))
        {
            anyhow::bail!(
                "contrast `{}:{}`: no cell of method `{m}` (the cells have: {})",
                c.a,
                c.b,
                have.join(", ")
            );
        }
    }
    let extras = extra_settings(results, swept.map_or(&[][..], Swept::joined));
    // Per cell: its task, seed, settings tag, budget and segment length (none for True Reward).
    type Key<'a> = (
        String,
        u64,
        &'a [(String, String)],
        Option<(usize, Option<usize>)>,
    );
    let keys: Vec<Key<'_>> = results
        .iter()
        .zip(&extras)
        .map(|(r, extra)| {
            let at = r.spec.method.budget().map(|b| (b, segment_length(r)));
            (r.spec.task.name(), r.spec.seed, extra.as_slice(), at)
        })
        .collect();
    let of = |method: &str| -> Vec<usize> {
        (0..results.len())
            .filter(|&i| results[i].spec.method.base_name() == method)
            .collect()
    };
    let column = |at: (usize, Option<usize>)| match swept {
        Some(Swept::Budget) => Some(at.0),
        Some(Swept::SegmentLength) => at.1,
        None => None,
    };
    // (row, [(column, [(task, [differences])])]), first-seen order.
    type Pairs = Vec<(Option<usize>, Vec<(String, Vec<f64>)>)>;
    let mut rows: Vec<(String, Pairs)> = Vec::new();
    for c in contrasts {
        let partners = of(&c.b);
        let mut paired = false;
        for i in of(&c.a) {
            let (task, seed, tag, at_a) = &keys[i];
            let partner = partners.iter().copied().find(|&j| {
                let (t, s, g, at_b) = &keys[j];
                t == task
                    && s == seed
                    && g == tag
                    && (at_a.is_none() || at_b.is_none() || at_a == at_b)
            });
            let Some(j) = partner else {
                continue;
            };
            let Some(at) = at_a.or(keys[j].3) else {
                continue; // two methods without queries: nothing to sweep or pair along
            };
            let row = match tag.is_empty() {
                true => format!("{} − {}", c.a, c.b),
                false => format!("{} − {} {}", c.a, c.b, settings_tag(tag)),
            };
            let tasks = slot(slot(&mut rows, row), column(at));
            slot(tasks, task.clone()).push(results[i].score - results[j].score);
            paired = true;
        }
        if !paired {
            // No cell of A has one of B at its task, seed and settings: a row of dashes.
            slot(&mut rows, format!("{} − {}", c.a, c.b));
        }
    }
    let mut columns: Vec<Option<usize>> = rows
        .iter()
        .flat_map(|(_, by)| by.iter().map(|(v, _)| *v))
        .collect();
    columns.sort_unstable();
    columns.dedup();
    if columns.is_empty() {
        columns.push(None);
    }
    let mut out = String::from(
        "Paired differences A − B, on the cells both methods have (same task, seed and \
         settings): mean [95% stratified-bootstrap CI] over the pairs, then the pairs A won / \
         tied / lost\n\n| contrast |",
    );
    for v in &columns {
        match (swept, v) {
            (Some(swept), Some(v)) => {
                let _ = write!(out, " {} |", swept.column(*v));
            }
            _ => out.push_str(" A − B |"),
        }
    }
    let _ = write!(out, "\n|---|{}\n", "---|".repeat(columns.len()));
    for (row, by) in &rows {
        let _ = write!(out, "| {row} |");
        for v in &columns {
            let Some((_, tasks)) = by.iter().find(|(c, _)| c == v) else {
                out.push_str(" – |");
                continue;
            };
            let groups: Vec<Vec<f64>> = tasks.iter().map(|(_, d)| d.clone()).collect();
            let all: Vec<f64> = groups.iter().flatten().copied().collect();
            let won = all.iter().filter(|d| **d > 0.0).count();
            let tied = all.iter().filter(|d| **d == 0.0).count();
            let lost = all.len() - won - tied;
            let mean = with_interval(&groups, |d| mean_std_se(d).0);
            let _ = write!(out, " {mean} ({won} / {tied} / {lost}) |");
        }
        out.push('\n');
    }
    Ok(Some(out))
}

/// Cells grouped by task, then method, in first-seen order.
type CellsByTask<'a> = Vec<(String, Vec<(String, Vec<&'a oprl_baselines::CellResult>)>)>;

/// The plot of a results directory as SVG: score against the swept setting (Fig. 4: the
/// number of queries; Fig. 8/9: the segment length), one panel per task, mean ± standard
/// error over seeds, when the results sweep one ([`swept_table`]); else Fig. 3-style learning
/// curves (score along IQL training, one panel per task, mean ± standard error over seeds).
/// `None` when neither has two points to draw.
pub fn results_svg(results: &[oprl_baselines::CellResult]) -> Option<String> {
    if let Some((swept, by)) = swept_scores(results) {
        let charts: Vec<Chart> = by
            .iter()
            .map(|(task, rows)| Chart {
                title: task.clone(),
                x_label: swept.words().axis.into(),
                y_label: "score (success rate × 100)".into(),
                series: rows
                    .iter()
                    .map(|(row, b)| {
                        let stats: Vec<(f64, f64, f64)> =
                            b.iter().map(|(_, v)| mean_std_se(v)).collect();
                        Series {
                            label: row.clone(),
                            points: b
                                .iter()
                                .zip(&stats)
                                .map(|((q, _), s)| (*q as f64, s.0))
                                .collect(),
                            band: Some(stats.iter().map(|s| s.2).collect()),
                        }
                    })
                    .collect(),
            })
            .collect();
        return Some(render_svg(swept.words().title, &charts, 2));
    }
    // Learning curves: cells of one method and task share the evaluation schedule.
    let mut tasks: CellsByTask<'_> = Vec::new();
    for (r, extra) in results.iter().zip(extra_settings(results, &[])) {
        if r.curve.len() > 1 {
            let row = row_name(&r.spec.method, &extra);
            slot(slot(&mut tasks, r.spec.task.name()), row).push(r);
        }
    }
    if tasks.is_empty() {
        return None;
    }
    let charts: Vec<Chart> = tasks
        .iter()
        .map(|(task, methods)| Chart {
            title: task.clone(),
            x_label: "IQL steps".into(),
            y_label: "score (success rate × 100)".into(),
            series: methods
                .iter()
                .map(|(method, cells)| {
                    let len = cells.iter().map(|c| c.curve.len()).min().unwrap_or(0);
                    let stats: Vec<(u64, (f64, f64, f64))> = (0..len)
                        .map(|i| {
                            let v: Vec<f64> = cells.iter().map(|c| c.curve[i].score).collect();
                            (cells[0].curve[i].step, mean_std_se(&v))
                        })
                        .collect();
                    Series {
                        label: method.clone(),
                        points: stats.iter().map(|(s, m)| (*s as f64, m.0)).collect(),
                        band: Some(stats.iter().map(|(_, m)| m.2).collect()),
                    }
                })
                .collect(),
        })
        .collect();
    Some(render_svg("Score along IQL training", &charts, 2))
}

#[cfg(test)]
mod tests {
    use oprl_baselines::{CellResult, CellSpec, CurvePoint, MethodConfig, Scale, Task, Timings};

    use super::*;

    fn cell(
        method: &str,
        budget: Option<usize>,
        seed: u64,
        score: f64,
        curve: &[f64],
    ) -> CellResult {
        let base = MethodConfig::resolve(method).unwrap();
        let method = match budget {
            Some(b) => base.with_budget(b).unwrap(),
            None => base,
        };
        CellResult {
            spec: CellSpec {
                method,
                task: Task::parse("maze-umaze").unwrap(),
                seed,
                scale: Scale::Cpu,
                overrides: Default::default(),
            },
            score,
            mean_return: 0.0,
            data_success_rate: 0.5,
            reward: None,
            selection: None,
            curve: curve
                .iter()
                .enumerate()
                .map(|(i, &s)| CurvePoint {
                    step: 100 * (i as u64 + 1),
                    score: s,
                })
                .collect(),
            timings: Timings::default(),
            settings: None,
            kernels: None,
            provenance: None,
        }
    }

    #[test]
    fn rows_of_fewer_seeds_are_marked() {
        let results = vec![
            cell("pt", None, 0, 10.0, &[]),
            cell("pt", None, 1, 30.0, &[]),
            cell("opride", None, 0, 50.0, &[]),
        ];
        let t = score_table(&results, "cpu");
        assert!(t.contains("over 1–2 seeds"), "{t}");
        assert!(
            t.contains("50.0 ± 0.0 [n = 1]") && t.contains("20.0 ± 14.1 |"),
            "{t}"
        );
        let full = score_table(&results[..2], "cpu");
        assert!(
            full.contains("over 2 seeds") && !full.contains("[n ="),
            "{full}"
        );
        let one = score_table(&results[2..], "cpu");
        assert!(one.contains("over 1 seed,"), "{one}");
    }

    #[test]
    fn the_per_seed_table_lists_every_score_in_seed_order() {
        let results = vec![
            cell("pt", None, 1, 28.000000000000004, &[]),
            cell("pt", None, 0, 8.0, &[]),
            cell("pt", None, 2, 12.5, &[]),
            cell("opride", None, 0, 50.0, &[]),
        ];
        let t = seeds_table(&results).unwrap();
        assert!(t.contains("(seeds 0–2, in that order"), "{t}");
        assert!(t.contains("| pt | 8 28 12.5 |"), "{t}");
        assert!(t.contains("| opride | 50 – – |"), "{t}");
        // Seeds that do not start at 0 are named.
        let later = vec![cell("pt", None, 3, 1.0, &[]), cell("pt", None, 5, 2.0, &[])];
        assert!(seeds_table(&later).unwrap().contains("(seeds 3, 5, in"));
        // One seed per entry: the score table already holds every number.
        assert!(seeds_table(&results[..1]).is_none());
        assert!(markdown_report(&results, &[])
            .unwrap()
            .contains("Score per seed"));
    }

    #[test]
    fn the_reward_and_score_line_ranks_cells_by_reward_quality() {
        let with = |seed: u64, score: f64, acc: f64| {
            let mut c = cell("pt", None, seed, score, &[]);
            c.reward = Some(oprl_baselines::RewardDiagnostics {
                labels: 10,
                label_accuracy: 1.0,
                pair_accuracy: acc,
                reward_correlation: acc / 2.0,
                round_losses: Vec::new(),
                label_loss: None,
                recorded: None,
            });
            c
        };
        let mut results: Vec<CellResult> = (0..4)
            .map(|s| with(s, 10.0 * s as f64, 0.5 + 0.1 * s as f64))
            .collect();
        assert!(
            reward_and_score_line(&results).is_none(),
            "fewer than 5 cells"
        );
        results.push(with(4, 100.0, 0.95));
        // A True Reward cell has no learned reward and is not counted.
        results.push(cell("true-reward", None, 0, 0.0, &[]));
        let line = reward_and_score_line(&results).unwrap();
        assert!(line.contains("maze-umaze 1.00 / 1.00 (n = 5)"), "{line}");
        // Cells of another task are ranked on their own, and a task of too few is left out.
        let mut other = with(5, 0.0, 0.1);
        other.spec.task = Task::parse("maze-medium").unwrap();
        results.push(other);
        let line = reward_and_score_line(&results).unwrap();
        assert!(
            line.contains("maze-umaze 1.00 / 1.00 (n = 5).") && !line.contains("maze-medium"),
            "{line}"
        );
    }

    #[test]
    fn an_iqm_over_tasks_of_one_seed_has_no_interval() {
        // Two seeds on one task, one on the other: the bootstrap cannot see the second's
        // spread, so no interval is printed; with two seeds everywhere it is.
        assert_eq!(
            iqm_with_interval(&[vec![10.0, 30.0], vec![50.0]]),
            "30.0 [no interval: 1 seed on 1 of 2 tasks]"
        );
        assert_eq!(
            iqm_with_interval(&[vec![10.0], vec![], vec![50.0]]),
            "30.0 [no interval: 1 seed]"
        );
        let both = iqm_with_interval(&[vec![10.0, 30.0], vec![50.0, 70.0]]);
        assert!(
            both.starts_with("40.0 [") && !both.contains("no interval"),
            "{both}"
        );
        let table = aggregate_table(&[cell("pt", Some(10), 0, 40.0, &[])]);
        assert!(
            table.contains("| pt | 40.0 [no interval: 1 seed] |"),
            "{table}"
        );
    }

    #[test]
    fn a_budget_sweep_gives_the_fig4_table_and_plot() {
        let results = vec![
            cell("pt", Some(5), 0, 10.0, &[]),
            cell("pt", Some(5), 1, 10.0, &[]),
            cell("pt", Some(10), 0, 20.0, &[]),
            cell("pt", Some(10), 1, 40.0, &[]),
            cell("opride", Some(10), 0, 50.0, &[]),
            cell("true-reward", None, 0, 90.0, &[]),
        ];
        let table = swept_table(&results).unwrap();
        assert!(
            table.contains("| method | 5 queries | 10 queries |"),
            "{table}"
        );
        assert!(
            table.contains("| pt | 10.0 ± 0.0 | 30.0 ± 14.1 |"),
            "{table}"
        );
        assert!(
            table.contains("| opride | – | 50.0 ± 0.0 [n = 1] |"),
            "{table}"
        );
        assert!(
            table.contains("mean ± std over 1–2 seeds (entries of fewer than 2 marked [n = …])"),
            "{table}"
        );
        assert!(!table.contains("true-reward"), "{table}");
        // Over the tasks (one task here): the IQM of each method's cells per budget.
        assert!(
            table.contains("Over the 1 task: IQM [95% CI]")
                && table.contains("| pt | 10.0 [10.0, 10.0] (n = 2) |")
                && table.contains("| opride | – | 50.0 [no interval: 1 seed] (n = 1) |"),
            "{table}"
        );
        let svg = results_svg(&results).unwrap();
        assert!(
            svg.contains("number of queries") && svg.contains(">pt<"),
            "{svg}"
        );
    }

    #[test]
    fn directories_at_several_segment_lengths_give_the_fig8_9_table_and_plot() {
        let at = |method: &str, seed: u64, score: f64, length: Option<usize>, bf16: bool| {
            let mut c = cell(method, Some(10), seed, score, &[]);
            if let Some(l) = length {
                c.spec.overrides.segment_length = Some(l);
                c.spec.overrides.eval_until_success = Some(true);
            }
            if bf16 {
                c.spec.overrides.precision = Some(nn_kernels::Precision::Bf16);
            }
            c
        };
        let results = vec![
            // The cpu scale's own length, 25: Fig. 3's directory.
            at("pt", 0, 10.0, None, false),
            at("pt", 1, 30.0, None, false),
            at("opride", 0, 40.0, None, false),
            // Length 100 with another setting that does not change a success rate.
            at("pt", 0, 60.0, Some(100), false),
            at("opride", 0, 70.0, Some(100), false),
            // A setting that can change the numbers keeps its own row.
            at("opride", 0, 20.0, Some(100), true),
            cell("true-reward", None, 0, 90.0, &[]),
        ];
        assert_eq!(
            named_rows(&results)[3].spec.method.label(),
            "pt [eval_until_success=true, segment_length=100]"
        );
        let table = swept_table(&results).unwrap();
        assert!(
            table.starts_with(
                "Score against the segment length (Fig. 8/9), mean ± std over 1–2 seeds"
            ),
            "{table}"
        );
        assert!(
            table.contains("| method | length 25 | length 100 |")
                && table.contains("| pt | 20.0 ± 14.1 | 60.0 ± 0.0 [n = 1] |")
                && table.contains("| opride | 40.0 ± 0.0 [n = 1] | 70.0 ± 0.0 [n = 1] |")
                && table.contains("| opride [precision=bf16] | – | 20.0 ± 0.0 [n = 1] |"),
            "{table}"
        );
        assert!(!table.contains("true-reward"), "{table}");
        assert!(
            table.contains("IQM [95% CI] of every cell of a method and length (n: cells)")
                && table.contains(
                    "| pt | 20.0 [10.0, 30.0] (n = 2) | 60.0 [no interval: 1 seed] (n = 1) |"
                ),
            "{table}"
        );
        let svg = results_svg(&results).unwrap();
        assert!(svg.contains("segment length (steps)"), "{svg}");
        // One length (a single directory): neither table nor plot against it.
        let one = vec![
            at("pt", 0, 60.0, Some(100), false),
            at("pt", 1, 20.0, Some(100), false),
        ];
        assert!(swept_table(&one).is_none());
        assert!(results_svg(&one).is_none());
    }

    #[test]
    fn a_row_joined_across_lengths_keeps_its_other_settings_and_budget() {
        let mut bf16 = cell("pt", Some(5), 0, 1.0, &[]);
        bf16.spec.overrides.segment_length = Some(100);
        bf16.spec.overrides.eval_until_success = Some(true);
        bf16.spec.overrides.precision = Some(nn_kernels::Precision::Bf16);
        let mut fp32 = cell("pt", Some(5), 0, 1.0, &[]);
        fp32.spec.overrides.segment_length = Some(200);
        let plain = cell("pt", Some(5), 0, 1.0, &[]);
        let results = [bf16, fp32, plain];
        let rows = |joined: &[&str]| -> Vec<String> {
            results
                .iter()
                .zip(extra_settings(&results, joined))
                .map(|(r, extra)| row_name(&r.spec.method, &extra))
                .collect()
        };
        assert_eq!(
            rows(JOINED_ACROSS_LENGTHS),
            ["pt [precision=bf16]-q5", "pt-q5", "pt-q5"]
        );
        assert_eq!(
            rows(&[]),
            [
                "pt [eval_until_success=true, precision=bf16, segment_length=100]-q5",
                "pt [segment_length=200]-q5",
                "pt-q5"
            ]
        );
    }

    #[test]
    fn a_contrast_pairs_cells_by_task_and_seed_and_reports_the_mean_difference() {
        let on = |method: &str, task: &str, seed: u64, score: f64| {
            let budget = (method != "true-reward").then_some(10);
            let mut c = cell(method, budget, seed, score, &[]);
            c.spec.task = Task::parse(task).unwrap();
            c
        };
        let results = vec![
            on("pt", "maze-umaze", 0, 10.0),
            on("pt", "maze-umaze", 1, 30.0),
            on("pt", "maze-medium", 0, 50.0),
            on("pt", "maze-medium", 1, 50.0),
            on("opride", "maze-umaze", 0, 20.0),
            on("opride", "maze-umaze", 1, 30.0),
            on("opride", "maze-medium", 0, 40.0),
            on("opride", "maze-medium", 1, 70.0),
            // No PT cell of seed 2: it pairs with nothing and is left out.
            on("opride", "maze-medium", 2, 0.0),
            on("true-reward", "maze-umaze", 0, 90.0),
        ];
        let contrasts: Vec<Contrast> = ["opride:pt", "pt:true-reward"]
            .iter()
            .map(|c| c.parse().unwrap())
            .collect();
        let table = contrast_table(&results, &contrasts).unwrap().unwrap();
        assert!(table.contains("| contrast | A − B |"), "{table}");
        // +10, 0, −10, +20: mean 5, won 2, tied 1, lost 1.
        let row = table
            .lines()
            .find(|l| l.starts_with("| opride − pt |"))
            .unwrap();
        assert!(
            row.contains(" 5.0 [") && row.ends_with("(2 / 1 / 1) |"),
            "{row}"
        );
        // True Reward has one cell: one pair, no interval.
        assert!(
            table.contains("| pt − true-reward | -80.0 [no interval: 1 seed] (0 / 0 / 1) |"),
            "{table}"
        );
        let err = contrast_table(&results, &["opride:oprl".parse().unwrap()])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("contrast `opride:oprl`: no cell of method `oprl`")
                && err.contains("pt, opride, true-reward"),
            "{err}"
        );
        assert!(contrast_table(&results, &[]).unwrap().is_none());
        // Methods with no (task, seed) in common: a row of dashes, the table still whole.
        let apart = [
            on("pt", "maze-umaze", 5, 1.0),
            on("opride", "maze-medium", 5, 2.0),
        ];
        let table = contrast_table(&apart, &["opride:pt".parse().unwrap()])
            .unwrap()
            .unwrap();
        assert!(
            table.ends_with("| contrast | A − B |\n|---|---|\n| opride − pt | – |\n"),
            "{table}"
        );
        for bad in ["opride", "opride:", ":pt", "a:b:c"] {
            let e = bad.parse::<Contrast>().unwrap_err();
            assert!(e.contains("expected a contrast `A:B`"), "{e}");
        }
    }

    #[test]
    fn a_contrast_along_the_segment_length_has_a_column_per_length() {
        let at = |method: &str, seed: u64, score: f64, length: Option<usize>| {
            let mut c = cell(method, Some(10), seed, score, &[]);
            if let Some(l) = length {
                c.spec.overrides.segment_length = Some(l);
                c.spec.overrides.eval_until_success = Some(true);
            }
            c
        };
        let results = vec![
            at("pt", 0, 10.0, None),
            at("opride", 0, 40.0, None),
            at("pt", 0, 60.0, Some(100)),
            at("opride", 0, 50.0, Some(100)),
            cell("true-reward", None, 0, 90.0, &[]),
        ];
        let contrasts = [
            "opride:pt".parse().unwrap(),
            "opride:true-reward".parse().unwrap(),
        ];
        let table = contrast_table(&results, &contrasts).unwrap().unwrap();
        assert!(
            table.contains("| contrast | length 25 | length 100 |")
                && table.contains(
                    "| opride − pt | 30.0 [no interval: 1 seed] (1 / 0 / 0) | \
                     -10.0 [no interval: 1 seed] (0 / 0 / 1) |"
                )
                && table.contains(
                    "| opride − true-reward | -50.0 [no interval: 1 seed] (0 / 0 / 1) | \
                     -40.0 [no interval: 1 seed] (0 / 0 / 1) |"
                ),
            "{table}"
        );
    }

    #[test]
    fn without_a_budget_sweep_the_plot_is_the_learning_curves() {
        let results = vec![
            cell("pt", None, 0, 30.0, &[0.0, 30.0]),
            cell("pt", None, 1, 50.0, &[10.0, 50.0]),
        ];
        assert!(swept_table(&results).is_none());
        let svg = results_svg(&results).unwrap();
        assert!(svg.contains("IQL steps"), "{svg}");
        // Nothing to draw: single-point curves and one budget.
        let flat = vec![cell("pt", None, 0, 30.0, &[30.0])];
        assert!(results_svg(&flat).is_none());
    }

    #[test]
    fn several_directories_give_a_row_per_setting_of_a_method() {
        let mut bf16 = cell("pt-ob-vd", None, 0, 78.0, &[]);
        bf16.spec.overrides.segment_length = Some(100);
        bf16.spec.overrides.precision = Some(nn_kernels::Precision::Bf16);
        let mut fp32 = cell("pt-ob-vd", None, 0, 100.0, &[]);
        fp32.spec.overrides.segment_length = Some(100);
        let mut only_bf16 = cell("pt", None, 0, 70.0, &[]);
        only_bf16.spec.overrides = bf16.spec.overrides.clone();
        let results = named_rows(&[bf16, fp32, only_bf16]);
        let names: Vec<String> = results.iter().map(|r| r.spec.method.label()).collect();
        assert_eq!(
            names,
            [
                "pt-ob-vd [precision=bf16]",
                "pt-ob-vd",
                "pt [precision=bf16]"
            ]
        );
        let t = score_table(&results, "cpu");
        assert!(
            t.contains("| pt-ob-vd [precision=bf16] | 78.0 ± 0.0 |")
                && t.contains("| pt-ob-vd | 100.0 ± 0.0 |"),
            "{t}"
        );
        // One directory's cells share their settings: nothing is renamed.
        let same = named_rows(&[cell("pt", None, 0, 1.0, &[]), cell("pt", None, 1, 2.0, &[])]);
        assert!(same.iter().all(|r| r.spec.method.label() == "pt"));
    }

    #[test]
    fn the_provenance_line_counts_cells_per_commit_and_cpu() {
        let at = |commit: &str, dirty: bool, cpu: Option<&str>| oprl_baselines::Provenance {
            version: "0.1.0".into(),
            commit: Some(commit.into()),
            dirty,
            cpu: cpu.map(str::to_string),
            cpu_id: None,
            fp32_kernels: None,
        };
        let mut cells: Vec<CellResult> = (0..5).map(|s| cell("pt", None, s, 1.0, &[])).collect();
        assert_eq!(provenance_line(&cells), None, "no cell records it");
        let c1 = "1111111aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa";
        let c2 = "2222222bbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbb";
        cells[0].provenance = Some(at(c1, false, Some("AMD EPYC")));
        cells[1].provenance = Some(at(c2, false, Some("Intel Xeon")));
        cells[2].provenance = Some(at(c2, false, Some("Intel Xeon")));
        cells[3].provenance = Some(at(c2, true, None));
        assert_eq!(
            provenance_line(&cells).as_deref(),
            Some(
                "Computed at 2222222 (2 cells), 1111111 (1 cell), 2222222 + uncommitted changes \
                 (1 cell), not recorded (1 cell); on Intel Xeon (2 cells), AMD EPYC (1 cell), \
                 not recorded (1 cell)."
            )
        );
        // One model name, two kernel families: counted apart once the family is recorded.
        let mut zen4 = at(c1, false, Some("AMD EPYC"));
        zen4.fp32_kernels = Some("avx512f".into());
        cells[4].provenance = Some(zen4.clone());
        assert_eq!(
            provenance_line(&cells).as_deref(),
            Some(
                "Computed at 1111111 (2 cells), 2222222 (2 cells), 2222222 + uncommitted changes \
                 (1 cell); on Intel Xeon (2 cells), AMD EPYC (1 cell), AMD EPYC, avx512f kernels \
                 (1 cell), not recorded (1 cell)."
            )
        );
        // One model name and kernel family, two CPU generations: apart by family and model.
        let mut zen5 = zen4;
        zen5.cpu_id = Some("family 26 model 2".into());
        cells[3].provenance = Some(zen5);
        assert_eq!(
            provenance_line(&cells).as_deref(),
            Some(
                "Computed at 1111111 (3 cells), 2222222 (2 cells); on Intel Xeon (2 cells), \
                 AMD EPYC (1 cell), AMD EPYC (family 26 model 2), avx512f kernels (1 cell), \
                 AMD EPYC, avx512f kernels (1 cell)."
            )
        );
    }
}
