#!/usr/bin/env python3
"""Kron's cost per update in isorl next to kron-torch 0.3.3 on the same parameter shapes, in
one run on this machine.

The shapes are a preset's network as isorl lays it out (`isorl bench optimizer --shapes`);
kron-torch gets torch parameters of exactly those shapes and fixed random gradients. Two
phases, as `isorl bench optimizer` times them: `start` (a fresh optimizer: the preconditioner
is fitted every step) and `steady` (the schedule's step counter advanced to 10 000: a fit
every 34th step). kron-torch runs as the package ships it (`torch.compile`d; compiled before
timing) and eagerly (`--eager`, or TORCHDYNAMO_DISABLE=1).

    python3 -m venv /tmp/kron && /tmp/kron/bin/pip install torch==2.13.0 kron-torch==0.3.3
    /tmp/kron/bin/python scripts/bench_kron_vs_kron_torch.py [--preset pqn-minatar] \
        [--isorl target/release/isorl] [--steps 100] [--rounds 3]

Prints a Markdown table of milliseconds per update.
"""
import argparse
import json
import statistics
import subprocess
import time

import torch
from kron_torch import Kron


def time_kron_torch(shapes, phase, steps, lr=1e-4):
    gen = torch.Generator().manual_seed(1)
    params = [torch.nn.Parameter(torch.full(s, 0.01)) for s in shapes]
    grads = [[(torch.rand(s, generator=gen) * 2 - 1) * 1e-2 for s in shapes] for _ in range(8)]
    opt = Kron(params, lr=lr)
    if phase == "steady":
        opt._prob_step = torch.tensor(10_000, dtype=torch.int32)
    start = time.perf_counter()
    for i in range(steps):
        for p, g in zip(params, grads[i % 8]):
            p.grad = g
        opt.step()
    return (time.perf_counter() - start) * 1e3 / steps


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="pqn-minatar")
    ap.add_argument("--env", default=None)
    ap.add_argument("--isorl", default="target/release/isorl")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    base = [args.isorl, "bench", "optimizer", "--preset", args.preset]
    if args.env:
        base += ["--env", args.env]
    layout = json.loads(subprocess.check_output(base + ["--shapes"]))
    shapes = [tuple(s["shape"]) for s in layout]
    # Compile (and warm up) kron-torch's functions once, outside the timing.
    time_kron_torch(shapes, "start", 3)
    time_kron_torch(shapes, "steady", 3)
    torch_ms = {"start": [], "steady": []}
    isorl_rows = {}
    for _ in range(args.rounds):
        for phase in ["start", "steady"]:
            torch_ms[phase].append(time_kron_torch(shapes, phase, args.steps))
        out = subprocess.check_output(
            base + ["--optimizers", "radam,kron", "--steps", str(args.steps), "--rounds", "1", "--json"]
        )
        for line in out.decode().splitlines():
            r = json.loads(line)
            isorl_rows.setdefault((r["optimizer"], r["phase"]), []).append(r["ms_per_step"])
    n = sum(torch.Size(s).numel() for s in shapes)
    print(f"{args.preset}: {n} parameters in {len(shapes)} tensors; {args.steps} updates per "
          f"case, median of {args.rounds} interleaved rounds; torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    print("| phase | isorl RAdam ms | isorl Kron ms | kron-torch ms | kron-torch / isorl Kron |")
    print("|---|---|---|---|---|")
    for phase in ["start", "steady"]:
        radam = statistics.median(isorl_rows[("radam", phase)])
        kron = statistics.median(isorl_rows[("kron", phase)])
        ref = statistics.median(torch_ms[phase])
        print(f"| {phase} | {radam:.3f} | {kron:.3f} | {ref:.3f} | {ref / kron:.2f} |")


if __name__ == "__main__":
    main()
