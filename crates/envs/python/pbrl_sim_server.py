"""pbrl's simulator server: hosts Gymnasium environments (Meta-World MT1 tasks, and any
registered Gymnasium / gymnasium-robotics environment such as AntMaze and PointMaze) for the
Rust side over stdin/stdout with a compact binary protocol. Never started by hand: the `envs`
crate's `SimBridge` spawns it with the venv that `pbrl sim setup` creates.

Frames, little-endian: request  = u32 length, u8 op, payload
                       response = u32 length, u8 status (0 ok, 1 error), payload
ops: 1 CREATE  (JSON {"kind": "metaworld" | "gymnasium", "task", "seed", "num_envs",
                      "kwargs", "render": [width, height] | null}) -> JSON spec
     2 RESET   (u64 seed per env)                          -> f32 obs [n, obs]
     3 STEP    (f32 actions [n, act])                      -> f32 obs, f32 reward [n],
                                                              u8 terminated, truncated, success [n]
     4 EXPERT  (f32 obs [n, obs])                          -> f32 actions of the scripted policy
     5 CLOSE   ()                                          -> ()
     6 RENDER  (u32 env index)                             -> u32 height, u32 width,
                                                              u8 RGB [height, width, 3]
"""
import json
import os
import struct
import sys
import warnings

warnings.filterwarnings("ignore")
# Offscreen software rendering (libosmesa6) works on a machine without a GPU or display.
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import numpy as np  # noqa: E402

STDIN = sys.stdin.buffer
STDOUT = sys.stdout.buffer


def read_exact(n):
    buf = b""
    while len(buf) < n:
        chunk = STDIN.read(n - len(buf))
        if not chunk:
            sys.exit(0)
        buf += chunk
    return buf


def reply(status, payload=b""):
    STDOUT.write(struct.pack("<IB", len(payload) + 1, status) + payload)
    STDOUT.flush()


def policy_class(task):
    import metaworld.policies as policies

    key = "sawyer" + task.replace("-v3", "v3").replace("-", "") + "policy"
    for name in dir(policies):
        if name.lower() == key:
            return getattr(policies, name)
    # A few policy names differ from the task names (e.g. peg-insert-side).
    stem = task.replace("-v3", "").replace("-", "")
    for name in dir(policies):
        low = name.lower()
        if low.endswith("v3policy") and low.startswith("sawyer") and stem[:6] in low:
            return getattr(policies, name)
    raise ValueError(f"no scripted policy for {task}")


def step_all(envs, actions):
    """Steps every env with its action: observations (flattened), rewards and the
    terminated, truncated and success flags (`info["success"]` at this step; Meta-World's
    float, gymnasium-robotics' bool)."""
    obs, rew, term, trunc, succ = [], [], [], [], []
    for env, a in zip(envs, actions):
        o, r, te, tr, info = env.step(a)
        obs.append(flatten(o))
        rew.append(r)
        term.append(te)
        trunc.append(tr)
        succ.append(bool(info.get("success", info.get("is_success", False))))
    return (
        np.stack(obs),
        np.asarray(rew, np.float32),
        np.asarray(term, np.uint8),
        np.asarray(trunc, np.uint8),
        np.asarray(succ, np.uint8),
    )


class MetaWorld:
    def __init__(self, task, seed, num_envs, render):
        import metaworld

        self.mt1 = metaworld.MT1(task, seed=seed)
        self.render = render
        self.envs = []
        extra = {}
        if render:
            extra = {"render_mode": "rgb_array", "width": render[0], "height": render[1]}
        for _ in range(num_envs):
            env = self.mt1.train_classes[task](**extra)
            env.set_task(self.mt1.train_tasks[0])
            self.envs.append(env)
        self.tasks = self.mt1.train_tasks
        self.policy = policy_class(task)()
        env = self.envs[0]
        self.spec = {
            "obs_dim": int(env.observation_space.shape[0]),
            "act_dim": int(env.action_space.shape[0]),
            "max_episode_steps": int(env.max_path_length),
            "act_low": [float(x) for x in env.action_space.low],
            "act_high": [float(x) for x in env.action_space.high],
            "obs_low": [float(x) if np.isfinite(x) else -1e6 for x in env.observation_space.low],
            "obs_high": [float(x) if np.isfinite(x) else 1e6 for x in env.observation_space.high],
            "tasks": len(self.tasks),
        }

    def reset(self, seeds):
        out = []
        for env, seed in zip(self.envs, seeds):
            # Cycle the task's seeded goal configurations with the episode seed.
            env.set_task(self.tasks[int(seed) % len(self.tasks)])
            obs, _ = env.reset(seed=int(seed))
            out.append(np.asarray(obs, dtype=np.float32))
        return np.stack(out)

    def step(self, actions):
        return step_all(self.envs, actions)

    def expert(self, obs):
        # Each policy gets a writable copy: some change their observation in place
        # (door-close's adds an offset to the door position it parses out of it), and the
        # request's buffer is read-only.
        return np.stack([np.asarray(self.policy.get_action(np.array(o)), np.float32) for o in obs])


