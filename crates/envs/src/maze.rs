//! A continuous point-mass maze in the spirit of D4RL's maze2d / AntMaze, in pure Rust: the
//! D4RL u-maze, medium and large layouts, a point that accelerates under a 2-D force and
//! slides along walls, a goal cell, sparse reward and success within 0.5 of the goal; plus
//! the scripted waypoint controller (BFS over cells + PD control) that generates its
//! datasets. This is the embedded benchmark: every method runs on it without Python.
//!
//! Coordinates follow D4RL: cell `(row, col)` is centred at `(x, y) = (row, col)`, cells are
//! 1 × 1. Observation `[x, y, vx, vy]`, action `[ax, ay] ∈ [−1, 1]²`.

use std::collections::VecDeque;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use datasets::{DatasetBuilder, OfflineDataset, Transition};

use crate::env::{BoxSpace, Env, Step};
use crate::error::{Error, Result};
use crate::policy::Policy;

/// Integration step (seconds).
pub const DT: f32 = 0.1;
/// Acceleration at full action (cells / s²).
pub const ACCEL: f32 = 10.0;
/// Velocity damping per step.
pub const DAMPING: f32 = 0.9;
/// Speed limit per axis (cells / s).
pub const MAX_SPEED: f32 = 2.0;
/// The point's radius: walls are inflated by it.
pub const RADIUS: f32 = 0.2;
/// Success distance to the goal.
pub const GOAL_RADIUS: f32 = 0.5;

/// The D4RL layouts (`#` wall, `O` floor, `G` goal).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MazeLayout {
    /// D4RL `U_MAZE` (5 × 5).
    Umaze,
    /// D4RL `MEDIUM_MAZE` (8 × 8).
    Medium,
    /// D4RL `LARGE_MAZE` (9 × 12).
    Large,
}

impl MazeLayout {
    /// Every layout.
    pub const ALL: [MazeLayout; 3] = [MazeLayout::Umaze, MazeLayout::Medium, MazeLayout::Large];

    /// The layout's rows.
    pub fn rows(self) -> &'static [&'static str] {
        match self {
            MazeLayout::Umaze => &["#####", "#GOO#", "###O#", "#OOO#", "#####"],
            MazeLayout::Medium => &[
                "########", "#OO##OO#", "#OO#OOO#", "##OOO###", "#OO#OOO#", "#O#OO#O#", "#OOO#OG#",
                "########",
            ],
            MazeLayout::Large => &[
                "############",
                "#OOOO#OOOOO#",
                "#O##O#O#O#O#",
                "#OOOOOO#OOO#",
                "#O####O###O#",
                "#OO#O#OOOOO#",
                "##O#O#O#O###",
                "#OO#OOO#OGO#",
                "############",
            ],
        }
    }

    /// Short name, e.g. `umaze`.
    pub fn name(self) -> &'static str {
        match self {
            MazeLayout::Umaze => "umaze",
            MazeLayout::Medium => "medium",
            MazeLayout::Large => "large",
        }
    }

    /// The time limit: about 3× the expert's longest path from the farthest start (27, 43
    /// and 81 steps, measured), so that uniformly random actions rarely reach the goal
    /// (D4RL's maze2d limits of 300/600/800 let a random walk solve the u-maze half the time
    /// with this faster point).
    pub fn episode_steps(self) -> usize {
        match self {
            MazeLayout::Umaze => 100,
            MazeLayout::Medium => 150,
            MazeLayout::Large => 250,
        }
    }
}

impl std::str::FromStr for MazeLayout {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        MazeLayout::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| Error::Config {
                config: "maze",
                field: "layout",
                problem: format!("unknown layout `{s}`; expected one of umaze, medium, large"),
            })
    }
}

/// Where episodes start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MazeStart {
    /// The floor cell farthest from the goal (by BFS), plus reset noise (evaluation).
    #[default]
    Farthest,
    /// A uniformly random floor cell, plus reset noise (data generation).
    Random,
}

/// A point-maze task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MazeConfig {
    /// The layout.
    pub layout: MazeLayout,
    /// Time limit (None: the layout's default, [`MazeLayout::episode_steps`]).
    pub max_episode_steps: Option<usize>,
    /// End the episode at the goal (AntMaze style) instead of letting it run on (maze2d
    /// style, the default). Terminating at the goal leaks the task into the data: with any
    /// negative per-step reward, reaching the only terminal state is optimal whatever the
    /// learned reward says, so preference learning would not matter.
    pub terminate_on_success: bool,
    /// Uniform noise on the start position (± cells).
    pub reset_noise: f32,
    /// Start distribution.
    pub start: MazeStart,
}

