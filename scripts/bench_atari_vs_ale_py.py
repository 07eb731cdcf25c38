"""Atari throughput of isorl next to ale-py, in one run on the same machine and ROMs.

Three measurements per game, random actions:
- raw ALE: ale-py's `ALEInterface.act` one frame at a time, no screens read (the emulator's
  own speed, the ceiling for one core);
- ale-py's `AtariVectorEnv` (its C++ threaded, envpool-style vector env: frame skip 4,
  max-pool, 84 x 84, stack 4, no-op starts, episodic life) with 1 and 8 environments;
- `isorl envs bench <Game>-v5` with 1 and 8 environments (the same preprocessing).
Usage (isorl built with `--features atari`):
    .venv/bin/python scripts/bench_atari_vs_ale_py.py [--steps N] [--repeats R] [--isorl target/release/isorl]
Prints a Markdown table of frames per second (agent steps x 4): with `--repeats R`, each cell
is the median of R rounds, the rounds interleaved so that a slow spell of a shared machine
falls on both sides, and each ratio is the median of the rounds' own ratios.
"""
import argparse
import json
import os
import statistics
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
    cmd = [binary, "envs", "bench", f"{game}-v5", "--num-envs", str(num_envs), "--steps",
           str(steps), "--json"]
    out = subprocess.run(
        cmd, capture_output=True, text=True, env={**os.environ, "ISORL_PYTHON": sys.executable},
    )
    if out.returncode != 0:
        # isorl's own message says why (most often: a binary built without `--features atari`).
        sys.exit(f"{' '.join(cmd)} failed (exit {out.returncode}):\n{out.stderr.strip()}")
    return json.loads(out.stdout)["frames_per_second"]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20_000, help="agent steps per measurement")
    p.add_argument("--repeats", type=int, default=1, help="interleaved rounds per cell (median)")
    p.add_argument("--isorl", default="target/release/isorl")
    a = p.parse_args()
    if a.repeats < 1:
        p.error("--repeats must be at least 1")
    print(f"cores: {os.cpu_count()}, agent steps per measurement: {a.steps}, rounds: {a.repeats}\n")
    print("| game | raw ALE (ale-py, 1 core) | ale-py vector 1 env | isorl 1 env | ale-py vector 8 envs | isorl 8 envs |")
    print("|---|---|---|---|---|---|")
    med = statistics.median
    for g in GAMES:
        rounds = []
        for r in range(a.repeats):
            # Alternate which side goes first.
            if r % 2 == 0:
                v1, i1 = ale_vector(g, 1, a.steps), isorl(a.isorl, g, 1, a.steps)
                v8, i8 = ale_vector(g, 8, a.steps * 2), isorl(a.isorl, g, 8, a.steps * 2)
            else:
                i1, v1 = isorl(a.isorl, g, 1, a.steps), ale_vector(g, 1, a.steps)
                i8, v8 = isorl(a.isorl, g, 8, a.steps * 2), ale_vector(g, 8, a.steps * 2)
            rounds.append((raw_ale(g, a.steps * 4), v1, i1, v8, i8))
        raw, v1, i1, v8, i8 = (med(c) for c in zip(*rounds))
        r1 = med(x[2] / x[1] for x in rounds)
        r8 = med(x[4] / x[3] for x in rounds)
        print(f"| {g} | {raw:,.0f} | {v1:,.0f} | {i1:,.0f} ({r1:.2f}x) | {v8:,.0f} | {i8:,.0f} ({r8:.2f}x) |",
              flush=True)


if __name__ == "__main__":
    main()
