//! Book pages whose tables are `pbrl report`'s output, kept in step with the kept cells.
//!
//! A page marks each generated block with the report's arguments and an end line:
//!
//! ```markdown
//! <!-- pbrl report --dir book/data/metaworld-fig3 -->
//!
//! Score (success rate x 100), …
//!
//! <!-- end pbrl report -->
//! ```
//!
//! A marker may also name `--svg FILE`: the block's plot (`pbrl report --svg`), which the
//! page shows with an image link of its own outside the block, and `--methods A,B` /
//! `--tasks X,Y` / `--only-seeds 0,1`: only those cells of its directories (a figure sharing
//! another's cells), and `--contrast A:B,C:D`: the paired differences of those methods.
//!
//! `pbrl report --update PAGE` rewrites every block (and plot) from the cells it names
//! (paths relative to the current directory, the workspace root for the book), and the
//! book's test fails when a page's block or plot differs from what the cells give: a page
//! cannot fall behind, or run ahead of, the data it shows.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::report;

/// The start marker's opening; the report's arguments follow it.
const START: &str = "<!-- pbrl report";
/// The end marker.
const END: &str = "<!-- end pbrl report -->";

/// One generated block of a page: its directories and the line span of its content.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportBlock {
    /// The `--dir` arguments, as written.
    pub dirs: Vec<PathBuf>,
    /// The `--svg` argument: where the block's plot is kept.
    pub svg: Option<PathBuf>,
    /// The `--methods` and `--tasks` arguments: which of the directories' cells it reports.
    pub select: report::Selection,
    /// The `--contrast` argument: the paired differences the block reports.
    pub contrasts: Vec<report::Contrast>,
    /// Line index (0-based) of the start marker.
    pub start: usize,
    /// Line index of the end marker.
    pub end: usize,
}

/// The generated blocks of `text` (the page at `page`, named in errors).
pub fn report_blocks(page: &Path, text: &str) -> anyhow::Result<Vec<ReportBlock>> {
    let lines: Vec<&str> = text.lines().collect();
    let mut blocks = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let line = lines[i].trim();
        if line == END {
            anyhow::bail!(
                "{}:{}: `{END}` without a `{START} --dir …-->` before it",
                page.display(),
                i + 1
            );
        }
        let Some(rest) = line.strip_prefix(START) else {
            i += 1;
            continue;
        };
        let args = rest.strip_suffix("-->").with_context(|| {
            format!(
                "{}:{}: a report marker must be one line ending in `-->`",
                page.display(),
                i + 1
            )
        })?;
        let words: Vec<&str> = args.split_whitespace().collect();
        let mut dirs = Vec::new();
        let mut svg = None;
        let mut select = report::Selection::all();
        let mut contrasts = Vec::new();
        let names = |list: &str| list.split(',').map(str::to_string).collect::<Vec<_>>();
        for pair in words.chunks(2) {
            match pair {
                ["--dir", d] => dirs.push(PathBuf::from(d)),
                ["--svg", f] if svg.is_none() => svg = Some(PathBuf::from(f)),
                ["--methods", m] if select.methods.is_empty() => select.methods = names(m),
                ["--tasks", t] if select.tasks.is_empty() => select.tasks = names(t),
                ["--contrast", c] if contrasts.is_empty() => {
                    contrasts = c
                        .split(',')
                        .map(str::parse::<report::Contrast>)
                        .collect::<Result<_, _>>()
                        .map_err(|e| {
                            anyhow::anyhow!("{}:{}: `--contrast`: {e}", page.display(), i + 1)
                        })?
                }
                ["--only-seeds", n] if select.seeds.is_empty() => {
                    select.seeds = n
                        .split(',')
                        .map(|x| x.parse::<u64>())
                        .collect::<Result<_, _>>()
                        .with_context(|| {
                            format!(
                                "{}:{}: `--only-seeds {n}`: expected seeds as whole numbers, \
                                 comma-separated (`0,1,2`)",
                                page.display(),
                                i + 1
                            )
                        })?
                }
                _ => anyhow::bail!(
                    "{}:{}: a report marker takes `--dir DIR` (repeatable) and at most one \
                     each of `--svg FILE`, `--methods A,B`, `--tasks X,Y`, \
                     `--only-seeds 0,1` and `--contrast A:B,C:D`, found `{}`",
                    page.display(),
                    i + 1,
                    pair.join(" ")
                ),
            }
        }
        anyhow::ensure!(
            !dirs.is_empty(),
            "{}:{}: a report marker names at least one `--dir DIR`",
            page.display(),
            i + 1
        );
        let end = (i + 1..lines.len())
            .find(|&j| lines[j].trim() == END || lines[j].trim().starts_with(START))
            .filter(|&j| lines[j].trim() == END)
            .with_context(|| {
                format!(
                    "{}:{}: the report block has no `{END}` before the next block or the end",
                    page.display(),
                    i + 1
                )
            })?;
        blocks.push(ReportBlock {
            dirs,
            svg,
            select,
            contrasts,
            start: i,
            end,
        });
        i = end + 1;
    }
    Ok(blocks)
}

/// A page as its cells give it.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdatedPage {
    /// The page's text, every block rewritten.
    pub text: String,
    /// How many blocks it has.
    pub blocks: usize,
    /// The plots its blocks name: (path resolved against the root, SVG text).
    pub plots: Vec<(PathBuf, String)>,
}

