//! `pbrl datagen` and `pbrl sim`: dataset generation and the simulator environment.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Subcommand;

/// `pbrl datagen` subcommands.
#[derive(Debug, Subcommand)]
pub enum DatagenCommand {
    /// A Meta-World MT1 task (e.g. `push-v3`) with the default noise mixture.
    Metaworld {
        /// The task.
        #[arg(long, default_value = "push-v3")]
        task: String,
        /// Episodes (500 steps each).
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file (`.hdf5` or `.npz`); default `data/<task>.hdf5`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The native point maze (`umaze`, `medium`, `large`).
    Maze {
        /// The layout.
        #[arg(long, default_value = "umaze")]
        layout: String,
        /// Episodes.
        #[arg(long, default_value_t = 150)]
        episodes: usize,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file (`.hdf5` or `.npz`); default `data/maze-<layout>.hdf5`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// Whether `out` names an `.npz` archive (else HDF5); any other extension is an error,
/// checked before the data are generated.
fn is_npz(out: &std::path::Path) -> anyhow::Result<bool> {
    match out.extension().and_then(|e| e.to_str()) {
        Some("npz") => Ok(true),
        Some("hdf5" | "h5") => Ok(false),
        other => anyhow::bail!(
            "{}: the output's extension decides its format; expected .hdf5, .h5 or .npz, found {}",
            out.display(),
            other.map_or("none".to_string(), |e| format!(".{e}"))
        ),
    }
}

fn write_dataset(ds: &datasets::OfflineDataset, out: &std::path::Path) -> anyhow::Result<()> {
    let npz = is_npz(out)?;
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    if npz {
        datasets::write_npz(ds, out, true)?;
    } else {
        datasets::write_d4rl_hdf5(ds, out)?;
    }
    Ok(())
}

pub(super) fn datagen(cmd: &DatagenCommand) -> anyhow::Result<()> {
    let started = Instant::now();
    match cmd {
        DatagenCommand::Metaworld { out: Some(o), .. }
        | DatagenCommand::Maze { out: Some(o), .. } => {
            is_npz(o)?;
        }
        _ => {}
    }
    let (ds, success, out) = match cmd {
        DatagenCommand::Metaworld {
            task,
            episodes,
            seed,
            out,
        } => {
            let python = envs::sim::python(&|m| note!("pbrl: {m}"))?;
            let cfg = envs::sim::MetaWorldDatagenConfig {
                task: task.clone(),
                episodes: *episodes,
                seed: *seed,
                ..Default::default()
            };
            let g = envs::sim::generate_metaworld_dataset(&cfg, &python, &|d, n| {
                note!("  episode {d}/{n}, {:.0}s", started.elapsed().as_secs_f64());
            })?;
            let out = out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("data/{task}.hdf5")));
            (g.dataset, g.success_rate, out)
        }
        DatagenCommand::Maze {
            layout,
            episodes,
            seed,
            out,
        } => {
            let cfg = envs::MazeDatagenConfig {
                maze: envs::MazeConfig {
                    layout: layout.parse()?,
                    start: envs::MazeStart::Random,
                    ..Default::default()
                },
                episodes: *episodes,
                seed: *seed,
                ..Default::default()
            };
            let g = envs::generate_maze_dataset(&cfg)?;
            let out = out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("data/maze-{layout}.hdf5")));
            (g.dataset, g.success_rate, out)
        }
    };
    write_dataset(&ds, &out)?;
    say!("recipe: {}", ds.metadata().recipe["config"]);
    say!(
        "{} transitions in {} episodes, success rate {:.1}% (success at any step), content hash {}",
        ds.len(),
        ds.num_episodes(),
        100.0 * success,
        ds.hash()
    );
    say!(
        "wrote {} in {:.1}s",
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `pbrl sim` subcommands.
#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Creates the simulator venv under the cache directory (`$PBRL_CACHE`, default
    /// `~/.cache/pbrl`) with the pinned packages; reuses it when up to date.
    Setup {
        /// The interpreter that creates the venv.
        #[arg(long, default_value = "python3")]
        python: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_output_extension_is_checked() {
        assert!(!is_npz(std::path::Path::new("d/x.hdf5")).unwrap());
        assert!(is_npz(std::path::Path::new("x.npz")).unwrap());
        let err = is_npz(std::path::Path::new("x.txt"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("x.txt") && err.contains(".txt") && err.contains(".npz"),
            "{err}"
        );
        assert!(is_npz(std::path::Path::new("noext"))
            .unwrap_err()
            .to_string()
            .contains("none"));
    }
}
