"""Replays isorl's classic-control plans in Gymnasium and prints what Gymnasium returns.

stdin: {"id": ..., "episodes": [{"state": [...], "actions": [...]}, ...]}
stdout: {"episodes": [{"obs": [[...]], "reward": [...], "terminated": [...], "truncated": [...]}]}
Each episode starts from reset() with the state overwritten, then steps the given actions
until the episode ends or they run out.
"""
import json
import sys

import gymnasium as gym
import numpy as np

plan = json.load(sys.stdin)
env = gym.make(plan["id"])
continuous = isinstance(env.action_space, gym.spaces.Box)
out = []
for ep in plan["episodes"]:
    env.reset(seed=0)
    env.unwrapped.state = np.array(ep["state"], dtype=np.float64)
    rec = {"obs": [], "reward": [], "terminated": [], "truncated": []}
    for a in ep["actions"]:
        action = np.array([a], dtype=np.float32) if continuous else int(a)
        obs, reward, terminated, truncated, _ = env.step(action)
        rec["obs"].append([float(x) for x in obs])
        rec["reward"].append(float(reward))
        rec["terminated"].append(bool(terminated))
        rec["truncated"].append(bool(truncated))
        if terminated or truncated:
            break
    out.append(rec)
json.dump({"episodes": out}, sys.stdout)
