"""Preprocessed observations of ale-py's own vector env (its envpool-style C++ pipeline:
frame skip, max-pool, INTER_AREA resize to 84 x 84, frame stack, fire reset).

stdin: {"rom": name, "actions": [agent action indices], "obs": output path, "frame_skip": 4}
No no-op starts, no episodic life, raw rewards, no sticky actions: the choices that leave no
randomness, so another implementation must reproduce every byte. Writes the reset
observation and one per step ((steps + 1) x 4 x 84 x 84 bytes) to `obs`; stdout gets
{"rewards": [...], "terminated": [...]}. The env autoresets on the step after an episode end
(that step's action is ignored and it returns the new game's first observation).
"""
import json
import sys

import numpy as np
from ale_py.vector_env import AtariVectorEnv

req = json.load(sys.stdin)
env = AtariVectorEnv(
    req["rom"], 1, noop_max=0, episodic_life=False, reward_clipping=False,
    repeat_action_probability=0.0, use_fire_reset=True, frameskip=req["frame_skip"],
)
obs, _ = env.reset(seed=0)
frames, rewards, terminated = [obs[0].copy()], [], []
for a in req["actions"]:
    obs, r, te, tr, _ = env.step(np.array([a]))
    frames.append(obs[0].copy())
    rewards.append(float(r[0]))
    terminated.append(bool(te[0] or tr[0]))
env.close()
np.array(frames, dtype=np.uint8).tofile(req["obs"])
print(json.dumps({"rewards": rewards, "terminated": terminated}))
