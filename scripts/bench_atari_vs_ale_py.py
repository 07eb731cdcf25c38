"""Atari throughput of isorl next to ale-py, in one run on the same machine and ROMs.

Three measurements per game, random actions:
- raw ALE: ale-py's `ALEInterface.act` one frame at a time, no screens read (the emulator's
  own speed, the ceiling for one core);
- ale-py's `AtariVectorEnv` (its C++ threaded, envpool-style vector env: frame skip 4,
  max-pool, 84 x 84, stack 4, no-op starts, episodic life) with 1 and 8 environments;
- `isorl envs bench <Game>-v5` with 1 and 8 environments (the same preprocessing).
Usage (isorl built with `--features atari`):
    .venv/bin/python scripts/bench_atari_vs_ale_py.py [--steps N] [--isorl target/release/isorl]
Prints a Markdown table of frames per second (agent steps x 4).
"""
import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
from ale_py import ALEInterface, LoggerMode, roms
from ale_py.vector_env import AtariVectorEnv

GAMES = ["Breakout", "Pong", "SpaceInvaders"]
ROM = {"Breakout": "breakout", "Pong": "pong", "SpaceInvaders": "space_invaders"}


def raw_ale(game, frames):
    ALEInterface.setLoggerMode(LoggerMode.Error)
    ale = ALEInterface()
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(roms.get_rom_path(ROM[game]))
    actions = ale.getMinimalActionSet()
    rng = np.random.default_rng(0)
    picks = rng.integers(len(actions), size=frames)
    start = time.perf_counter()
    for i in range(frames):
        ale.act(actions[picks[i]])
        if ale.game_over():
            ale.reset_game()
    return frames / (time.perf_counter() - start)


def ale_vector(game, num_envs, steps):
    # isorl's training defaults: episodic life and reward clipping on (the no-ops and FIRE
    # after each lost life are emulated by both and counted by neither).
    env = AtariVectorEnv(ROM[game], num_envs, num_threads=min(num_envs, os.cpu_count()),
                         episodic_life=True, reward_clipping=True)
    env.reset(seed=0)
    n = env.single_action_space.n
    rng = np.random.default_rng(0)
    iters = max(steps // num_envs, 1)
    start = time.perf_counter()
    for _ in range(iters):
        env.step(rng.integers(n, size=num_envs))
    elapsed = time.perf_counter() - start
    env.close()
    return iters * num_envs * 4 / elapsed


def isorl(binary, game, num_envs, steps):
    out = subprocess.run(
        [binary, "envs", "bench", f"{game}-v5", "--num-envs", str(num_envs), "--steps",
         str(steps), "--json"],
        check=True, capture_output=True, text=True, env={**os.environ, "ISORL_PYTHON": sys.executable},
    )
    return json.loads(out.stdout)["frames_per_second"]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20_000, help="agent steps per measurement")
    p.add_argument("--isorl", default="target/release/isorl")
    a = p.parse_args()
    print(f"cores: {os.cpu_count()}, agent steps per measurement: {a.steps}\n")
    print("| game | raw ALE (ale-py, 1 core) | ale-py vector 1 env | isorl 1 env | ale-py vector 8 envs | isorl 8 envs |")
    print("|---|---|---|---|---|---|")
    for g in GAMES:
        raw = raw_ale(g, a.steps * 4)
        v1, v8 = ale_vector(g, 1, a.steps), ale_vector(g, 8, a.steps * 2)
        i1, i8 = isorl(a.isorl, g, 1, a.steps), isorl(a.isorl, g, 8, a.steps * 2)
        print(f"| {g} | {raw:,.0f} | {v1:,.0f} | {i1:,.0f} ({i1 / v1:.2f}x) | {v8:,.0f} | {i8:,.0f} ({i8 / v8:.2f}x) |")


if __name__ == "__main__":
    main()
