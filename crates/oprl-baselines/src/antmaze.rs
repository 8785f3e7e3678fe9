//! The paper's Table 2 tasks: the six D4RL AntMaze datasets, read from files the user has
//! (D4RL's HDF5 files or Minari's `D4RL/antmaze/*` datasets), evaluated in the matching
//! gymnasium-robotics AntMaze environment through the simulator bridge.
//!
//! **Which environment.** A Minari dataset names its own evaluation environment (the
//! `eval_env_spec`, else `env_spec`, of its `metadata.json`): that is used as written, and its
//! observations are the bridge's (`achieved_goal`, `observation`, `desired_goal`, the order
//! Minari's reader here flattens them in). A D4RL file has no such record; it is evaluated in
//! gymnasium-robotics' `AntMaze_*-v4` on D4RL's evaluation map (`U_MAZE_TEST`,
//! `BIG_MAZE_TEST`, `HARDEST_MAZE_TEST`: one reset cell, one goal cell, 4 m cells), episodes
//! ending at the goal, 700 steps for the u-maze and 1 000 for the others as D4RL.
//!
//! **D4RL's frame.** D4RL places row `i`, column `j` of its map at `(4j, 4i)` minus the reset
//! cell's position, so the ant starts at the origin; gymnasium-robotics centres the map and
//! counts rows downwards. The map is handed to gymnasium-robotics with its rows reversed, so
//! both worlds are the same up to a shift of the origin, and an observation of the
//! environment maps to D4RL's 29 values as `[x, y] − origin` (its `achieved_goal`) followed
//! by its 27-value `observation` (the ant's joint positions and all velocities), dropping
//! `desired_goal` (D4RL's policies never see the goal). What still differs from D4RL's own
//! environment: gymnasium-robotics' ant model and its success radius (0.45 m, D4RL 0.5 m) and
//! goal noise; Minari rebuilt the datasets in gymnasium-robotics for this reason, so Minari
//! files give the faithful evaluation.

use std::path::{Path, PathBuf};

use datasets::OfflineDataset;
use envs::sim::{SimEnv, SimTask};
use envs::{BoxSpace, Env, Step};
use serde_json::Value;

use crate::error::{Error, Result};

/// One of Table 2's datasets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AntMazeDataset {
    /// D4RL's name (also the task's name here), e.g. `antmaze-umaze-v2`.
    pub d4rl: &'static str,
    /// The file name D4RL's downloader gives it (in `~/.d4rl/datasets`).
    pub d4rl_download: &'static str,
    /// Minari's dataset id, e.g. `D4RL/antmaze/umaze-v1`.
    pub minari: &'static str,
    /// The maze: 0 u-maze, 1 medium (D4RL's "big"), 2 large (D4RL's "hardest").
    pub maze: usize,
}

/// Table 2's six datasets, in the paper's order.
pub const ANTMAZE_DATASETS: [AntMazeDataset; 6] = [
    AntMazeDataset {
        d4rl: "antmaze-umaze-v2",
        d4rl_download: "Ant_maze_u-maze_noisy_multistart_False_multigoal_False_sparse_fixed.hdf5",
        minari: "D4RL/antmaze/umaze-v1",
        maze: 0,
    },
    AntMazeDataset {
        d4rl: "antmaze-umaze-diverse-v2",
        d4rl_download: "Ant_maze_u-maze_noisy_multistart_True_multigoal_True_sparse_fixed.hdf5",
        minari: "D4RL/antmaze/umaze-diverse-v1",
        maze: 0,
    },
    AntMazeDataset {
        d4rl: "antmaze-medium-play-v2",
        d4rl_download: "Ant_maze_big-maze_noisy_multistart_True_multigoal_False_sparse_fixed.hdf5",
        minari: "D4RL/antmaze/medium-play-v1",
        maze: 1,
    },
    AntMazeDataset {
        d4rl: "antmaze-medium-diverse-v2",
        d4rl_download: "Ant_maze_big-maze_noisy_multistart_True_multigoal_True_sparse_fixed.hdf5",
        minari: "D4RL/antmaze/medium-diverse-v1",
        maze: 1,
    },
    AntMazeDataset {
        d4rl: "antmaze-large-play-v2",
        d4rl_download:
            "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_False_sparse_fixed.hdf5",
        minari: "D4RL/antmaze/large-play-v1",
        maze: 2,
    },
    AntMazeDataset {
        d4rl: "antmaze-large-diverse-v2",
        d4rl_download:
            "Ant_maze_hardest-maze_noisy_multistart_True_multigoal_True_sparse_fixed.hdf5",
        minari: "D4RL/antmaze/large-diverse-v1",
        maze: 2,
    },
];

