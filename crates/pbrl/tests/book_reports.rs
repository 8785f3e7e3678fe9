//! Every generated report block of the book (`<!-- pbrl report --dir … -->`), and the plot
//! it names, is what `pbrl report` gives on the kept cells today: a results page is
//! regenerated, never edited by hand, and cannot fall behind the cells committed beside it.
#![allow(clippy::unwrap_used)] // test helpers may panic: a panic is a test failure

use std::path::{Path, PathBuf};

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
    let mut blocks = 0;
    let mut stale = Vec::new();
    for page in &found {
        let text = std::fs::read_to_string(page).unwrap();
        let rel = page.strip_prefix(&root).unwrap_or(page);
        let updated =
            pbrl::pages::update_page(rel, &text, &root).unwrap_or_else(|e| panic!("{e:#}"));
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
