"""Records a few short random-action episodes in gymnasium-robotics' AntMaze (the u-maze of
D4RL's evaluation map, rows reversed as pbrl hands it over; the dense reward, so that the
scripted teacher's labels are not all ties) and writes them in both layouts Table 2 reads:

  argv[1]/antmaze-umaze-v2.hdf5                 D4RL layout (h5py): observations in D4RL's
                                                frame (x, y less the reset cell's centre, then
                                                the ant's 27 values), bool terminals/timeouts,
                                                no next_observations
  argv[1]/minari/D4RL/antmaze/umaze-v1/         Minari's own DataCollector
  argv[1]/human_label/antmaze-umaze-v2/         labels in the Preference Transformer's files
  argv[1]/unirlhf/antmaze-umaze-v2_human_labels/ the same labels in Uni-RLHF's files

The labels index d4rl.qlearning_dataset's flat order of the D4RL file (each timeout step and
the last step dropped), as both tools do: 12 queries of 20-step segments answered by the
reward, the last one straddling an episode end (which cannot be imported).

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

# Labels over the flat order of d4rl.qlearning_dataset (terminate_on_end=False).
import pickle  # noqa: E402

flat = [i for i in range(len(rew_l) - 1) if not tout_l[i]]
episode = np.cumsum([0] + tout_l[:-1])  # episode of every raw row
LEN, rng = 20, np.random.default_rng(0)


def inside(q):  # the segment at flat start q lies in one episode, consecutive rows
    rows = flat[q:q + LEN]
    return len(rows) == LEN and rows[-1] - rows[0] == LEN - 1 and episode[rows[0]] == episode[rows[-1]]


starts = [q for q in range(len(flat)) if inside(q)]
first, second = [], []
while len(first) < 11:
    a, b = rng.choice(starts, 2, replace=False)
    if (a, b) not in zip(first, second):
        first.append(int(a)), second.append(int(b))
crossing = next(q for q in range(len(flat) - LEN) if not inside(q))
first.append(crossing), second.append(starts[0])
ret = lambda q: float(sum(rew_l[r] for r in flat[q:q + LEN]))  # noqa: E731
labels = [0 if ret(a) > ret(b) else 1 for a, b in zip(first, second)]


def dump(path, value):
    with open(path, "wb") as f:
        pickle.dump(value, f)


pt = os.path.join(out, "human_label", "antmaze-umaze-v2")
os.makedirs(pt)
dump(os.path.join(pt, "indices_num12"), np.asarray(first))
dump(os.path.join(pt, "indices_2_num12"), np.asarray(second))
dump(os.path.join(pt, "label_human"), np.asarray(labels))
uni = os.path.join(out, "unirlhf", "antmaze-umaze-v2_human_labels")
os.makedirs(uni)
suffix = f"domain_antmaze_env_antmaze-umaze-v2_num_12_len_{LEN}_0a1b"
dump(os.path.join(uni, f"human_label_{suffix}"), np.asarray(labels))
dump(os.path.join(uni, f"indices_1_{suffix}"), np.asarray(first))
dump(os.path.join(uni, f"indices_2_{suffix}"), np.asarray(second))
d4rl["labels"] = {"first": first, "second": second, "labels": labels, "flat": flat}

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
