//! The Python side of the bridge: the cache directory, the pinned venv, finding the
//! interpreter.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::error::Result;

use super::*;

/// The cache directory: `$PBRL_CACHE`, else `$XDG_CACHE_HOME/pbrl`, else `~/.cache/pbrl`.
pub fn cache_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("PBRL_CACHE") {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(p).join("pbrl");
    }
    std::env::var_os("HOME")
        .map(|h| PathBuf::from(h).join(".cache/pbrl"))
        .unwrap_or_else(|| PathBuf::from(".pbrl-cache"))
}

/// The venv's interpreter under `cache`.
pub fn venv_python(cache: &Path) -> PathBuf {
    cache.join("sim-venv/bin/python")
}

/// Creates (or completes) the simulator venv under `cache` with the pinned requirements,
/// reporting progress through `progress`; returns its interpreter. A venv whose
/// requirements file matches is reused.
pub fn setup(cache: &Path, base_python: &str, progress: &dyn Fn(&str)) -> Result<PathBuf> {
    let venv = cache.join("sim-venv");
    let marker = venv.join("pbrl-requirements.txt");
    let python = venv_python(cache);
    if python.exists() && std::fs::read_to_string(&marker).ok().as_deref() == Some(REQUIREMENTS) {
        return Ok(python);
    }
    std::fs::create_dir_all(cache)
        .map_err(|e| sim_err(format!("creating {}: {e}", cache.display()), false))?;
    let run = |cmd: &mut Command, what: &str| -> Result<()> {
        progress(what);
        let out = cmd.output().map_err(|e| {
            sim_err(
                format!("{what}: cannot run {:?}: {e}", cmd.get_program()),
                false,
            )
        })?;
        if !out.status.success() {
            let tail: String = String::from_utf8_lossy(&out.stderr)
                .lines()
                .rev()
                .take(8)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect::<Vec<_>>()
                .join("\n");
            return Err(sim_err(
                format!("{what} failed ({}):\n{tail}", out.status),
                false,
            ));
        }
        Ok(())
    };
    if !python.exists() {
        run(
            Command::new(base_python).arg("-m").arg("venv").arg(&venv),
            &format!("creating the simulator venv at {}", venv.display()),
        )?;
    }
    let req = venv.join("requirements.txt");
    std::fs::write(&req, REQUIREMENTS)
        .map_err(|e| sim_err(format!("writing {}: {e}", req.display()), false))?;
    run(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "-q",
                "-r",
            ])
            .arg(&req),
        "installing the pinned simulator packages (metaworld, mujoco, gymnasium; about a minute)",
    )?;
    std::fs::write(&marker, REQUIREMENTS)
        .map_err(|e| sim_err(format!("writing {}: {e}", marker.display()), false))?;
    Ok(python)
}

/// The interpreter to use: `PBRL_SIM_PYTHON` if set, else the managed venv (set up on first
/// use, with progress messages).
pub fn python(progress: &dyn Fn(&str)) -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("PBRL_SIM_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    setup(&cache_dir(), "python3", progress)
}