/// D4RL's evaluation maps (`d4rl/locomotion/maze_env.py`), rows as D4RL indexes them: `#`
/// wall, `.` floor, `r` the reset cell, `g` the goal cell.
const D4RL_MAPS: [&[&str]; 3] = [
    &["#####", "#r..#", "###.#", "#g..#", "#####"],
    &[
        "########", "#r.##..#", "#..#...#", "##...###", "#..#...#", "#.#..#.#", "#...#.g#",
        "########",
    ],
    &[
        "############",
        "#r...#.....#",
        "#.##.#.#.#.#",
        "#......#...#",
        "#.####.###.#",
        "#..#.#.....#",
        "##.#.#.#.###",
        "#..#...#.g.#",
        "############",
    ],
];

/// gymnasium-robotics' AntMaze id of each maze.
const GYM_IDS: [&str; 3] = ["AntMaze_UMaze-v4", "AntMaze_Medium-v4", "AntMaze_Large-v4"];

/// The side of a maze cell in metres (D4RL's and gymnasium-robotics' AntMaze scaling).
const CELL: f32 = 4.0;

/// D4RL's AntMaze observation width: x, y, then the ant's 27 other values.
pub const D4RL_OBS_DIM: usize = 29;

/// How a user's file is laid out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AntMazeLayout {
    /// A D4RL HDF5 file (flat `observations`, `actions`, `rewards`, `terminals`, `timeouts`).
    D4rl,
    /// A Minari dataset directory (`data/main_data.hdf5` and `metadata.json`).
    Minari {
        /// The dataset directory.
        dir: PathBuf,
    },
}

/// A dataset found under the data directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AntMazeFile {
    /// Which dataset.
    pub dataset: AntMazeDataset,
    /// The HDF5 file.
    pub path: PathBuf,
    /// Its layout.
    pub layout: AntMazeLayout,
}

impl AntMazeDataset {
    /// The episode limit of D4RL's environment (700 for the u-maze, 1 000 otherwise).
    pub fn horizon(&self) -> usize {
        if self.maze == 0 {
            700
        } else {
            1000
        }
    }

    /// The places a file of this dataset is looked for under `dir`, in order: D4RL's name
    /// (`antmaze-umaze-v2.hdf5`), D4RL's download name, and Minari's layout
    /// (`D4RL/antmaze/umaze-v1/data/main_data.hdf5`, `dir` being a Minari datasets root).
    pub fn candidates(&self, dir: &Path) -> Vec<PathBuf> {
        vec![
            dir.join(format!("{}.hdf5", self.d4rl)),
            dir.join(self.d4rl_download),
            dir.join(self.minari).join("data").join("main_data.hdf5"),
        ]
    }

    /// This dataset's file under `dir`, if there is one.
    pub fn find(&self, dir: &Path) -> Option<AntMazeFile> {
        let mut found = self.candidates(dir).into_iter().filter(|p| p.is_file());
        let path = found.next()?;
        let layout = if path.ends_with("data/main_data.hdf5") {
            AntMazeLayout::Minari {
                dir: dir.join(self.minari),
            }
        } else {
            AntMazeLayout::D4rl
        };
        Some(AntMazeFile {
            dataset: *self,
            path,
            layout,
        })
    }

