//! `pbrl report`: the tables (and plot) of a results directory.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::report;

/// What `pbrl report` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReportFormat {
    /// The score table with the paper's numbers beside ours, then the IQM, reward and
    /// selection diagnostics and time per method.
    Markdown,
    /// The score table as a booktabs `tabular`.
    Latex,
}

/// Prints the tables of `dirs` in `format`; with `svg`, writes the plot there too.
pub(super) fn report(
    dirs: &[PathBuf],
    format: ReportFormat,
    svg: Option<&Path>,
) -> anyhow::Result<()> {
    let mut results = Vec::new();
    for dir in dirs {
        let found = report::load_results(dir)?;
        anyhow::ensure!(
            !found.is_empty(),
            "no finished cells under {} (expected <dir>/cells/*/result.json or <dir>/*/result.json)",
            dir.display()
        );
        results.extend(found);
    }
    report::split_rows_by_settings(&mut results);
    let dir = dirs
        .iter()
        .map(|d| d.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    let scale = report::scale_label(&results);
    if format == ReportFormat::Latex {
        say!("{}", report::latex_table(&results, &scale));
    } else {
        say!("{}", report::score_table(&results, &scale));
        say!("{}", report::aggregate_table(&results));
        if let Some(t) = report::selection_table(&results) {
            say!("{t}");
        }
        if let Some(t) = report::queries_table(&results) {
            say!("{t}");
        }
        if let Some(line) = report::provenance_line(&results) {
            say!("{line}\n");
        }
    }
    if let Some(path) = svg {
        let plot = report::results_svg(&results).ok_or_else(|| {
            anyhow::anyhow!(
                "nothing to plot under {}: no method at two or more budgets and no \
                         learning curve with two or more points",
                dir
            )
        })?;
        std::fs::write(path, plot).with_context(|| format!("writing {}", path.display()))?;
        note!("plot written to {}", path.display());
    }
    Ok(())
}
