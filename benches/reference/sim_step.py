"""Raw Python stepping of a simulator, in process, for `pbrl bench sim`: the same
environment, the same actions and resets as the bridge benchmark, without the bridge.
Prints JSON {"steps_per_s": ...}. Run with the simulator venv's python (`pbrl sim setup`)."""
import argparse
import json
import time
import warnings

warnings.filterwarnings("ignore")

import numpy as np  # noqa: E402


def make(task):
    if any(c.isupper() for c in task):
        import gymnasium as gym
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        return gym.make(task), None
    import metaworld

    mt1 = metaworld.MT1(task, seed=0)
    env = mt1.train_classes[task]()
    env.set_task(mt1.train_tasks[0])
    return env, mt1


def action(t, k, dim):
    # The bridge benchmark's deterministic action pattern.
    return np.array([((t * 7 + k * 3 + j) % 11) / 5.0 - 1.0 for j in range(dim)], np.float32)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="push-v3")
    p.add_argument("--steps", type=int, default=2000)
    args = p.parse_args()
    env, _ = make(args.task)
    dim = env.action_space.shape[0]
    env.reset(seed=0)
    actions = [action(t, 0, dim) for t in range(args.steps)]
    start = time.perf_counter()
    for t in range(args.steps):
        _, _, term, trunc, _ = env.step(actions[t])
        if term or trunc:
            env.reset(seed=t)
    seconds = time.perf_counter() - start
    print(json.dumps({"steps_per_s": args.steps / seconds, "seconds": seconds}))


if __name__ == "__main__":
    main()
