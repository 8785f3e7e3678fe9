//! Benchmark tasks: their environments, datasets, horizons and IQL presets.

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::antmaze::{AntMazeEnv, AntMazeFile, ANTMAZE_DATASETS};
use crate::error::{Error, Result};
use crate::scale::ScaleSettings;
use datasets::OfflineDataset;
use envs::sim::{MetaWorldDatagenConfig, SimEnv};
use envs::{BoxSpace, Env, MazeConfig, MazeDatagenConfig, MazeLayout, MazeStart, PointMaze, Step};
use offline_rl::{IqlConfig, RewardNormalization};

/// The 50 Meta-World MT1 tasks (`-v3`: the names current Meta-World gives the paper's `-v2`
/// tasks).
pub const METAWORLD_TASKS: [&str; 50] = [
    "assembly-v3",
    "basketball-v3",
    "bin-picking-v3",
    "box-close-v3",
    "button-press-topdown-v3",
    "button-press-topdown-wall-v3",
    "button-press-v3",
    "button-press-wall-v3",
    "coffee-button-v3",
    "coffee-pull-v3",
    "coffee-push-v3",
    "dial-turn-v3",
    "disassemble-v3",
    "door-close-v3",
    "door-lock-v3",
    "door-open-v3",
    "door-unlock-v3",
    "drawer-close-v3",
    "drawer-open-v3",
    "faucet-close-v3",
    "faucet-open-v3",
    "hammer-v3",
    "hand-insert-v3",
    "handle-press-side-v3",
    "handle-press-v3",
    "handle-pull-side-v3",
    "handle-pull-v3",
    "lever-pull-v3",
    "peg-insert-side-v3",
    "peg-unplug-side-v3",
    "pick-out-of-hole-v3",
    "pick-place-v3",
    "pick-place-wall-v3",
    "plate-slide-back-side-v3",
    "plate-slide-back-v3",
    "plate-slide-side-v3",
    "plate-slide-v3",
    "push-back-v3",
    "push-v3",
    "push-wall-v3",
    "reach-v3",
    "reach-wall-v3",
    "shelf-place-v3",
    "soccer-v3",
    "stick-pull-v3",
    "stick-push-v3",
    "sweep-into-v3",
    "sweep-v3",
    "window-close-v3",
    "window-open-v3",
];

/// Table 1's Meta-World tasks (the first ten rows of Table 3), as `-v3` names.
pub const TABLE_1_TASKS: [&str; 10] = [
    "assembly-v3",
    "basketball-v3",
    "button-press-wall-v3",
    "box-close-v3",
    "coffee-push-v3",
    "disassemble-v3",
    "door-close-v3",
    "handle-pull-side-v3",
    "peg-insert-side-v3",
    "push-v3",
];

/// Table 3's thirty Meta-World tasks, as `-v3` names.
pub const TABLE_3_TASKS: [&str; 30] = [
    "assembly-v3",
    "basketball-v3",
    "bin-picking-v3",
    "button-press-wall-v3",
    "box-close-v3",
    "coffee-push-v3",
    "dial-turn-v3",
    "disassemble-v3",
    "door-close-v3",
    "door-unlock-v3",
    "drawer-open-v3",
    "faucet-close-v3",
    "hammer-v3",
    "hand-insert-v3",
    "handle-press-v3",
    "handle-pull-side-v3",
    "lever-pull-v3",
    "peg-insert-side-v3",
    "pick-place-v3",
    "plate-slide-v3",
    "push-v3",
    "push-back-v3",
    "push-wall-v3",
    "reach-v3",
    "shelf-place-v3",
    "soccer-v3",
    "stick-pull-v3",
    "sweep-into-v3",
    "sweep-v3",
    "window-close-v3",
];

/// A task a method runs on. Serialized as its name (`maze-umaze`, `push-v3`,
/// `antmaze-umaze-v2`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    /// The native point maze (pure Rust, no simulator).
    Maze(MazeLayout),
    /// A Meta-World MT1 task through the simulator bridge (index into [`METAWORLD_TASKS`]).
    MetaWorld(usize),
    /// A D4RL AntMaze dataset the user has, under the settings' `data_dir` (index into
    /// [`ANTMAZE_DATASETS`]), evaluated through the simulator bridge.
    AntMaze(usize),
}

