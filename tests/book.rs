//! The book cannot drift from the code: every `{{#include}}` names a file that exists and an
//! anchor it holds, every relative link points at a page or file that exists, and every page
//! is reachable from `SUMMARY.md`. (`mdbook build` in CI renders it; this test fails fast and
//! names the page and line.)

use std::path::{Path, PathBuf};

fn book_src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../book/src")
}

fn pages(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("book/src is readable") {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            pages(&path, out);
        } else if path.extension().is_some_and(|e| e == "md") {
            out.push(path);
        }
    }
}

/// `(line number, target)` of every `](target)` link outside code spans.
fn links(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut in_fence = false;
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
            continue;
        }
        if in_fence {
            continue;
        }
        let mut rest = line;
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            out.push((n + 1, after[..end].to_string()));
            rest = &after[end..];
        }
    }
    out
}

#[test]
fn every_include_and_anchor_resolves() {
    let mut all = Vec::new();
    pages(&book_src(), &mut all);
    let mut problems = Vec::new();
    let mut includes = 0;
    for page in &all {
        let text = std::fs::read_to_string(page).expect("page is readable");
        for (n, line) in text.lines().enumerate() {
            let Some(start) = line.find("{{#include ") else {
                continue;
            };
            let Some(end) = line[start..].find("}}") else {
                problems.push(format!(
                    "{}:{}: unterminated include",
                    page.display(),
                    n + 1
                ));
                continue;
            };
            includes += 1;
            let spec = line[start + "{{#include ".len()..start + end].trim();
            let (file, anchor) = match spec.split_once(':') {
                Some((f, a)) => (f, Some(a)),
                None => (spec, None),
            };
            let target = page.parent().expect("page has a folder").join(file);
            let Ok(body) = std::fs::read_to_string(&target) else {
                problems.push(format!(
                    "{}:{}: included file {} does not exist",
                    page.display(),
                    n + 1,
                    target.display()
                ));
                continue;
            };
            if let Some(a) = anchor {
                // Line-number ranges (`:10:20`) are not used in this book: anchors only.
                let open = body.contains(&format!("ANCHOR: {a}\n"));
                let close = body.contains(&format!("ANCHOR_END: {a}\n"));
                if !(open && close) {
                    problems.push(format!(
                        "{}:{}: anchor `{a}` is not opened and closed in {}",
                        page.display(),
                        n + 1,
                        target.display()
                    ));
                }
            }
        }
    }
    assert!(
        includes >= 10,
        "the book includes its code ({includes} includes found)"
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn every_relative_link_resolves_and_every_page_is_in_the_summary() {
    let src = book_src();
    let mut all = Vec::new();
    pages(&src, &mut all);
    let mut problems = Vec::new();
    for page in &all {
        let text = std::fs::read_to_string(page).expect("page is readable");
        for (n, target) in links(&text) {
            if target.contains("://") || target.starts_with('#') || target.starts_with("mailto:") {
                continue;
            }
            let file = target.split('#').next().unwrap_or_default();
            let path = page.parent().expect("page has a folder").join(file);
            if !path.exists() {
                problems.push(format!(
                    "{}:{n}: link target {target} does not exist",
                    page.display()
                ));
            }
        }
    }
    let summary = std::fs::read_to_string(src.join("SUMMARY.md")).expect("SUMMARY.md");
    let listed: Vec<String> = links(&summary).into_iter().map(|(_, t)| t).collect();
    for page in &all {
        let rel = page
            .strip_prefix(&src)
            .expect("page under book/src")
            .to_string_lossy()
            .replace('\\', "/");
        if rel != "SUMMARY.md" && !listed.contains(&rel) {
            problems.push(format!("{rel} is not listed in SUMMARY.md"));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// The `.rs` files under `dir`, skipping build outputs.
fn rust_sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("a readable source folder") {
        let path = entry.expect("directory entry").path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            if name != "target" && !name.starts_with('.') {
                rust_sources(&path, out);
            }
        } else if name.ends_with(".rs") {
            out.push(path);
        }
    }
}

#[test]
fn every_test_the_reliability_page_names_exists_and_its_table_is_whole() {
    // The page promises behaviour and names the test that holds each promise; a renamed or
    // deleted test would leave a promise nothing holds.
    let page = book_src().join("reliability.md");
    let text = std::fs::read_to_string(&page).expect("reliability.md is readable");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    for dir in ["crates", "tests"] {
        rust_sources(&root.join(dir), &mut files);
    }
    let sources: Vec<String> = files
        .iter()
        .map(|f| std::fs::read_to_string(f).expect("a readable source file"))
        .collect();
    let rows: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .skip_while(|(_, l)| !l.starts_with("| promise |"))
        .take_while(|(_, l)| l.starts_with('|'))
        .collect();
    assert!(
        rows.len() > 10,
        "reliability.md: the promise table is cut short"
    );
    let (last, _) = rows[rows.len() - 1];
    let after = text.lines().skip(last + 1).find(|l| !l.trim().is_empty());
    assert!(
        !after.is_some_and(|l| l.starts_with('|')),
        "reliability.md line {}: a blank line splits the promise table in two",
        last + 2
    );
    let mut named = 0;
    for (n, row) in rows.iter().skip(2) {
        let held_by = row.rsplit('|').nth(1).expect("a two-column row");
        for name in held_by.split('`').skip(1).step_by(2) {
            let is_test_name = name.contains('_')
                && name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
            if !is_test_name {
                continue;
            }
            named += 1;
            let def = format!("fn {name}(");
            assert!(
                sources.iter().any(|s| s.contains(&def)),
                "reliability.md line {}: no test `{name}` in the workspace",
                n + 1
            );
        }
    }
    assert!(
        named > 20,
        "only {named} test names found in the promise table"
    );
}
