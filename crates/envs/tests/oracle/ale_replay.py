"""Replays an action sequence on ale-py's own ALE and writes what it saw.

stdin: {"rom": path, "seed": int, "actions": [ALE action codes], "screens": output path}
Raw single frames (frame_skip 1, no sticky actions); a game over resets the game. The
grayscale screen after every frame goes to `screens` (frames x 210 x 160 bytes); stdout gets
{"rewards": [...], "lives": [...], "game_over": [...], "minimal_actions": [...]}.
"""
import json
import sys

import numpy as np
from ale_py import ALEInterface, LoggerMode

req = json.load(sys.stdin)
ALEInterface.setLoggerMode(LoggerMode.Error)
ale = ALEInterface()
ale.setFloat("repeat_action_probability", 0.0)
ale.setInt("frame_skip", 1)
ale.setInt("random_seed", req["seed"])
ale.loadROM(req["rom"])
screens = np.empty((len(req["actions"]), 210, 160), dtype=np.uint8)
rewards, lives, over = [], [], []
for t, a in enumerate(req["actions"]):
    rewards.append(int(ale.act(a)))
    ale.getScreenGrayscale(screens[t])
    lives.append(int(ale.lives()))
    over.append(bool(ale.game_over()))
    if over[-1]:
        ale.reset_game()
screens.tofile(req["screens"])
print(json.dumps({
    "rewards": rewards,
    "lives": lives,
    "game_over": over,
    "minimal_actions": [int(a.value) for a in ale.getMinimalActionSet()],
}))
