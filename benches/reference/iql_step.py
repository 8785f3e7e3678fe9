"""PyTorch CPU reference for `pbrl bench iql`: one IQL update at the Meta-World sizes.

Same step as offline-rl's IQL (CORL ordering: all three losses from the networks at the
start of the step): twin Q + target, V with the expectile loss, a Gaussian actor with
tanh mean and state-independent log-std trained by advantage-weighted regression, Adam 3e-4,
Polyak 5e-3. Prints one JSON object: {"eager_updates_per_s": .., "compiled_updates_per_s": ..,
"bf16_eager_updates_per_s": .., "bf16_compiled_updates_per_s": ..}; the bf16 figures run the
step under `torch.autocast("cpu", dtype=torch.bfloat16)` (bf16 matrix products, fp32 weights,
fp32 optimiser), PyTorch's mixed-precision recipe on CPUs with AMX.

With `--device cuda[:N]` the same step runs on that GPU (autocast on the GPU for bf16; the
clock stops after a device synchronisation), the reference `pbrl bench iql --device cuda`
prints beside ours.

Usage: python iql_step.py [--steps 300] [--threads 1] [--no-compile] [--no-bf16] [--device cpu]
"""
import argparse
import json
import math
import time

import torch
from torch import nn

OBS, ACT, BATCH, HIDDEN, N = 39, 4, 256, 256, 10_000


def mlp(i, o):
    return nn.Sequential(nn.Linear(i, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, o))


class Iql(nn.Module):
    def __init__(self):
        super().__init__()
        self.q1, self.q2 = mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
        self.t1, self.t2 = mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
        self.t1.load_state_dict(self.q1.state_dict())
        self.t2.load_state_dict(self.q2.state_dict())
        self.v = mlp(OBS, 1)
        self.actor = mlp(OBS, ACT)
        self.log_std = nn.Parameter(torch.zeros(ACT))


def make_step(m, opt_q, opt_v, opt_a, bf16=False, device_type="cpu"):
    def losses(o, a, r, o2, nd):
        sa = torch.cat([o, a], -1)
        with torch.no_grad():
            tq = torch.min(m.t1(sa), m.t2(sa)).squeeze(-1)
            nv = m.v(o2).squeeze(-1)
        v = m.v(o).squeeze(-1)
        u = tq - v
        w = torch.where(u < 0, 0.3, 0.7)
        lv = (w * u * u).mean()
        ew = torch.exp(3.0 * u.detach()).clamp(max=100.0)
        mean = torch.tanh(m.actor(o))
        ls = m.log_std.clamp(-10.0, 2.0)
        logp = (-0.5 * ((a - mean) * torch.exp(-ls)) ** 2 - ls - 0.5 * math.log(2 * math.pi)).sum(-1)
        la = -(ew * logp).mean()
        y = r + 0.99 * nd * nv
        lq = ((m.q1(sa).squeeze(-1) - y) ** 2 + (m.q2(sa).squeeze(-1) - y) ** 2).mean()
        return lv + la + lq

    def step(o, a, r, o2, nd):
        for opt in (opt_q, opt_v, opt_a):
            opt.zero_grad(set_to_none=True)
        # bf16: the forward under autocast; backward follows the forward's dtypes.
        with torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16):
            loss = losses(o, a, r, o2, nd)
        loss.backward()
        for opt in (opt_q, opt_v, opt_a):
            opt.step()
        with torch.no_grad():
            for t, s in ((m.t1, m.q1), (m.t2, m.q2)):
                for pt, ps in zip(t.parameters(), s.parameters()):
                    pt.lerp_(ps, 5e-3)

    return losses, step


def rate(compiled, steps, bf16=False, device="cpu"):
    torch.manual_seed(0)
    m = Iql().to(device)
    opt_q = torch.optim.Adam(list(m.q1.parameters()) + list(m.q2.parameters()), lr=3e-4)
    opt_v = torch.optim.Adam(m.v.parameters(), lr=3e-4)
    opt_a = torch.optim.Adam(list(m.actor.parameters()) + [m.log_std], lr=3e-4)
    device_type = torch.device(device).type
    losses, step = make_step(m, opt_q, opt_v, opt_a, bf16, device_type)
    if compiled:
        step = torch.compile(step)
    data = [torch.randn(N, OBS), torch.rand(N, ACT) * 2 - 1, torch.randn(N), torch.randn(N, OBS), torch.ones(N)]
    data = [x.to(device) for x in data]

    def batch():
        idx = torch.randint(0, N, (BATCH,), device=device)
        return [x[idx] for x in data]

    def sync():
        if device_type == "cuda":
            torch.cuda.synchronize()

    for _ in range(max(10, steps // 10)):
        step(*batch())
    sync()
    t = time.perf_counter()
    for _ in range(steps):
        step(*batch())
    sync()
    return steps / (time.perf_counter() - t)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-compile", action="store_true")
    p.add_argument("--no-bf16", action="store_true")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    d = args.device
    out = {"torch": torch.__version__, "threads": args.threads, "device": d}
    out["eager_updates_per_s"] = rate(False, args.steps, device=d)
    out["compiled_updates_per_s"] = None
    if not args.no_compile:
        try:
            out["compiled_updates_per_s"] = rate(True, args.steps, device=d)
        except Exception as e:  # compile needs a C++ toolchain; report, do not fail
            out["compile_error"] = str(e).splitlines()[0][:200]
    if not args.no_bf16:
        out["bf16_eager_updates_per_s"] = rate(False, args.steps, bf16=True, device=d)
        out["bf16_compiled_updates_per_s"] = None
        if not args.no_compile:
            try:
                out["bf16_compiled_updates_per_s"] = rate(True, args.steps, bf16=True, device=d)
            except Exception as e:
                out["bf16_compile_error"] = str(e).splitlines()[0][:200]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