def obs_keys(obs):
    """The order dictionary observations are concatenated in: achieved_goal (the agent's
    x, y), observation, desired_goal, then any other keys sorted."""
    keys = [k for k in ("achieved_goal", "observation", "desired_goal") if k in obs]
    return keys + sorted(k for k in obs if k not in keys)


def flatten(obs):
    """Dict observations (the goal-conditioned mazes) as one vector; arrays as they are."""
    if isinstance(obs, dict):
        return np.concatenate([np.asarray(obs[k], np.float32).ravel() for k in obs_keys(obs)])
    return np.asarray(obs, np.float32).ravel()


class Gymnasium:
    def __init__(self, env_id, num_envs, kwargs, render):
        import gymnasium as gym

        try:
            import gymnasium_robotics

            gym.register_envs(gymnasium_robotics)
        except ImportError:
            pass
        self.render = render
        if render:
            kwargs = {"render_mode": "rgb_array", "width": render[0], "height": render[1], **kwargs}
        self.envs = [gym.make(env_id, **kwargs) for _ in range(num_envs)]
        env = self.envs[0]
        obs, _ = env.reset(seed=0)
        dim = int(flatten(obs).shape[0])
        space = env.action_space
        keys = obs_keys(obs) if isinstance(obs, dict) else []
        self.spec = {
            "obs_dim": dim,
            "act_dim": int(space.shape[0]),
            "max_episode_steps": int(env.spec.max_episode_steps or 1000),
            "act_low": [float(x) for x in space.low],
            "act_high": [float(x) for x in space.high],
            "obs_low": [-1e6] * dim,
            "obs_high": [1e6] * dim,
            "tasks": 1,
            "obs_keys": keys,
        }

    def reset(self, seeds):
        return np.stack([flatten(env.reset(seed=int(s))[0]) for env, s in zip(self.envs, seeds)])

    def step(self, actions):
        return step_all(self.envs, actions)

    def expert(self, obs):
        raise ValueError("no scripted expert for Gymnasium environments (Meta-World only)")


def main():
    sim = None
    while True:
        (length,) = struct.unpack("<I", read_exact(4))
        frame = read_exact(length)
        op, payload = frame[0], frame[1:]
        try:
            if op == 1:
                req = json.loads(payload.decode())
                kind, n = req.get("kind"), int(req.get("num_envs", 1))
                render = req.get("render")
                if kind == "metaworld":
                    sim = MetaWorld(req["task"], int(req.get("seed", 0)), n, render)
                elif kind == "gymnasium":
                    sim = Gymnasium(req["task"], n, req.get("kwargs") or {}, render)
                else:
                    raise ValueError(f"unknown simulator kind {kind!r}")
                reply(0, json.dumps(sim.spec).encode())
            elif op == 2:
                seeds = np.frombuffer(payload, dtype="<u8")
                reply(0, sim.reset(seeds).astype("<f4").tobytes())
            elif op == 3:
                # A writable copy: an environment may clip its action in place.
                acts = np.frombuffer(payload, dtype="<f4").reshape(len(sim.envs), -1).copy()
                parts = sim.step(acts)
                reply(0, b"".join(p.astype(p.dtype.newbyteorder("<")).tobytes() for p in parts))
            elif op == 4:
                obs = np.frombuffer(payload, dtype="<f4").reshape(len(sim.envs), -1)
                reply(0, sim.expert(obs).astype("<f4").tobytes())
            elif op == 6:
                (i,) = struct.unpack("<I", payload)
                if not sim.render:
                    raise ValueError("rendering is off: create the simulator with a render size")
                img = sim.envs[i].render()
                img = np.ascontiguousarray(img, dtype=np.uint8)
                reply(0, struct.pack("<II", img.shape[0], img.shape[1]) + img.tobytes())
            elif op == 5:
                reply(0)
                return
            else:
                raise ValueError(f"unknown op {op}")
        except Exception as e:  # the Rust side reports it with the op
            reply(1, f"{type(e).__name__}: {e}".encode())


if __name__ == "__main__":
    main()