impl Default for MazeConfig {
    fn default() -> Self {
        Self {
            layout: MazeLayout::Umaze,
            max_episode_steps: None,
            terminate_on_success: false,
            reset_noise: 0.1,
            start: MazeStart::Farthest,
        }
    }
}

/// The maze geometry: walls, floor cells, goal, and BFS distances.
#[derive(Debug, Clone, PartialEq)]
pub struct MazeMap {
    walls: Vec<Vec<bool>>,
    goal: (usize, usize),
}

impl MazeMap {
    /// The map of a layout.
    pub fn new(layout: MazeLayout) -> Self {
        let mut goal = (0, 0);
        let walls = layout
            .rows()
            .iter()
            .enumerate()
            .map(|(r, row)| {
                row.chars()
                    .enumerate()
                    .map(|(c, ch)| {
                        if ch == 'G' {
                            goal = (r, c);
                        }
                        ch == '#'
                    })
                    .collect()
            })
            .collect();
        Self { walls, goal }
    }

    /// The goal cell.
    pub fn goal(&self) -> (usize, usize) {
        self.goal
    }

    /// Whether cell `(r, c)` is a wall (outside the grid counts as wall).
    pub fn is_wall(&self, r: i64, c: i64) -> bool {
        if r < 0 || c < 0 {
            return true;
        }
        self.walls
            .get(r as usize)
            .and_then(|row| row.get(c as usize))
            .copied()
            .unwrap_or(true)
    }

    /// Every floor cell, row-major.
    pub fn floor_cells(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for (r, row) in self.walls.iter().enumerate() {
            for (c, &w) in row.iter().enumerate() {
                if !w {
                    out.push((r, c));
                }
            }
        }
        out
    }

    /// Whether the point at `(x, y)` overlaps a wall.
    pub fn collides(&self, x: f32, y: f32) -> bool {
        let (r0, c0) = (x.round() as i64, y.round() as i64);
        for r in r0 - 1..=r0 + 1 {
            for c in c0 - 1..=c0 + 1 {
                if self.is_wall(r, c)
                    && (x - r as f32).abs() < 0.5 + RADIUS
                    && (y - c as f32).abs() < 0.5 + RADIUS
                {
                    return true;
                }
            }
        }
        false
    }

    /// BFS distances (in cells) from `target` to every floor cell (`usize::MAX`: unreachable).
    pub fn distances(&self, target: (usize, usize)) -> Vec<Vec<usize>> {
        let mut dist: Vec<Vec<usize>> = self
            .walls
            .iter()
            .map(|r| vec![usize::MAX; r.len()])
            .collect();
        let mut queue = VecDeque::from([target]);
        dist[target.0][target.1] = 0;
        while let Some((r, c)) = queue.pop_front() {
            for (dr, dc) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (nr, nc) = (r as i64 + dr, c as i64 + dc);
                if !self.is_wall(nr, nc) && dist[nr as usize][nc as usize] == usize::MAX {
                    dist[nr as usize][nc as usize] = dist[r][c] + 1;
                    queue.push_back((nr as usize, nc as usize));
                }
            }
        }
        dist
    }

    /// The cell containing `(x, y)`.
    pub fn cell_of(x: f32, y: f32) -> (i64, i64) {
        (x.round() as i64, y.round() as i64)
    }
}

/// The point-mass maze environment.
#[derive(Debug, Clone)]
pub struct PointMaze {
    config: MazeConfig,
    map: MazeMap,
    start_cell: (usize, usize),
    pos: [f32; 2],
    vel: [f32; 2],
    t: usize,
    done: bool,
}

impl PointMaze {
    /// A maze task.
    pub fn new(config: MazeConfig) -> Result<Self> {
        if !(config.reset_noise >= 0.0 && config.reset_noise < 0.5 - RADIUS) {
            return Err(Error::Config {
                config: "maze",
                field: "reset_noise",
                problem: format!(
                    "must lie in [0, {}), found {}",
                    0.5 - RADIUS,
                    config.reset_noise
                ),
            });
        }
        if config.max_episode_steps == Some(0) {
            return Err(Error::Config {
                config: "maze",
                field: "max_episode_steps",
                problem: "must be at least 1, found 0".into(),
            });
        }
        let map = MazeMap::new(config.layout);
        let dist = map.distances(map.goal());
        let start_cell = map
            .floor_cells()
            .into_iter()
            .max_by_key(|&(r, c)| (dist[r][c], std::cmp::Reverse((r, c))))
            .unwrap_or(map.goal());
        Ok(Self {
            config,
            start_cell,
            pos: [start_cell.0 as f32, start_cell.1 as f32],
            vel: [0.0; 2],
            t: 0,
            done: false,
            map,
        })
    }

