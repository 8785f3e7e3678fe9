"""Writes a small Minari dataset with Minari's own DataCollector (PointMaze UMaze, random
actions, 3 episodes of 15 steps) under argv[1] and prints what the reader must find: rows,
observation width, sums of the concatenated observations (achieved_goal, observation,
desired_goal: the bridge order) and rewards, and the truncation count."""
import os, sys, json
os.environ["MINARI_DATASETS_PATH"] = sys.argv[1]
import warnings
warnings.simplefilter("ignore")
import numpy as np, gymnasium as gym, gymnasium_robotics, minari
from minari import DataCollector
gym.register_envs(gymnasium_robotics)
env = DataCollector(gym.make("PointMaze_UMaze-v3", max_episode_steps=15), record_infos=False)
for ep in range(3):
    env.reset(seed=ep)
    env.action_space.seed(ep)
    while True:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            break
ds = env.create_dataset(dataset_id="pointmaze/umaze-test-v0", algorithm_name="random")
eps = list(ds.iterate_episodes())
obs = np.concatenate([np.concatenate([e.observations[k][:-1] for k in ("achieved_goal", "observation", "desired_goal")], axis=1) for e in eps])
print(json.dumps({"path": os.path.join(sys.argv[1], "pointmaze/umaze-test-v0/data/main_data.hdf5"), "rows": int(obs.shape[0]), "obs_dim": int(obs.shape[1]), "obs_sum": float(obs.astype(np.float64).sum()), "reward_sum": float(sum(e.rewards.sum() for e in eps)), "truncations": int(sum(e.truncations.sum() for e in eps))}))
