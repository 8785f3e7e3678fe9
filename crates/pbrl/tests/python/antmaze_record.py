"""Records a few short random-action episodes in gymnasium-robotics' AntMaze (the u-maze of
D4RL's evaluation map, rows reversed as pbrl hands it over; the dense reward, so that the
scripted teacher's labels are not all ties) and writes them in both layouts Table 2 reads:

  argv[1]/antmaze-umaze-v2.hdf5                 D4RL layout (h5py): observations in D4RL's
                                                frame (x, y less the reset cell's centre, then
                                                the ant's 27 values), bool terminals/timeouts,
                                                no next_observations
  argv[1]/minari/D4RL/antmaze/umaze-v1/         Minari's own DataCollector

argv[2]: the maze map as JSON (pbrl's), argv[3]: D4RL's origin in the environment's frame.
Prints JSON: rows and reward sums of each layout."""
import json, os, sys, warnings

warnings.simplefilter("ignore")
out, maze_map, origin = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
os.environ["MINARI_DATASETS_PATH"] = os.path.join(out, "minari")
import numpy as np, gymnasium as gym, gymnasium_robotics, h5py, minari  # noqa: E401,E402
from minari import DataCollector  # noqa: E402

gym.register_envs(gymnasium_robotics)
EPISODES, STEPS = 6, 60


def make():
    return gym.make("AntMaze_UMaze-v4", maze_map=maze_map, continuing_task=True,
                    reward_type="dense", max_episode_steps=STEPS)


# D4RL layout.
env = make()
obs_l, act_l, rew_l, term_l, tout_l = [], [], [], [], []
for ep in range(EPISODES):
    o, _ = env.reset(seed=ep)
    env.action_space.seed(ep)
    for t in range(STEPS):
        xy = np.asarray(o["achieved_goal"], np.float64) - np.asarray(origin)
        obs_l.append(np.concatenate([xy, o["observation"]]))
        a = env.action_space.sample()
        o, r, te, tr, _ = env.step(a)
        act_l.append(a)
        rew_l.append(r)
        term_l.append(bool(te))
        tout_l.append(t == STEPS - 1)
        if te or tr:
            break
path = os.path.join(out, "antmaze-umaze-v2.hdf5")
with h5py.File(path, "w") as f:
    f["observations"] = np.asarray(obs_l, np.float32)
    f["actions"] = np.asarray(act_l, np.float32)
    f["rewards"] = np.asarray(rew_l, np.float32)
    f["terminals"] = np.asarray(term_l, bool)
    f["timeouts"] = np.asarray(tout_l, bool)
d4rl = {"rows": len(rew_l), "reward_sum": float(np.sum(rew_l)), "obs_dim": len(obs_l[0])}

# Minari layout, through Minari's own writer.
env = DataCollector(make(), record_infos=False)
for ep in range(EPISODES):
    env.reset(seed=ep)
    env.action_space.seed(ep)
    while True:
        _, _, te, tr, _ = env.step(env.action_space.sample())
        if te or tr:
            break
ds = env.create_dataset(dataset_id="D4RL/antmaze/umaze-v1", algorithm_name="random")
eps = list(ds.iterate_episodes())
mini = {"rows": int(sum(len(e.rewards) for e in eps)),
        "reward_sum": float(sum(e.rewards.sum() for e in eps))}
print(json.dumps({"d4rl": d4rl, "minari": mini}))