/// `text` with every generated block rewritten from its directories (paths resolved against
/// `root`), and the blocks' plots. Everything outside the blocks is kept byte for byte.
pub fn update_page(page: &Path, text: &str, root: &Path) -> anyhow::Result<UpdatedPage> {
    update_page_where(page, text, root, &|_| true)
}

/// [`update_page`] from the cells whose `result.json` path `keep` accepts.
pub fn update_page_where(
    page: &Path,
    text: &str,
    root: &Path,
    keep: &dyn Fn(&Path) -> bool,
) -> anyhow::Result<UpdatedPage> {
    let blocks = report_blocks(page, text)?;
    let mut plots = Vec::new();
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let mut out = String::with_capacity(text.len());
    let mut next = 0;
    for b in &blocks {
        out.extend(lines[next..=b.start].iter().copied());
        if !lines[b.start].ends_with('\n') {
            out.push('\n');
        }
        let dirs: Vec<PathBuf> = b.dirs.iter().map(|d| root.join(d)).collect();
        let results = report::load_reported_where(&dirs, &b.select, keep)
            .with_context(|| format!("{}:{}: the report block", page.display(), b.start + 1))?;
        if let Some(svg) = &b.svg {
            let plot = report::results_svg(&results).with_context(|| {
                format!(
                    "{}:{}: nothing to plot for `--svg {}` (no method at two or more budgets \
                     and no learning curve of two or more points)",
                    page.display(),
                    b.start + 1,
                    svg.display()
                )
            })?;
            plots.push((root.join(svg), plot));
        }
        out.push('\n');
        let markdown = report::markdown_report(&results, &b.contrasts)
            .with_context(|| format!("{}:{}: the report block", page.display(), b.start + 1))?;
        out.push_str(&markdown);
        out.push('\n');
        next = b.end;
    }
    out.extend(lines[next..].iter().copied());
    Ok(UpdatedPage {
        text: out,
        blocks: blocks.len(),
        plots,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn page() -> &'static Path {
        Path::new("page.md")
    }

    #[test]
    fn blocks_are_found_with_their_directories_and_plot() {
        let text = "# T\n<!-- pbrl report --dir a --dir b/c --svg p.svg --methods pt,oprl \
                    --tasks push-v3 --only-seeds 0,2 --contrast oprl:pt,pt:true-reward -->\nold\n\
                    <!-- end pbrl report -->\ntail\n";
        let blocks = report_blocks(page(), text).unwrap();
        assert_eq!(
            blocks,
            [ReportBlock {
                dirs: vec!["a".into(), "b/c".into()],
                svg: Some("p.svg".into()),
                select: report::Selection {
                    methods: vec!["pt".into(), "oprl".into()],
                    tasks: vec!["push-v3".into()],
                    seeds: vec![0, 2],
                },
                contrasts: vec![
                    report::Contrast {
                        a: "oprl".into(),
                        b: "pt".into()
                    },
                    report::Contrast {
                        a: "pt".into(),
                        b: "true-reward".into()
                    }
                ],
                start: 1,
                end: 3
            }]
        );
    }

    #[test]
    fn malformed_markers_name_the_page_and_line() {
        let err = |text: &str| report_blocks(page(), text).unwrap_err().to_string();
        let end = "<!-- end pbrl report -->\n";
        assert!(
            err("x\n<!-- pbrl report --dir a -->\n").contains("page.md:2: the report block has no")
        );
        assert!(err(&format!(
            "<!-- pbrl report --dir a -->\n<!-- pbrl report --dir b -->\n{end}"
        ))
        .contains("page.md:1: the report block has no"));
        assert!(err(&format!("<!-- pbrl report --format latex -->\n{end}"))
            .contains("page.md:1: a report marker takes `--dir DIR`"));
        assert!(err(&format!(
            "<!-- pbrl report --dir a --svg x.svg --svg y.svg -->\n{end}"
        ))
        .contains("`--only-seeds 0,1` and `--contrast A:B,C:D`, found `--svg y.svg`"));
        assert!(err(&format!(
            "<!-- pbrl report --dir a --contrast opride:pt,opride -->\n{end}"
        ))
        .contains("page.md:1: `--contrast`: `opride`: expected a contrast `A:B`"));
        assert!(err(&format!(
            "<!-- pbrl report --dir a --only-seeds 0,x -->\n{end}"
        ))
        .contains(
            "page.md:1: `--only-seeds 0,x`: expected seeds as whole numbers, comma-separated"
        ));
        assert!(err(&format!("<!-- pbrl report -->\n{end}")).contains("at least one"));
        assert!(err(&format!("a\nb\n{end}")).contains("page.md:3:"));
        assert!(err("<!-- pbrl report --dir a\n").contains("one line ending in `-->`"));
    }

    #[test]
    fn a_missing_directory_is_an_error_naming_the_block() {
        let text = "<!-- pbrl report --dir nowhere -->\n<!-- end pbrl report -->\n";
        let tmp = tempfile::tempdir().unwrap();
        let e = format!("{:#}", update_page(page(), text, tmp.path()).unwrap_err());
        assert!(
            e.contains("page.md:1: the report block") && e.contains("no finished cells"),
            "{e}"
        );
    }

    #[test]
    fn a_page_without_blocks_is_kept_as_it_is() {
        let text = "# T\n\nno blocks here";
        let out = update_page(page(), text, Path::new(".")).unwrap();
        assert_eq!((out.text.as_str(), out.blocks), (text, 0));
        assert!(out.plots.is_empty());
    }
}