    /// The geometry.
    pub fn map(&self) -> &MazeMap {
        &self.map
    }

    /// The goal position.
    pub fn goal_position(&self) -> [f32; 2] {
        [self.map.goal.0 as f32, self.map.goal.1 as f32]
    }

    /// The configuration.
    pub fn config(&self) -> &MazeConfig {
        &self.config
    }

    fn observation(&self) -> Vec<f32> {
        vec![self.pos[0], self.pos[1], self.vel[0], self.vel[1]]
    }
}

impl Env for PointMaze {
    fn name(&self) -> String {
        format!("maze-{}", self.config.layout.name())
    }

    fn observation_space(&self) -> BoxSpace {
        let rows = self.config.layout.rows();
        BoxSpace {
            low: vec![0.0, 0.0, -MAX_SPEED, -MAX_SPEED],
            high: vec![
                rows.len() as f32 - 1.0,
                rows[0].len() as f32 - 1.0,
                MAX_SPEED,
                MAX_SPEED,
            ],
        }
    }

    fn action_space(&self) -> BoxSpace {
        BoxSpace::uniform(2, -1.0, 1.0)
    }

    fn max_episode_steps(&self) -> usize {
        self.config
            .max_episode_steps
            .unwrap_or(self.config.layout.episode_steps())
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        let mut rng = StdRng::seed_from_u64(seed);
        let cell = match self.config.start {
            MazeStart::Farthest => self.start_cell,
            MazeStart::Random => {
                let floor = self.map.floor_cells();
                floor[rng.random_range(0..floor.len())]
            }
        };
        let n = self.config.reset_noise;
        let jitter = |rng: &mut StdRng| {
            if n > 0.0 {
                rng.random_range(-n..n)
            } else {
                0.0
            }
        };
        self.pos = [
            cell.0 as f32 + jitter(&mut rng),
            cell.1 as f32 + jitter(&mut rng),
        ];
        self.vel = [0.0; 2];
        self.t = 0;
        self.done = false;
        Ok(self.observation())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        if action.len() != 2 {
            return Err(Error::Shape {
                what: "maze action",
                expected: 2,
                shape: "[2]".into(),
                found: action.len(),
            });
        }
        if self.done {
            return Err(Error::Config {
                config: "maze",
                field: "step",
                problem: "the episode has ended; call reset first".into(),
            });
        }
        for axis in 0..2 {
            let a = if action[axis].is_finite() {
                action[axis].clamp(-1.0, 1.0)
            } else {
                0.0
            };
            self.vel[axis] =
                (self.vel[axis] * DAMPING + a * ACCEL * DT).clamp(-MAX_SPEED, MAX_SPEED);
            let mut next = self.pos;
            next[axis] += self.vel[axis] * DT;
            if self.map.collides(next[0], next[1]) {
                self.vel[axis] = 0.0;
            } else {
                self.pos = next;
            }
        }
        self.t += 1;
        let g = self.goal_position();
        let dist = ((self.pos[0] - g[0]).powi(2) + (self.pos[1] - g[1]).powi(2)).sqrt();
        let success = dist < GOAL_RADIUS;
        let terminated = success && self.config.terminate_on_success;
        let truncated = !terminated && self.t >= self.max_episode_steps();
        self.done = terminated || truncated;
        Ok(Step {
            observation: self.observation(),
            reward: if success { 1.0 } else { 0.0 },
            terminated,
            truncated,
            success,
        })
    }
}

/// The scripted expert: BFS over cells towards a target cell, PD control towards the
/// centre of the next cell on the shortest path (the target position once in its cell).
#[derive(Debug, Clone)]
pub struct WaypointController {
    map: MazeMap,
    target: (usize, usize),
    dist: Vec<Vec<usize>>,
    /// Proportional gain.
    pub kp: f32,
    /// Derivative gain.
    pub kd: f32,
}

impl WaypointController {
    /// A controller driving to `target` in `map`.
    pub fn new(map: MazeMap, target: (usize, usize)) -> Self {
        let dist = map.distances(target);
        Self {
            map,
            target,
            dist,
            kp: 5.0,
            kd: 1.0,
        }
    }