    /// This dataset's file under `dir`; a clear error listing where it was looked for.
    pub fn locate(&self, dir: &Path) -> Result<AntMazeFile> {
        self.find(dir).ok_or_else(|| Error::Config {
            config: "task",
            field: "data_dir",
            problem: format!(
                "no file for {} under {}: looked for {}",
                self.d4rl,
                dir.display(),
                self.candidates(dir)
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })
    }

    /// The gymnasium-robotics map of D4RL's evaluation maze, rows reversed (see the module
    /// notes), as `gymnasium.make`'s `maze_map` (`1` wall, `0` floor, `"r"`, `"g"`).
    pub fn gym_maze_map(&self) -> Value {
        Value::Array(
            D4RL_MAPS[self.maze]
                .iter()
                .rev()
                .map(|row| {
                    Value::Array(
                        row.chars()
                            .map(|c| match c {
                                '#' => Value::from(1),
                                'r' => Value::from("r"),
                                'g' => Value::from("g"),
                                _ => Value::from(0),
                            })
                            .collect(),
                    )
                })
                .collect(),
        )
    }

    /// Where D4RL's origin (the reset cell's centre) lies in gymnasium-robotics' frame.
    pub fn d4rl_origin(&self) -> [f32; 2] {
        let map = D4RL_MAPS[self.maze];
        let (rows, cols) = (map.len() as f32, map[0].len() as f32);
        let (i, j) = map
            .iter()
            .enumerate()
            .find_map(|(i, row)| row.find('r').map(|j| (i as f32, j as f32)))
            .unwrap_or((1.0, 1.0));
        [
            (j + 0.5) * CELL - cols * CELL / 2.0,
            (i + 0.5) * CELL - rows * CELL / 2.0,
        ]
    }

    /// The gymnasium-robotics environment D4RL's data is evaluated in.
    pub fn d4rl_env_task(&self) -> SimTask {
        SimTask::Gymnasium {
            id: GYM_IDS[self.maze].into(),
            kwargs: serde_json::json!({
                "maze_map": self.gym_maze_map(),
                "continuing_task": false,
                "max_episode_steps": self.horizon(),
            }),
        }
    }
}

impl AntMazeFile {
    /// Reads the data: D4RL files as `d4rl.qlearning_dataset` would, Minari datasets
    /// episode by episode with dict observations flattened. Checks the observation width
    /// against the layout.
    pub fn read(&self) -> Result<OfflineDataset> {
        let ds = match self.layout {
            AntMazeLayout::D4rl => datasets::read_d4rl_hdf5(&self.path)?,
            AntMazeLayout::Minari { .. } => datasets::read_minari_hdf5(&self.path)?,
        };
        let want = match self.layout {
            AntMazeLayout::D4rl => D4RL_OBS_DIM,
            AntMazeLayout::Minari { .. } => D4RL_OBS_DIM + 2,
        };
        let dim = ds.columns().obs_dim;
        if dim != want {
            return Err(Error::Config {
                config: "task",
                field: "observations",
                problem: format!(
                    "{}: observations have {dim} values per row; an AntMaze dataset in this \
                     layout has {want} ({})",
                    self.path.display(),
                    if want == D4RL_OBS_DIM {
                        "D4RL: x, y and the ant's 27 joint values"
                    } else {
                        "Minari: achieved_goal 2, observation 27, desired_goal 2"
                    }
                ),
            });
        }
        Ok(ds)
    }