impl Serialize for Task {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.name())
    }
}

impl<'de> Deserialize<'de> for Task {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        /// The name, or the tagged form earlier results were written in.
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Name(String),
            Tagged { kind: String, layout: MazeLayout },
        }
        match Repr::deserialize(d)? {
            Repr::Name(n) => Task::parse(&n).map_err(serde::de::Error::custom),
            Repr::Tagged { kind, layout } if kind == "maze" => Ok(Task::Maze(layout)),
            Repr::Tagged { kind, .. } => Err(serde::de::Error::custom(format!(
                "unknown task kind `{kind}`"
            ))),
        }
    }
}

/// The environment of a task: the native maze or a simulator behind the bridge.
pub enum TaskEnv {
    /// The point maze.
    Maze(PointMaze),
    /// A simulator server.
    Sim(Box<SimEnv>),
    /// An AntMaze environment laid out as its dataset.
    AntMaze(Box<AntMazeEnv>),
}

impl Env for TaskEnv {
    fn name(&self) -> String {
        match self {
            TaskEnv::Maze(e) => e.name(),
            TaskEnv::Sim(e) => e.name(),
            TaskEnv::AntMaze(e) => e.name(),
        }
    }
    fn observation_space(&self) -> BoxSpace {
        match self {
            TaskEnv::Maze(e) => e.observation_space(),
            TaskEnv::Sim(e) => e.observation_space(),
            TaskEnv::AntMaze(e) => e.observation_space(),
        }
    }
    fn action_space(&self) -> BoxSpace {
        match self {
            TaskEnv::Maze(e) => e.action_space(),
            TaskEnv::Sim(e) => e.action_space(),
            TaskEnv::AntMaze(e) => e.action_space(),
        }
    }
    fn max_episode_steps(&self) -> usize {
        match self {
            TaskEnv::Maze(e) => e.max_episode_steps(),
            TaskEnv::Sim(e) => e.max_episode_steps(),
            TaskEnv::AntMaze(e) => e.max_episode_steps(),
        }
    }
    fn reset(&mut self, seed: u64) -> envs::Result<Vec<f32>> {
        match self {
            TaskEnv::Maze(e) => e.reset(seed),
            TaskEnv::Sim(e) => e.reset(seed),
            TaskEnv::AntMaze(e) => e.reset(seed),
        }
    }
    fn step(&mut self, action: &[f32]) -> envs::Result<Step> {
        match self {
            TaskEnv::Maze(e) => e.step(action),
            TaskEnv::Sim(e) => e.step(action),
            TaskEnv::AntMaze(e) => e.step(action),
        }
    }
}

/// The simulator's interpreter, found (or set up) once per process.
fn sim_python() -> envs::Result<PathBuf> {
    static PYTHON: std::sync::OnceLock<std::result::Result<PathBuf, String>> =
        std::sync::OnceLock::new();
    PYTHON
        .get_or_init(|| envs::sim::python(&|m| tracing::info!("{m}")).map_err(|e| e.to_string()))
        .clone()
        .map_err(|message| envs::Error::Simulator {
            message,
            retryable: false,
        })
}

impl Task {
    /// Every task available on this build.
    pub fn all() -> Vec<Task> {
        MazeLayout::ALL
            .iter()
            .map(|&l| Task::Maze(l))
            .chain((0..METAWORLD_TASKS.len()).map(Task::MetaWorld))
            .chain((0..ANTMAZE_DATASETS.len()).map(Task::AntMaze))
            .collect()
    }

    /// Stable name, e.g. `maze-umaze`, `push-v3` or `antmaze-umaze-v2`.
    pub fn name(self) -> String {
        match self {
            Task::Maze(l) => format!("maze-{}", l.name()),
            Task::MetaWorld(i) => METAWORLD_TASKS[i].to_string(),
            Task::AntMaze(i) => ANTMAZE_DATASETS[i].d4rl.to_string(),
        }
    }

