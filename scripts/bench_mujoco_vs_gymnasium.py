"""MuJoCo task throughput of isorl next to Gymnasium, in one run on the same machine, engine
(mujoco 3.17.0) and model files.

Three measurements per task, uniform random actions:
- raw physics: the time inside `mujoco.mj_step(model, data, nstep=frame_skip)`, one C call per
  environment step, on random-action episodes reset where Gymnasium's end; nothing observed
  or rewarded (the engine's own speed, the ceiling for one core);
- Gymnasium 1.4's `SyncVectorEnv` of `gym.make(id)` with N environments;
- `isorl envs bench <id> --num-envs N` (isorl built with `--features mujoco`).
Usage:
    .venv/bin/python scripts/bench_mujoco_vs_gymnasium.py [--steps N] [--num-envs 1 8]
        [--isorl target/release/isorl] [--json FILE]
Prints a Markdown table of environment steps per second.
"""
import argparse
import json
import os
import subprocess
import tempfile
import time

import gymnasium as gym
import mujoco
import numpy as np

TASKS = ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5"]


def raw_physics(task, steps):
    """Environment steps per second of the physics alone: the time spent inside
    `mj_step(nstep=frame_skip)` on random-action episodes (reset where Gymnasium's episode ends),
    so the states visited are those of the vector env benchmarks."""
    env = gym.make(task)
    inner = env.unwrapped
    env.reset(seed=0)
    env.action_space.seed(0)
    model, data, skip = inner.model, inner.data, inner.frame_skip
    physics, length = 0.0, 0
    for _ in range(steps):
        data.ctrl[:] = env.action_space.sample()
        start = time.perf_counter()
        mujoco.mj_step(model, data, nstep=skip)
        physics += time.perf_counter() - start
        length += 1
        healthy = getattr(inner, "is_healthy", True)
        if not healthy or length == 1000:
            env.reset()
            length = 0
    return steps / physics


def gymnasium_vector(task, num_envs, steps):
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(task) for _ in range(num_envs)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    envs.reset(seed=0)
    envs.action_space.seed(0)
    iters = max(steps // num_envs, 1)
    start = time.perf_counter()
    for _ in range(iters):
        envs.step(envs.action_space.sample())
    elapsed = time.perf_counter() - start
    envs.close()
    return iters * num_envs / elapsed


def isorl(binary, task, num_envs, steps):
    out = subprocess.run([binary, "envs", "bench", task, "--num-envs", str(num_envs),
                          "--steps", str(steps), "--json"],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)["steps_per_second"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--num-envs", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--isorl", default="target/release/isorl")
    ap.add_argument("--json", help="also write the numbers to this file")
    args = ap.parse_args()
    binary = os.path.abspath(args.isorl)
    out_json = os.path.abspath(args.json) if args.json else None
    # MuJoCo writes its warnings to MUJOCO_LOG.TXT in the working directory.
    os.chdir(tempfile.mkdtemp(prefix="isorl-mujoco-bench-"))
    rows = []
    print("| task | raw mj_step (1 env) | envs | Gymnasium SyncVectorEnv | isorl | isorl / Gymnasium "
          "| isorl / raw |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for task in TASKS:
        raw = raw_physics(task, args.steps)
        for n in args.num_envs:
            theirs = gymnasium_vector(task, n, args.steps)
            ours = isorl(binary, task, n, args.steps)
            rows.append({"task": task, "num_envs": n, "raw_steps_per_second": raw,
                         "gymnasium_steps_per_second": theirs, "isorl_steps_per_second": ours})
            print(f"| {task} | {raw:,.0f} | {n} | {theirs:,.0f} | {ours:,.0f} | "
                  f"{ours / theirs:.2f}x | {ours / raw:.2f}x |", flush=True)
    if out_json:
        with open(out_json, "w") as f:
            json.dump({"cpus": os.cpu_count(), "steps": args.steps, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
