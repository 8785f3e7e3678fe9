//! Every generated report block of the book (`<!-- pbrl report --dir … -->`), and the plot
//! it names, is what `pbrl report` gives on the kept cells today: a results page is
//! regenerated, never edited by hand, and cannot fall behind the cells committed beside it.
//! Cells git does not track yet (a sweep running beside the tests writes them) are left out,
//! so a local test run during a sweep checks the pages against what is committed.
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// The `result.json` files under `book/data` that git does not track (none outside a git
/// checkout), canonical.
fn untracked_results(root: &Path) -> HashSet<PathBuf> {
    let out = std::process::Command::new("git")
        .arg("-C")
        .arg(root)
        .args([
            "ls-files",
            "--others",
            "--exclude-standard",
            "-z",
            "--",
            "book/data",
        ])
        .output();
    let Ok(out) = out.map(|o| {
        if o.status.success() {
            o.stdout
        } else {
            Vec::new()
        }
    }) else {
        return HashSet::new();
    };
    out.split(|&b| b == 0)
        .filter_map(|p| std::str::from_utf8(p).ok())
        .filter(|p| p.ends_with("/result.json"))
        .filter_map(|p| root.join(p).canonicalize().ok())
        .collect()
}

fn pages(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            pages(&p, out);
        } else if p.extension().is_some_and(|x| x == "md") {
            out.push(p);
        }
    }
}

#[test]
fn every_report_block_of_the_book_is_in_step_with_its_cells() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut found = Vec::new();
    pages(&root.join("book/src"), &mut found);
    found.sort();
    let untracked = untracked_results(&root);
    let committed = |p: &Path| p.canonicalize().map_or(true, |p| !untracked.contains(&p));
    let mut blocks = 0;
    let mut stale = Vec::new();
    for page in &found {
        let text = std::fs::read_to_string(page).unwrap();
        let rel = page.strip_prefix(&root).unwrap_or(page);
        let updated = pbrl::pages::update_page_where(rel, &text, &root, &committed)
            .unwrap_or_else(|e| panic!("{e:#}"));
        blocks += updated.blocks;
        let plots_in_step = updated
            .plots
            .iter()
            .all(|(path, plot)| std::fs::read_to_string(path).ok().as_deref() == Some(plot));
        if updated.text != text || !plots_in_step {
            stale.push(rel.display().to_string());
        }
    }
    assert!(blocks > 0, "the results pages have report blocks");
    assert!(
        stale.is_empty(),
        "report blocks (or their plots) differ from `pbrl report` on the kept cells; \
         regenerate them from the workspace root with `pbrl report --update {}`",
        stale.join(" --update ")
    );
}
