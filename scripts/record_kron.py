#!/usr/bin/env python3
"""Records kron-torch 0.3.3's Kron optimizer on small problems, for isorl's Kron tests
(crates/agents/tests/fixtures/kron-torch-0.3.3.json).

kron-torch (PyPI `kron-torch`, the package the paper's code calls) is the reference for
`optimizer.kind = "kron"`. Torch is too heavy for CI, so this script is run by hand once, in a
throwaway virtual environment (PyPI's Linux torch wheel is the CUDA build; it runs on a CPU):

    python3 -m venv /tmp/kron && /tmp/kron/bin/pip install torch==2.13.0 kron-torch==0.3.3 numpy
    TORCHDYNAMO_DISABLE=1 /tmp/kron/bin/python scripts/record_kron.py

`TORCHDYNAMO_DISABLE=1` runs kron-torch's `@torch.compile` functions eagerly: the same
arithmetic, without a C++ toolchain and minutes of compilation.

Everything random is fixed so the Rust test can replay it without torch:
- parameters, gradients' noise and Kron's Gaussian probes come from SplitMix64 + Box-Muller
  (`Stream` below; the test implements the same few lines), the probes by replacing
  `torch.randn_like` while the optimizer steps;
- Kron's balancing coin (`self.rng.random()`, Python's Mersenne Twister) is replaced by a
  recorded list that forces a balance now and then, so balancing is exercised.
The gradient at each step is `(p - target) + 0.1 * noise`, so the parameters feed back.
"""
import json
import math
import pathlib

import torch
import kron_torch
from kron_torch import Kron
from kron_torch.kron import precond_update_prob_schedule

MASK = (1 << 64) - 1


class Stream:
    """SplitMix64 with Box-Muller: standard normals as float32, reproducible in Rust."""

    def __init__(self, seed):
        self.state = seed & MASK

    def next_u64(self):
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
        return z ^ (z >> 31)

    def uniform(self):
        """In (0, 1]: never 0, so the logarithm below is finite."""
        return ((self.next_u64() >> 11) + 1) * 2.0**-53

    def normals(self, n):
        out = []
        while len(out) < n:
            u1, u2 = self.uniform(), self.uniform()
            r = math.sqrt(-2.0 * math.log(u1))
            out.append(r * math.cos(2.0 * math.pi * u2))
            out.append(r * math.sin(2.0 * math.pi * u2))
        return out[:n]

    def tensor(self, shape):
        n = 1
        for s in shape:
            n *= s
        return torch.tensor(self.normals(n), dtype=torch.float32).reshape(shape)


class Coins:
    """Stands in for kron-torch's `random.Random(42)`: a fixed list, cycled."""

    def __init__(self, values):
        self.values = values
        self.i = 0

    def random(self):
        v = self.values[self.i % len(self.values)]
        self.i += 1
        return v


def flat(t):
    """Nine significant digits: every float32 exactly."""
    return [float(f"{x:.9g}") for x in t.detach().reshape(-1).tolist()]


def run_case(name, shapes, steps, lr, weight_decay, coins, prob=None, seed=1):
    stream = Stream(seed)
    params = [torch.nn.Parameter(stream.tensor(s)) for s in shapes]
    targets = [stream.tensor(s) for s in shapes]
    kwargs = dict(lr=lr, weight_decay=weight_decay)
    if prob is not None:
        kwargs["preconditioner_update_probability"] = precond_update_prob_schedule(
            max_prob=prob, min_prob=prob
        )
    opt = Kron(params, **kwargs)
    opt.rng = Coins(coins)
    probes = Stream(seed + 1000)
    original = torch.randn_like
    torch.randn_like = lambda g: probes.tensor(g.shape)
    noise = Stream(seed + 2000)
    try:
        for _ in range(steps):
            for p, t in zip(params, targets):
                p.grad = (p.detach() - t) + 0.1 * noise.tensor(p.shape)
            opt.step()
    finally:
        torch.randn_like = original
    out = {"name": name, "shapes": shapes, "steps": steps, "lr": lr,
           "weight_decay": weight_decay, "coins": coins, "seed": seed,
           "update_probability": prob, "params": [], "factors": [], "momentum": []}
    for p in params:
        state = opt.state[p]
        out["params"].append(flat(p))
        out["factors"].append([{"shape": list(q.shape), "data": flat(q)} for q in state["Q"]])
        # The large case's momentum is left out to keep the file small (the others check it).
        out["momentum"].append(flat(state["momentum_buffer"]) if name != "large" else [])
    return out


def schedule_updates(steps):
    """Which of `steps` steps update the preconditioner under the default schedule."""
    p = torch.nn.Parameter(torch.zeros(2, 2))
    opt = Kron([p], lr=1e-3)
    updates = []
    real = kron_torch.kron._update_precond

    def record(*args, **kwargs):
        updates[-1] = 1
        return real(*args, **kwargs)

    kron_torch.kron._update_precond = record
    try:
        for _ in range(steps):
            updates.append(0)
            p.grad = torch.ones(2, 2)
            opt.step()
    finally:
        kron_torch.kron._update_precond = real
    return "".join(str(u) for u in updates)


def main():
    # A coin below 0.01 balances the factors (on a step that also updates them).
    coins = [0.5, 0.3, 0.005, 0.9, 0.7, 0.002, 0.6]
    cases = [
        # A wide and a tall matrix, a bias: triangular factors on both sides of each matrix,
        # a diagonal factor for the bias.
        run_case("matrices", [[5, 3], [3, 4], [4]], steps=12, lr=3e-3, weight_decay=0.0,
                 coins=coins),
        # A conv weight (out, in, kh, kw), merged to 2-D; weight decay on ≥ 2-D parameters only.
        run_case("conv", [[4, 3, 3, 3], [4]], steps=10, lr=1e-2, weight_decay=0.1,
                 coins=coins, seed=7),
        # A dimension above max_size_triangular (8192) gets a diagonal factor.
        run_case("large", [[8193, 2]], steps=4, lr=1e-3, weight_decay=0.0, coins=coins,
                 seed=11),
        # Preconditioner updated every other step (probability 0.5 throughout).
        run_case("half", [[6, 5], [5]], steps=16, lr=3e-3, weight_decay=0.0, coins=coins,
                 prob=0.5, seed=13),
    ]
    record = {
        "source": "kron-torch 0.3.3, torch " + torch.__version__ + ", eager (TORCHDYNAMO_DISABLE=1)",
        "cases": cases,
        "schedule_updates_2000": schedule_updates(2000),
    }
    path = pathlib.Path(__file__).resolve().parent.parent / "crates/agents/tests/fixtures"
    path.mkdir(parents=True, exist_ok=True)
    (path / "kron-torch-0.3.3.json").write_text(json.dumps(record))
    print("wrote", path / "kron-torch-0.3.3.json")


if __name__ == "__main__":
    main()