    /// A controller driving to the maze's goal.
    pub fn to_goal(map: MazeMap) -> Self {
        let g = map.goal();
        Self::new(map, g)
    }

    /// The waypoint for a point at `(x, y)`.
    pub fn waypoint(&self, x: f32, y: f32) -> [f32; 2] {
        let (r, c) = MazeMap::cell_of(x, y);
        let here = if self.map.is_wall(r, c) {
            usize::MAX
        } else {
            self.dist[r as usize][c as usize]
        };
        if here == 0 || here == usize::MAX {
            return [self.target.0 as f32, self.target.1 as f32];
        }
        let mut best = (r, c, here);
        for (dr, dc) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
            let (nr, nc) = (r + dr, c + dc);
            if !self.map.is_wall(nr, nc) && self.dist[nr as usize][nc as usize] < best.2 {
                best = (nr, nc, self.dist[nr as usize][nc as usize]);
            }
        }
        [best.0 as f32, best.1 as f32]
    }

    /// The PD action for observation `[x, y, vx, vy]`.
    pub fn action(&self, obs: &[f32]) -> [f32; 2] {
        let w = self.waypoint(obs[0], obs[1]);
        let mut a = [0.0; 2];
        for i in 0..2 {
            a[i] = (self.kp * (w[i] - obs[i]) - self.kd * obs[2 + i]).clamp(-1.0, 1.0);
        }
        a
    }
}

impl Policy for WaypointController {
    fn obs_dim(&self) -> usize {
        4
    }

    fn act_dim(&self) -> usize {
        2
    }

    fn act(&self, observation: &[f32]) -> Result<Vec<f32>> {
        crate::policy::check_observation(self, observation)?;
        Ok(self.action(observation).to_vec())
    }

    fn sample(&self, observation: &[f32], _rng: &mut dyn rand::RngCore) -> Result<Vec<f32>> {
        self.act(observation)
    }
}

/// The recipe of a generated maze dataset (stored in its metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MazeDatagenConfig {
    /// The task.
    pub maze: MazeConfig,
    /// Episodes to generate.
    pub episodes: usize,
    /// Fraction of episodes whose controller drives to the task's goal; the others drive
    /// to a uniformly random floor cell (and reach the goal only by passing it).
    pub goal_fraction: f64,
    /// Standard deviation of the Gaussian action noise.
    pub action_noise: f32,
    /// Probability of a uniformly random action at each step (ε-greedy).
    pub epsilon: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for MazeDatagenConfig {
    fn default() -> Self {
        Self {
            maze: MazeConfig {
                start: MazeStart::Random,
                ..MazeConfig::default()
            },
            episodes: 100,
            goal_fraction: 0.5,
            action_noise: 0.3,
            epsilon: 0.1,
            seed: 0,
        }
    }
}

/// A generated dataset and what it contains.
#[derive(Debug, Clone)]
pub struct GeneratedMaze {
    /// The dataset (true sparse rewards, terminals at the goal, timeouts at the limit).
    pub dataset: OfflineDataset,
    /// Fraction of episodes that reached the goal.
    pub success_rate: f64,
}