    /// The evaluation environment (see the module notes).
    pub fn env(&self, python: &Path) -> envs::Result<AntMazeEnv> {
        match &self.layout {
            AntMazeLayout::D4rl => {
                let sim = SimEnv::new(self.dataset.d4rl_env_task(), 1, python)?;
                Ok(AntMazeEnv {
                    sim,
                    name: self.dataset.d4rl.into(),
                    d4rl_origin: Some(self.dataset.d4rl_origin()),
                })
            }
            AntMazeLayout::Minari { dir } => {
                let task = minari_env_task(dir).map_err(|e| envs::Error::Simulator {
                    message: e.to_string(),
                    retryable: false,
                })?;
                let sim = SimEnv::new(task, 1, python)?;
                Ok(AntMazeEnv {
                    sim,
                    name: self.dataset.d4rl.into(),
                    d4rl_origin: None,
                })
            }
        }
    }
}

/// The evaluation environment a Minari dataset records in its `metadata.json` (in `data/`,
/// where Minari 0.5 writes it, or beside it): `eval_env_spec`, else `env_spec`, a JSON
/// object or a string holding one.
pub fn minari_env_task(dir: &Path) -> Result<SimTask> {
    let path = [
        dir.join("data").join("metadata.json"),
        dir.join("metadata.json"),
    ]
    .into_iter()
    .find(|p| p.is_file())
    .unwrap_or_else(|| dir.join("data").join("metadata.json"));
    let fail = |problem: String| Error::Config {
        config: "task",
        field: "env_spec",
        problem: format!("{}: {problem}", path.display()),
    };
    let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
        path: path.clone(),
        source,
    })?;
    let meta: Value = serde_json::from_str(&text).map_err(|e| fail(format!("not JSON ({e})")))?;
    let spec = ["eval_env_spec", "env_spec"]
        .iter()
        .filter_map(|k| meta.get(*k))
        .find(|v| !v.is_null())
        .ok_or_else(|| fail("neither `eval_env_spec` nor `env_spec` is recorded".into()))?;
    let spec: Value = match spec {
        Value::String(s) => serde_json::from_str(s)
            .map_err(|e| fail(format!("`env_spec` is a string but not JSON ({e})")))?,
        other => other.clone(),
    };
    let id = spec
        .get("id")
        .and_then(Value::as_str)
        .ok_or_else(|| fail("the environment spec has no `id`".into()))?;
    let mut kwargs = match spec.get("kwargs") {
        Some(Value::Object(m)) => m.clone(),
        _ => serde_json::Map::new(),
    };
    if let Some(steps) = spec.get("max_episode_steps").filter(|v| !v.is_null()) {
        kwargs.insert("max_episode_steps".into(), steps.clone());
    }
    Ok(SimTask::Gymnasium {
        id: id.into(),
        kwargs: Value::Object(kwargs),
    })
}

/// An AntMaze environment whose observations are laid out as the dataset's.
pub struct AntMazeEnv {
    sim: SimEnv,
    name: String,
    /// `Some`: map to D4RL's 29 values, shifting x, y by this origin.
    d4rl_origin: Option<[f32; 2]>,
}

impl AntMazeEnv {
    /// The environment's observation in the dataset's layout.
    pub fn map_observation(&self, mut obs: Vec<f32>) -> Vec<f32> {
        if let Some([x0, y0]) = self.d4rl_origin {
            obs.truncate(D4RL_OBS_DIM);
            if obs.len() >= 2 {
                obs[0] -= x0;
                obs[1] -= y0;
            }
        }
        obs
    }
}

impl Env for AntMazeEnv {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn observation_space(&self) -> BoxSpace {
        let space = self.sim.observation_space();
        match self.d4rl_origin {
            Some(_) => BoxSpace {
                low: space.low[..D4RL_OBS_DIM.min(space.dim())].to_vec(),
                high: space.high[..D4RL_OBS_DIM.min(space.dim())].to_vec(),
            },
            None => space,
        }
    }
    fn action_space(&self) -> BoxSpace {
        self.sim.action_space()
    }
    fn max_episode_steps(&self) -> usize {
        self.sim.max_episode_steps()
    }
    fn reset(&mut self, seed: u64) -> envs::Result<Vec<f32>> {
        let obs = self.sim.reset(seed)?;
        Ok(self.map_observation(obs))
    }
    fn step(&mut self, action: &[f32]) -> envs::Result<Step> {
        let mut step = self.sim.step(action)?;
        step.observation = self.map_observation(std::mem::take(&mut step.observation));
        Ok(step)
    }
}

