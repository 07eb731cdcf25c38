"""Random-policy episode statistics of the `minatar` package, and its stepping speed.

stdin: {"game": "breakout", "episodes": N, "seed": S, "sticky": p, "minimal": bool, "max_steps": M | null}
stdout: {"returns": [...], "lengths": [...], "steps_per_second": x}
`sticky`/`minimal`/`max_steps` give gymnax's setting on minatar's rules (gymnax ports them):
no sticky actions, the minimal action set, episodes cut at `max_steps`. The observation is
built (`state()`) on every step, as an agent needs it.
"""
import json
import sys
import time

import numpy as np
from minatar import Environment

cfg = json.load(sys.stdin)
env = Environment(cfg["game"], sticky_action_prob=cfg["sticky"])
env.seed(cfg["seed"])
rng = np.random.default_rng(cfg["seed"] + 1)
actions = env.minimal_action_set() if cfg["minimal"] else list(range(env.num_actions()))
cap = cfg["max_steps"]
returns, lengths = [], []
steps = 0
start = time.perf_counter()
for _ in range(cfg["episodes"]):
    env.reset()
    total, length, done = 0.0, 0, False
    while not done:
        r, done = env.act(actions[rng.integers(len(actions))])
        env.state()
        total += r
        length += 1
        if cap is not None and length >= cap:
            break
    returns.append(total)
    lengths.append(length)
    steps += length
elapsed = time.perf_counter() - start
json.dump({"returns": returns, "lengths": lengths, "steps_per_second": steps / elapsed}, sys.stdout)
