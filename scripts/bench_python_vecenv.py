#!/usr/bin/env python3
"""Steps per second of isorl's Python vector env against the Python stacks it replaces and
against the Rust binary's own `isorl envs bench`, side by side in one run.

Rows (uniform random actions drawn with NumPy on every side, the same number of steps):
- `isorl.make_vec("Breakout-MinAtar", 128)` against Gymnasium's `SyncVectorEnv` over the
  `minatar` package's Python env (`MinAtar/Breakout-v1`, its own Gymnasium registration: minatar's rules, the
  minimal action set);
- the same make_vec against `isorl envs bench Breakout-MinAtar --num-envs 128` (the overhead of
  the Python layer);
- `isorl.make_vec("CartPole-v1", 128)` against Gymnasium's own vectorised CartPole
  (`gymnasium.make_vec("CartPole-v1", 128, vectorization_mode="vector_entry_point")`).

Needs the package installed (`pip install ./python`) with `minatar` and `gymnasium` in the same
Python (scripts/test's .venv has them), and the binary (`$ISORL_BIN` or target/release/isorl):

    .venv/bin/python scripts/bench_python_vecenv.py [--steps 2000000] [--json]
"""

import argparse
import json
import os
import pathlib
import subprocess
import time

import gymnasium
import numpy as np

import isorl

ROOT = pathlib.Path(__file__).resolve().parents[1]


def timed_random_steps(envs, steps, seed=0):
    """Seconds for `steps` environment steps (over all environments) of random actions."""
    n = envs.num_envs
    rng = np.random.default_rng(seed)
    k = envs.single_action_space.n
    envs.reset(seed=seed)
    iterations = max(1, steps // n)
    started = time.perf_counter()
    for _ in range(iterations):
        envs.step(rng.integers(0, k, size=n))
    return iterations * n / (time.perf_counter() - started)


def binary_steps_per_second(env_id, n, steps):
    binary = os.environ.get("ISORL_BIN", str(ROOT / "target" / "release" / "isorl"))
    out = subprocess.run(
        [binary, "envs", "bench", env_id, "--num-envs", str(n), "--steps", str(steps), "--json"],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout)["steps_per_second"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2_000_000)
    parser.add_argument("--python-steps", type=int, default=100_000,
                        help="steps for the pure-Python vector envs (they are slow)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    n = 128
    ours = timed_random_steps(isorl.make_vec("Breakout-MinAtar", n), args.steps)
    from minatar.gym import register_envs

    register_envs()  # MinAtar/<Game>-v0 and -v1 (the minimal action set) with Gymnasium

    python_minatar = timed_random_steps(
        gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make("MinAtar/Breakout-v1")] * n),
        args.python_steps,
    )
    rows.append(("Breakout-MinAtar, 128 envs", "minatar + SyncVectorEnv", ours, python_minatar))
    rust = binary_steps_per_second("Breakout-MinAtar", n, args.steps)
    rows.append(("Breakout-MinAtar, 128 envs", "isorl envs bench (Rust)", ours, rust))
    ours_cp = timed_random_steps(isorl.make_vec("CartPole-v1", n), args.steps)
    gym_cp = timed_random_steps(
        gymnasium.make_vec("CartPole-v1", n, vectorization_mode="vector_entry_point"), args.steps
    )
    rows.append(("CartPole-v1, 128 envs", "Gymnasium's vector CartPole", ours_cp, gym_cp))
    if args.json:
        for what, other, a, b in rows:
            print(json.dumps({"env": what, "against": other, "isorl_python_sps": a,
                              "other_sps": b, "ratio": a / b}))
        return
    print("| env | against | isorl from Python (steps/s) | the other (steps/s) | ratio |")
    print("|---|---|---|---|---|")
    for what, other, a, b in rows:
        print(f"| {what} | {other} | {a:,.0f} | {b:,.0f} | {a / b:.2f} |")


if __name__ == "__main__":
    main()
