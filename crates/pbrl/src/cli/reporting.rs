//! `pbrl report`: the tables (and plot) of a results directory.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::report;

/// What `pbrl report` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReportFormat {
    /// The score table with the paper's numbers beside ours, the scores per seed, then the
    /// IQM, reward and selection diagnostics and time per method.
    Markdown,
    /// The score table as a booktabs `tabular`.
    Latex,
}

/// Prints the tables of the cells of `dirs` that `select` keeps in `format`, with the paired
/// differences of `contrasts` (Markdown); with `svg`, writes the plot there too.
pub(super) fn report(
    dirs: &[PathBuf],
    select: &report::Selection,
    contrasts: &[report::Contrast],
    format: ReportFormat,
    svg: Option<&Path>,
) -> anyhow::Result<()> {
    let results = report::load_reported_where(dirs, select, &|_| true)?;
    let dir = dirs
        .iter()
        .map(|d| d.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    if format == ReportFormat::Latex {
        anyhow::ensure!(
            contrasts.is_empty(),
            "`--contrast` is a table of the Markdown report, not of `--format latex`"
        );
        say!(
            "{}",
            report::latex_table(&results, &report::scale_label(&results))
        );
    } else {
        let markdown = report::markdown_report(&results, contrasts)
            .with_context(|| format!("reporting {dir}"))?;
        say!("{}", markdown.trim_end());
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

/// Rewrites the report blocks (and plots) of each page from the cells they name (paths
/// relative to the current directory); what is already in step is left untouched.
pub(super) fn update_pages(pages: &[PathBuf]) -> anyhow::Result<()> {
    for page in pages {
        let text =
            std::fs::read_to_string(page).with_context(|| format!("reading {}", page.display()))?;
        let updated = crate::pages::update_page(page, &text, Path::new("."))?;
        let blocks = updated.blocks;
        if blocks == 0 {
            anyhow::bail!(
                "{} has no report block (`<!-- pbrl report --dir DIR -->` … `<!-- end pbrl report -->`)",
                page.display()
            );
        }
        let mut changed = Vec::new();
        for (path, plot) in &updated.plots {
            if std::fs::read_to_string(path).ok().as_deref() != Some(plot.as_str()) {
                report::write_atomic(path, plot)?;
                changed.push(path.display().to_string());
            }
        }
        if updated.text != text {
            report::write_atomic(page, &updated.text)?;
            changed.push(page.display().to_string());
        }
        if changed.is_empty() {
            note!(
                "{}: {blocks} report block(s), already in step with the cells",
                page.display()
            );
        } else {
            note!(
                "{}: {blocks} report block(s); rewritten from the cells: {}",
                page.display(),
                changed.join(", ")
            );
        }
    }
    Ok(())
}
