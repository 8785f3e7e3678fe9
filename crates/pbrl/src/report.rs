//! Result files of the chain experiment: JSON (with the config), CSV, Markdown and SVG.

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

fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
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
    let mut paths: Vec<_> = entries
        .flatten()
        .map(|e| e.path().join("result.json"))
        .collect();
    paths.sort();
    for p in paths {
        if let Ok(text) = std::fs::read_to_string(&p) {
            out.push(
                serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?,
            );
        }
    }
    Ok(out)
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

/// The comparison table: one row per method, one column per task, mean ± std over seeds,
/// with the scale in the header and the wall time per cell; where the paper published the
/// same row, its number follows in parentheses.
pub fn score_table(results: &[oprl_baselines::CellResult], scale: &str) -> String {
    let summary = oprl_baselines::summarize(results);
    let (methods, tasks) = rows_and_columns(&summary);
    let mut out = String::new();
    let seeds = summary.iter().map(|s| s.seeds).max().unwrap_or(0);
    let _ = writeln!(
        out,
        "Score (success rate x 100), mean ± std over {seeds} seeds, scale `{scale}` (reduced steps and networks: not the paper's numbers)\n"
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
        let _ = writeln!(
            out,
            "\nIn parentheses: the paper's number for the same method and task ({}).",
            oprl_baselines::paper_source()
        );
    }
    out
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
            .filter(|r| &r.spec.method.name == m)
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
        let (p, lo, hi) = oprl_baselines::iqm_with_ci(&groups, 2000, 0.95, 0);
        let n = runs.len().max(1) as f64;
        let mean = |f: &dyn Fn(&oprl_baselines::CellResult) -> f64| {
            runs.iter().map(|r| f(r)).sum::<f64>() / n
        };
        let reward = |f: &dyn Fn(&oprl_baselines::RewardDiagnostics) -> f64| -> String {
            let v: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.reward.as_ref().map(f))
                .collect();
            if v.is_empty() {
                "–".into()
            } else {
                format!("{:.2}", v.iter().sum::<f64>() / v.len() as f64)
            }
        };
        let _ = writeln!(
            out,
            "| {m} | {p:.1} [{lo:.1}, {hi:.1}] | {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.0} |",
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