/// Generates a mixed-quality dataset by running noisy waypoint controllers.
pub fn generate_maze_dataset(config: &MazeDatagenConfig) -> Result<GeneratedMaze> {
    let fail = |field: &'static str, problem: String| Error::Config {
        config: "maze datagen",
        field,
        problem,
    };
    if config.episodes == 0 {
        return Err(fail("episodes", "must be at least 1, found 0".into()));
    }
    if !(0.0..=1.0).contains(&config.goal_fraction) {
        return Err(fail(
            "goal_fraction",
            format!("must lie in [0, 1], found {}", config.goal_fraction),
        ));
    }
    if !(0.0..=1.0).contains(&config.epsilon) {
        return Err(fail(
            "epsilon",
            format!("must lie in [0, 1], found {}", config.epsilon),
        ));
    }
    if !(config.action_noise >= 0.0 && config.action_noise.is_finite()) {
        return Err(fail(
            "action_noise",
            format!("must be finite and >= 0, found {}", config.action_noise),
        ));
    }
    let mut env = PointMaze::new(config.maze.clone())?;
    let floor = env.map().floor_cells();
    let mut rng = StdRng::seed_from_u64(config.seed);
    let mut b = DatasetBuilder::new(4, 2, true);
    let mut successes = 0usize;
    for _ in 0..config.episodes {
        let target = if rng.random_bool(config.goal_fraction) {
            env.map().goal()
        } else {
            floor[rng.random_range(0..floor.len())]
        };
        let controller = WaypointController::new(env.map().clone(), target);
        let mut obs = env.reset(rng.random())?;
        let mut reached = false;
        loop {
            let mut a = if rng.random_bool(config.epsilon) {
                [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
            } else {
                controller.action(&obs)
            };
            for v in &mut a {
                let n: f32 = rng.sample(StandardNormal);
                *v = (*v + config.action_noise * n).clamp(-1.0, 1.0);
            }
            let step = env.step(&a)?;
            reached |= step.success;
            b.push(Transition {
                observation: &obs,
                action: &a,
                next_observation: &step.observation,
                reward: Some(step.reward),
                terminal: step.terminated,
                timeout: step.truncated,
            })?;
            obs = step.observation;
            if step.terminated || step.truncated {
                break;
            }
        }
        successes += usize::from(reached);
        b.end_episode();
    }
    let success_rate = successes as f64 / config.episodes as f64;
    let recipe = serde_json::json!({
        "generator": "maze",
        "config": config,
        "success_rate": success_rate,
    });
    let dataset = b.finish(format!("maze-{}", config.maze.layout.name()), recipe)?;
    Ok(GeneratedMaze {
        dataset,
        success_rate,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(env: &mut PointMaze, policy: &WaypointController, seed: u64) -> (bool, usize) {
        let mut obs = env.reset(seed).unwrap();
        for t in 0..env.max_episode_steps() {
            let s = env.step(&policy.action(&obs)).unwrap();
            if s.success {
                return (true, t + 1);
            }
            if s.terminated || s.truncated {
                break;
            }
            obs = s.observation;
        }
        (false, env.max_episode_steps())
    }

    #[test]
    fn the_expert_reaches_the_goal_of_every_layout_from_anywhere() {
        for layout in MazeLayout::ALL {
            let mut env = PointMaze::new(MazeConfig {
                layout,
                start: MazeStart::Random,
                ..MazeConfig::default()
            })
            .unwrap();
            let expert = WaypointController::to_goal(env.map().clone());
            for seed in 0..30 {
                let (ok, steps) = run(&mut env, &expert, seed);
                assert!(ok, "{layout:?} seed {seed}: not reached in {steps} steps");
            }
        }
    }

    #[test]
    fn walls_stop_the_point_and_random_actions_rarely_succeed() {
        let mut env = PointMaze::new(MazeConfig::default()).unwrap();
        env.reset(0).unwrap();
        // Push into the wall below the start row for a while: the point never enters a wall.
        for _ in 0..50 {
            let s = env.step(&[1.0, 0.0]).unwrap();
            assert!(!env.map().collides(s.observation[0], s.observation[1]));
        }
        let mut rng = StdRng::seed_from_u64(1);
        let mut wins = 0;
        for seed in 0..20 {
            let mut obs = env.reset(seed).unwrap();
            let _ = &mut obs;
            loop {
                let a = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
                let s = env.step(&a).unwrap();
                if s.terminated || s.truncated {
                    wins += usize::from(s.success);
                    break;
                }
            }
        }
        assert!(wins <= 5, "random actions reached the goal {wins}/20 times");
        assert!(
            env.step(&[0.0, 0.0]).is_err(),
            "stepping a finished episode is an error"
        );
        assert!(env.step(&[0.0]).is_err());
    }

    #[test]
    fn generated_data_is_mixed_seeded_and_well_formed() {
        let cfg = MazeDatagenConfig {
            episodes: 40,
            seed: 5,
            ..MazeDatagenConfig::default()
        };
        let a = generate_maze_dataset(&cfg).unwrap();
        let b = generate_maze_dataset(&cfg).unwrap();
        assert_eq!(a.dataset.hash(), b.dataset.hash());
        assert!(
            a.success_rate > 0.2 && a.success_rate < 0.95,
            "{}",
            a.success_rate
        );
        assert_eq!(a.dataset.num_episodes(), 40);
        let cols = a.dataset.columns();
        // Every episode ends in exactly one terminal or timeout.
        for w in cols.episode_offsets.windows(2) {
            let last = w[1] - 1;
            assert!(cols.terminals[last] ^ cols.timeouts[last]);
            assert!(!cols.terminals[w[0]..last].iter().any(|&t| t));
        }
        let other = generate_maze_dataset(&MazeDatagenConfig { seed: 6, ..cfg }).unwrap();
        assert_ne!(a.dataset.hash(), other.dataset.hash());
        assert!("nope".parse::<MazeLayout>().is_err());
    }
}
