"""PyTorch CPU reference for `pbrl bench reward-model`: one reward-model training step.

Same step as pref-model's: both segments of every pair forward, the Bradley-Terry
(cross-entropy) loss on the two segment scores, backward, one AdamW update. Models as pbrl
builds them at the Meta-World sizes (observation 39, action 4):

- mlp: r(s, a) = MLP([s, a]), 3x256 ReLU; score = sum_h w_h r_h.
- pt:  the Preference Transformer (embedding 256, 1 GPT-2 pre-LN block, 4 heads, feed-forward
       1024, GELU-tanh, dropout 0.1, learned timestep embedding, tokens (a_h, s_h), causal
       attention, final layer norm; preference attention on the state tokens with query/key
       width 256 and value width 1, logits unscaled; score = mean_h z_h with
       z_h = sum_j a_hj w_j r_j).
- pt-cpu: the same with embedding 64, 2 heads, feed-forward 128, preference attention 64.

Prints one JSON object: {"model", "pairs", "length", "threads", "eager_s_per_step",
"compiled_s_per_step", "bf16_eager_s_per_step", "bf16_compiled_s_per_step"} (compiled is
null unless --compile and it works; the bf16 figures, with --bf16, run the forward under
`torch.autocast("cpu", dtype=torch.bfloat16)`). With `--device cuda[:N]` the same on that GPU
(the clock stops after a device synchronisation).

Usage: python reward_step.py --model pt --pairs 64 --length 50 [--steps 5] [--threads 1] [--compile] [--bf16]
"""
import argparse
import json
import time

import torch
from torch import nn
import torch.nn.functional as F

OBS, ACT, EPISODE = 39, 4, 500


class Mlp(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(OBS + ACT, 256), nn.ReLU(),
            nn.Linear(256, 256), nn.ReLU(),
            nn.Linear(256, 256), nn.ReLU(),
            nn.Linear(256, 1),
        )

    def forward(self, obs, act, t, w):
        r = self.net(torch.cat([obs, act], -1)).squeeze(-1)
        return (w * r).sum(-1)


class Block(nn.Module):
    def __init__(self, e, heads, ff, p):
        super().__init__()
        self.heads, self.p = heads, p
        self.ln1, self.ln2 = nn.LayerNorm(e), nn.LayerNorm(e)
        self.qkv, self.proj = nn.Linear(e, 3 * e), nn.Linear(e, e)
        self.ff_in, self.ff_out = nn.Linear(e, ff), nn.Linear(ff, e)

    def forward(self, x, mask):
        b, n, e = x.shape
        q, k, v = self.qkv(self.ln1(x)).split(e, -1)
        shape = (b, n, self.heads, e // self.heads)
        q, k, v = (y.view(shape).transpose(1, 2) for y in (q, k, v))
        logits = q @ k.transpose(-1, -2) / (e // self.heads) ** 0.5
        att = F.dropout(torch.softmax(logits.masked_fill(~mask, -1e9), -1), self.p, self.training)
        ctx = (att @ v).transpose(1, 2).reshape(b, n, e)
        x = x + F.dropout(self.proj(ctx), self.p, self.training)
        h = self.ff_out(F.gelu(self.ff_in(self.ln2(x)), approximate="tanh"))
        return x + F.dropout(h, self.p, self.training)


class PreferenceTransformer(nn.Module):
    def __init__(self, e=256, heads=4, ff=1024, d=256, p=0.1):
        super().__init__()
        self.e, self.d, self.p = e, d, p
        self.embed_state, self.embed_action = nn.Linear(OBS, e), nn.Linear(ACT, e)
        self.embed_time = nn.Embedding(EPISODE + 1, e)
        self.ln_in, self.ln_out = nn.LayerNorm(e), nn.LayerNorm(e)
        self.block = Block(e, heads, ff, p)
        self.pref = nn.Linear(e, 2 * d + 1)

    def forward(self, obs, act, t, w):
        b, n, _ = obs.shape
        time = self.embed_time(t)
        s, a = self.embed_state(obs) + time, self.embed_action(act) + time
        x = torch.stack([a, s], 2).reshape(b, 2 * n, self.e)
        x = F.dropout(self.ln_in(x), self.p, self.training)
        causal = torch.ones(2 * n, 2 * n, dtype=torch.bool, device=obs.device).tril()
        x = self.ln_out(self.block(x, causal))
        hidden = x.view(b, n, 2, self.e)[:, :, 1]
        q, k, r = self.pref(hidden).split([self.d, self.d, 1], -1)
        att = torch.softmax(q @ k.transpose(-1, -2), -1)
        z = att @ (w.unsqueeze(-1) * r)
        return z.squeeze(-1).mean(-1)


def make(model):
    if model == "mlp":
        return Mlp()
    if model == "pt":
        return PreferenceTransformer()
    if model == "pt-cpu":
        return PreferenceTransformer(e=64, heads=2, ff=128, d=64)
    raise SystemExit(f"unknown model {model!r}: expected mlp, pt or pt-cpu")


def seconds_per_step(model, pairs, length, steps, compiled, bf16=False, device="cpu"):
    torch.manual_seed(0)
    net = make(model).train().to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    n = 2 * pairs
    obs, act = torch.randn(n, length, OBS), torch.rand(n, length, ACT) * 2 - 1
    t = torch.arange(length).repeat(n, 1)
    w = torch.ones(n, length)
    labels = torch.randint(0, 2, (pairs,))
    obs, act, t, w, labels = (x.to(device) for x in (obs, act, t, w, labels))
    device_type = torch.device(device).type

    def sync():
        if device_type == "cuda":
            torch.cuda.synchronize()

    def step():
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device_type, dtype=torch.bfloat16, enabled=bf16):
            scores = net(obs, act, t, w).view(2, pairs).t()
            loss = F.cross_entropy(scores.float(), labels)
        loss.backward()
        opt.step()

    if compiled:
        step = torch.compile(step)
    for _ in range(2):
        step()
    sync()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    sync()
    return (time.perf_counter() - start) / steps


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--model", required=True)
    p.add_argument("--pairs", type=int, required=True)
    p.add_argument("--length", type=int, required=True)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--compile", action="store_true")
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    d = args.device
    torch.set_num_threads(args.threads)
    out = {
        "torch": torch.__version__,
        "model": args.model,
        "pairs": args.pairs,
        "length": args.length,
        "threads": args.threads,
        "device": d,
        "eager_s_per_step": seconds_per_step(
            args.model, args.pairs, args.length, args.steps, False, device=d
        ),
        "compiled_s_per_step": None,
    }
    if args.compile:
        try:
            out["compiled_s_per_step"] = seconds_per_step(
                args.model, args.pairs, args.length, args.steps, True, device=d
            )
        except Exception as e:  # compile needs a C++ toolchain; report, do not fail
            out["compile_error"] = str(e).splitlines()[0][:200]
    if args.bf16:
        out["bf16_eager_s_per_step"] = seconds_per_step(
            args.model, args.pairs, args.length, args.steps, False, bf16=True, device=d
        )
        out["bf16_compiled_s_per_step"] = None
        if args.compile:
            try:
                out["bf16_compiled_s_per_step"] = seconds_per_step(
                    args.model, args.pairs, args.length, args.steps, True, bf16=True, device=d
                )
            except Exception as e:
                out["bf16_compile_error"] = str(e).splitlines()[0][:200]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
