"""Reads an event file with TensorBoard's own reader and prints its scalars as JSON.

stdin: {"dir": <folder holding the event file>}
stdout: {"tags": {tag: [[step, value], ...]}}
"""
import json
import sys

from tensorboard.backend.event_processing import event_accumulator

args = json.load(sys.stdin)
acc = event_accumulator.EventAccumulator(args["dir"], size_guidance={event_accumulator.SCALARS: 0})
acc.Reload()
tags = {t: [[e.step, e.value] for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}
json.dump({"tags": tags}, sys.stdout)