    /// The AntMaze file of this task under the settings' data directory (`None` for the
    /// other tasks).
    pub fn antmaze_file(self, settings: &ScaleSettings) -> Result<Option<AntMazeFile>> {
        match self {
            Task::AntMaze(i) => antmaze_file(i, settings).map(Some),
            _ => Ok(None),
        }
    }

    /// The task named `name`; unknown names list the valid ones.
    pub fn parse(name: &str) -> Result<Task> {
        Task::all()
            .into_iter()
            .find(|t| t.name() == name)
            .ok_or_else(|| Error::Config {
                config: "task",
                field: "name",
                problem: format!(
                    "unknown task `{name}`; expected one of {}",
                    Task::all()
                        .iter()
                        .map(|t| t.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })
    }

    /// The evaluation environment. Maze episodes start in a seeded random floor cell, so the
    /// success rate grades a policy over the whole maze (from one fixed start, as maze2d
    /// evaluates, a deterministic policy scores only 0 or 100); Meta-World episodes cycle
    /// the task's seeded goal configurations with the episode seed; AntMaze is evaluated as
    /// [`crate::antmaze`] describes.
    pub fn env(self, settings: &ScaleSettings) -> envs::Result<TaskEnv> {
        Ok(match self {
            Task::Maze(layout) => TaskEnv::Maze(PointMaze::new(MazeConfig {
                layout,
                start: MazeStart::Random,
                ..MazeConfig::default()
            })?),
            Task::MetaWorld(i) => TaskEnv::Sim(Box::new(SimEnv::metaworld(
                METAWORLD_TASKS[i],
                0,
                &sim_python()?,
            )?)),
            Task::AntMaze(i) => {
                let file = antmaze_file(i, settings).map_err(|e| match e {
                    Error::Config {
                        config,
                        field,
                        problem,
                    } => envs::Error::Config {
                        config,
                        field,
                        problem,
                    },
                    other => envs::Error::Simulator {
                        message: other.to_string(),
                        retryable: false,
                    },
                })?;
                TaskEnv::AntMaze(Box::new(file.env(&sim_python()?)?))
            }
        })
    }

    /// The generator's recipe of a Meta-World task's dataset under `settings` (its task,
    /// seed, episodes and noise mixture; `None` for the other tasks): what
    /// [`Task::dataset`] generates, and what replays one of its episodes.
    pub fn metaworld_datagen(self, settings: &ScaleSettings) -> Option<MetaWorldDatagenConfig> {
        match self {
            Task::MetaWorld(i) => Some(MetaWorldDatagenConfig {
                task: METAWORLD_TASKS[i].into(),
                episodes: settings.dataset_episodes,
                noise_levels: settings.metaworld_noise.clone(),
                ..MetaWorldDatagenConfig::default()
            }),
            _ => None,
        }
    }

    /// The dataset and the success rate of its episodes (seed 0: every method and seed of a
    /// sweep shares the data). Meta-World data is generated through the bridge once and
    /// cached under the pbrl cache directory, keyed by its recipe.
    pub fn dataset(self, settings: &ScaleSettings) -> Result<(OfflineDataset, f64)> {
        let episodes = settings.dataset_episodes;
        match self {
            Task::Maze(layout) => {
                let g = envs::generate_maze_dataset(&MazeDatagenConfig {
                    maze: MazeConfig {
                        layout,
                        start: MazeStart::Random,
                        ..MazeConfig::default()
                    },
                    episodes,
                    ..MazeDatagenConfig::default()
                })?;
                Ok((g.dataset, g.success_rate))
            }
            Task::MetaWorld(_) => {
                let cfg = self
                    .metaworld_datagen(settings)
                    .ok_or_else(|| Error::Config {
                        config: "task",
                        field: "name",
                        problem: format!("{} has no Meta-World recipe", self.name()),
                    })?;
                metaworld_dataset(&cfg)
            }
            Task::AntMaze(i) => {
                let ds = antmaze_file(i, settings)?.read()?;
                let rate = crate::antmaze::success_rate(&ds);
                Ok((ds, rate))
            }
        }
    }

    /// The time limit.
    pub fn horizon(self) -> usize {
        match self {
            Task::Maze(l) => l.episode_steps(),
            Task::MetaWorld(_) => 500,
            Task::AntMaze(i) => ANTMAZE_DATASETS[i].horizon(),
        }
    }

    /// The IQL preset, for the dataset's own reward (`true_reward`) or a learned one.
    /// AntMaze follows the PT code: the true reward shifted to `r − 1`; a learned reward
    /// scaled by the episode-return range (less each episode's share of the lowest return)
    /// times the episode limit, then shifted by −1.
    pub fn iql(self, true_reward: bool) -> IqlConfig {
        match self {
            Task::Maze(_) => IqlConfig::maze(),
            Task::MetaWorld(_) => IqlConfig::metaworld(),
            Task::AntMaze(i) => {
                let mut c = IqlConfig::antmaze();
                c.return_range.scale = ANTMAZE_DATASETS[i].horizon() as f32;
                if true_reward {
                    c.reward_normalization = RewardNormalization::Shift;
                }
                c
            }
        }
    }

    /// Whether the task needs the Python simulator (to make its data or to evaluate).
    pub fn needs_simulator(self) -> bool {
        matches!(self, Task::MetaWorld(_) | Task::AntMaze(_))
    }
}

/// The file of AntMaze dataset `i` under the settings' data directory.
fn antmaze_file(i: usize, settings: &ScaleSettings) -> Result<AntMazeFile> {
    let dataset = ANTMAZE_DATASETS[i];
    let dir = settings.data_dir.as_deref().ok_or_else(|| Error::Config {
        config: "task",
        field: "data_dir",
        problem: format!(
            "{} is read from a file you have: name its directory with --data-dir",
            dataset.d4rl
        ),
    })?;
    dataset.locate(dir)
}

/// A cached Meta-World dataset (`<cache>/datasets/<task>-<recipe hash>.hdf5`, success rate
/// beside it), generated on first use.
fn metaworld_dataset(cfg: &MetaWorldDatagenConfig) -> Result<(OfflineDataset, f64)> {
    let recipe = serde_json::to_string(cfg).map_err(|e| Error::Config {
        config: "task",
        field: "datagen",
        problem: e.to_string(),
    })?;
    let key = datasets::fnv1a64(recipe.as_bytes());
    let dir = envs::sim::cache_dir().join("datasets");
    let path = dir.join(format!("{}-{key:016x}.hdf5", cfg.task));
    let meta = path.with_extension("json");
    // One generator per recipe, also across processes (the array tasks of a cluster sweep on
    // a shared cache): the others wait here, then read what it wrote.
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
        path: dir.clone(),
        source,
    })?;
    let lock_path = path.with_extension("lock");
    let lock = crate::cells::open_lock(&lock_path)?;
    lock.lock().map_err(|source| Error::Io {
        path: lock_path.clone(),
        source,
    })?;
    if let (Ok(ds), Ok(text)) = (
        datasets::read_d4rl_hdf5(&path),
        std::fs::read_to_string(&meta),
    ) {
        if let Some(rate) = serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v["success_rate"].as_f64())
        {
            return Ok((ds, rate));
        }
    }
    tracing::info!(task = %cfg.task, episodes = cfg.episodes, "generating the Meta-World dataset");
    let g = envs::sim::generate_metaworld_dataset(cfg, &sim_python()?, &|_, _| {})?;
    datasets::write_d4rl_hdf5(&g.dataset, &path)?;
    datasets::write_atomic(
        &meta,
        serde_json::json!({ "success_rate": g.success_rate, "recipe": cfg })
            .to_string()
            .as_bytes(),
    )
    .map_err(|source| Error::Io {
        path: meta.clone(),
        source,
    })?;
    drop(lock);
    Ok((g.dataset, g.success_rate))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tables_name_real_tasks_with_published_numbers() {
        for t in TABLE_3_TASKS {
            Task::parse(t).expect("a Meta-World task");
            assert!(crate::paper_score(t, "opride").is_some(), "{t}");
        }
        assert!(TABLE_1_TASKS.iter().all(|t| TABLE_3_TASKS.contains(t)));
    }
}
