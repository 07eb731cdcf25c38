"""Replays isorl's MuJoCo plans in Gymnasium's own v5 tasks and prints what they return.

stdin: {"id": ..., "episodes": [{"qpos": [...], "qvel": [...], "actions": [[...], ...]}, ...]}
stdout: {"episodes": [{"obs": [[...]], "reward": [...], "terminated": [...],
                       "truncated": [...], "info": [{...}]}]}
Each episode starts from gym.make(id).reset() (so the TimeLimit counts from 0) with the state
put in by the environment's set_state(qpos, qvel), since the reset noise comes from NumPy's
generator; then it steps the float32 actions until the episode ends or they run out.
"""
import json
import os
import sys
import tempfile

import gymnasium as gym
import numpy as np

INFO_KEYS = ["reward_forward", "reward_ctrl", "reward_contact", "reward_survive", "x_velocity",
             "x_position"]

# MuJoCo writes its warnings (Gymnasium's XMLs use a deprecated attribute) to MUJOCO_LOG.TXT in
# the working directory: keep that out of the source tree.
os.chdir(tempfile.mkdtemp(prefix="isorl-mujoco-oracle-"))
plan = json.load(sys.stdin)
env = gym.make(plan["id"])
out = []
for ep in plan["episodes"]:
    env.reset(seed=0)
    env.unwrapped.set_state(np.array(ep["qpos"], dtype=np.float64),
                            np.array(ep["qvel"], dtype=np.float64))
    rec = {"obs": [], "reward": [], "terminated": [], "truncated": [], "info": []}
    for a in ep["actions"]:
        obs, reward, terminated, truncated, info = env.step(np.array(a, dtype=np.float32))
        rec["obs"].append([float(x) for x in obs])
        rec["reward"].append(float(reward))
        rec["terminated"].append(bool(terminated))
        rec["truncated"].append(bool(truncated))
        rec["info"].append({k: float(info[k]) for k in INFO_KEYS if k in info})
        if terminated or truncated:
            break
    out.append(rec)
json.dump({"episodes": out}, sys.stdout)
