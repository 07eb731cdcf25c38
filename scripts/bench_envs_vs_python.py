"""Environment throughput of isorl next to the Python reference packages, in one run.

Random actions, observations built on every step (`state()` for minatar). Usage:
    .venv/bin/python scripts/bench_envs_vs_python.py [--steps N] [--isorl target/release/isorl]
Prints a Markdown table: Python steps/s, isorl steps/s with 1 and 128 environments, ratios.
"""
import argparse
import json
import subprocess
import time

import gymnasium as gym
import numpy as np
from minatar import Environment

GAMES = ["asterix", "breakout", "freeway", "seaquest", "space_invaders"]


def python_minatar(game, steps, sticky, minimal):
    env = Environment(game, sticky_action_prob=sticky)
    env.seed(0)
    rng = np.random.default_rng(0)
    actions = env.minimal_action_set() if minimal else list(range(6))
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        _, done = env.act(actions[rng.integers(len(actions))])
        env.state()
        if done:
            env.reset()
    return steps / (time.perf_counter() - start)


def python_cartpole(steps):
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, te, tr, _ = env.step(env.action_space.sample())
        if te or tr:
            env.reset()
    return steps / (time.perf_counter() - start)


def isorl(binary, env_id, num_envs, steps):
    out = subprocess.run([binary, "envs", "bench", env_id, "--num-envs", str(num_envs), "--steps", str(steps), "--json"], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)["steps_per_second"]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=200_000, help="Python steps per environment (isorl runs 20x as many)")
    p.add_argument("--isorl", default="target/release/isorl")
    a = p.parse_args()
    rows = [("CartPole-v1", python_cartpole(a.steps), "CartPole-v1")]
    for g in GAMES:
        name = g.title().replace("_", "")
        rows.append((f"MinAtar/{name}", python_minatar(g, a.steps, 0.1, False), f"MinAtar/{name}"))
        rows.append((f"{name}-MinAtar", python_minatar(g, a.steps, 0.0, True), f"{name}-MinAtar"))
    print("| env | Python steps/s | isorl 1 env | isorl 128 envs | ratio (1 env) | ratio (128 envs) |")
    print("|---|---|---|---|---|---|")
    for label, py, env_id in rows:
        one = isorl(a.isorl, env_id, 1, 20 * a.steps)
        many = isorl(a.isorl, env_id, 128, 20 * a.steps)
        print(f"| {label} | {py:,.0f} | {one:,.0f} | {many:,.0f} | {one / py:.0f}x | {many / py:.0f}x |")


if __name__ == "__main__":
    main()
