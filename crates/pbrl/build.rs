//! The git commit the `pbrl` binary is built from, and whether the workspace's sources
//! differed from it, for the provenance of result files (`PBRL_BUILD_COMMIT`,
//! `PBRL_BUILD_DIRTY`); nothing when built outside a git checkout. It reruns when any
//! source changes, which rebuilds only this crate (it depends on all the others).

use std::path::Path;
use std::process::Command;

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(args)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let root = Path::new(&manifest).join("../..");
    // The sources whose state the record describes: a change to any of them reruns this.
    for p in ["crates", "Cargo.toml", "Cargo.lock"] {
        println!("cargo:rerun-if-changed={}", root.join(p).display());
    }
    let Some(git_dir) = git(&root, &["rev-parse", "--absolute-git-dir"]) else {
        return;
    };
    for p in ["HEAD", "index", "packed-refs", "refs/heads"] {
        println!("cargo:rerun-if-changed={}/{p}", git_dir);
    }
    let Some(commit) = git(&root, &["rev-parse", "HEAD"]) else {
        return;
    };
    let dirty = git(
        &root,
        &[
            "status",
            "--porcelain",
            "--untracked-files=normal",
            "--",
            "crates",
            "Cargo.toml",
            "Cargo.lock",
        ],
    )
    .is_none_or(|s| !s.is_empty());
    println!("cargo:rustc-env=PBRL_BUILD_COMMIT={commit}");
    println!("cargo:rustc-env=PBRL_BUILD_DIRTY={}", u8::from(dirty));
}