/// The share of the dataset's episodes that reach the goal: a reward of 1 at some step
/// (D4RL's sparse AntMaze reward is 1 inside the goal radius, else 0; gymnasium-robotics'
/// dense reward `exp(−distance)` reaches 1 only at the goal).
pub fn success_rate(dataset: &OfflineDataset) -> f64 {
    let cols = dataset.columns();
    let Some(rewards) = cols.rewards.as_deref() else {
        return 0.0;
    };
    let offsets = &cols.episode_offsets;
    let episodes = offsets.len().saturating_sub(1);
    if episodes == 0 {
        return 0.0;
    }
    let hits = offsets
        .windows(2)
        .filter(|w| rewards[w[0]..w[1]].iter().any(|&r| r >= 1.0))
        .count();
    hits as f64 / episodes as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn d4rl_and_gymnasium_frames_differ_by_the_reset_cells_offset() {
        let umaze = ANTMAZE_DATASETS[0];
        // 5 × 5 cells of 4 m centred on the origin: the reset cell (row 1, column 1) is at
        // (−4, −4) once the rows are reversed, so D4RL's (0, 0) is there.
        assert_eq!(umaze.d4rl_origin(), [-4.0, -4.0]);
        let map = umaze.gym_maze_map();
        // D4RL's goal row (3) is row 1 of the reversed map, its reset row (1) is row 3.
        assert_eq!(map[1][1], Value::from("g"));
        assert_eq!(map[3][1], Value::from("r"));
        // D4RL's goal centre (0, 8): gymnasium-robotics puts row 1 of its map at
        // y = 10 − 1.5 · 4 = 4, column 1 at x = 1.5 · 4 − 10 = −4; minus the origin: (0, 8).
        let goal_gym = [-4.0_f32, 4.0];
        let o = umaze.d4rl_origin();
        assert_eq!([goal_gym[0] - o[0], goal_gym[1] - o[1]], [0.0, 8.0]);
        for d in ANTMAZE_DATASETS {
            let rows = D4RL_MAPS[d.maze];
            assert!(rows.iter().all(|r| r.len() == rows[0].len()), "{}", d.d4rl);
            assert_eq!(rows.concat().matches('r').count(), 1);
            assert_eq!(rows.concat().matches('g').count(), 1);
        }
        // The large maze: 12 × 9 cells, reset at row 1, column 1.
        assert_eq!(ANTMAZE_DATASETS[4].d4rl_origin(), [-18.0, -12.0]);
    }

    #[test]
    fn a_missing_file_names_every_place_looked_at() {
        let dir = std::env::temp_dir().join("pbrl-antmaze-none");
        let e = ANTMAZE_DATASETS[2].locate(&dir).unwrap_err().to_string();
        assert!(e.contains("antmaze-medium-play-v2.hdf5"), "{e}");
        assert!(e.contains("D4RL/antmaze/medium-play-v1"), "{e}");
    }

    #[test]
    fn minari_specs_are_read_as_objects_or_strings() {
        let dir = std::env::temp_dir().join(format!("pbrl-antmaze-spec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let spec = serde_json::json!({
            "id": "AntMaze_UMaze-v4",
            "max_episode_steps": 700,
            "kwargs": {"continuing_task": true}
        });
        let meta = serde_json::json!({"env_spec": spec.to_string(), "eval_env_spec": null});
        std::fs::write(dir.join("metadata.json"), meta.to_string()).unwrap();
        let SimTask::Gymnasium { id, kwargs } = minari_env_task(&dir).unwrap() else {
            panic!("a gymnasium task")
        };
        assert_eq!(id, "AntMaze_UMaze-v4");
        assert_eq!(kwargs["max_episode_steps"], 700);
        assert_eq!(kwargs["continuing_task"], true);
        std::fs::write(dir.join("metadata.json"), "{}").unwrap();
        let e = minari_env_task(&dir).unwrap_err().to_string();
        assert!(e.contains("metadata.json") && e.contains("env_spec"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
