#!/usr/bin/env python3
"""Crash probe: kill -9 `isorl train` at random moments, resume until it finishes, and check
that every crashed-and-resumed run ends exactly like an uninterrupted one.

For each trial a run is started, killed with SIGKILL after a random delay, resumed with
`isorl train --resume`, killed again, ... until a session exits on its own. Checkpoints are
written every iteration, so many kills land inside a checkpoint write (write, fsync, rename)
or the metrics' appends. At the end of a trial:
  - metrics.csv without its timing columns equals the uninterrupted run's,
  - the newest checkpoint's parameters equal the uninterrupted run's, byte for byte,
  - no temporary file (`.NAME.tmp-PID`) is left anywhere in the folder.

Usage: scripts/kill_resume.py [--trials 30] [--isorl target/release/isorl] [--seed 1]
Standard library only. Prints one line per trial and a summary; exits 1 on any mismatch.
"""
import argparse
import json
import os
import random
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time

CONFIG = """agent = "pqn"
env = "CartPole-v1"
seed = 11
total_steps = 65536
reg_coef = 1.0
[pqn]
num_envs = 8
num_steps = 32
num_minibatches = 4
update_epochs = 2
lr = 1e-3
[network]
encoder = "flat"
layers = 2
width = 64
[log]
points = 16
eval_episodes = 2
final_eval_episodes = 2
eval_max_steps = 200
diagnostic_samples = 32
[checkpoint]
every_iterations = 1
keep = 2
"""

TEMP = re.compile(r"^\..*\.tmp-\d+$")


def metrics_without_timing(run):
    with open(os.path.join(run, "metrics.csv")) as f:
        return [",".join(line.rstrip("\n").split(",")[:-2]) for line in f]


def newest_params(run):
    ckpts = sorted(
        p for p in os.listdir(os.path.join(run, "checkpoints")) if p.startswith("ckpt-")
    )
    with open(os.path.join(run, "checkpoints", ckpts[-1]), "rb") as f:
        data = f.read()
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + n])
    a, b = header["params"]["data_offsets"]
    return ckpts[-1], data[8 + n + a : 8 + n + b]


def temps(run):
    found = []
    for root, _, files in os.walk(run):
        found += [os.path.join(root, f) for f in files if TEMP.match(f)]
    return found


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--isorl", default="target/release/isorl")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-delay", type=float, default=None,
                    help="longest wait before a kill, seconds [default: 0.8 × the reference run]")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    work = tempfile.mkdtemp(prefix="isorl-kill-")
    config = os.path.join(work, "probe.toml")
    with open(config, "w") as f:
        f.write(CONFIG)
    ref = os.path.join(work, "reference")
    t0 = time.time()
    subprocess.run([args.isorl, "train", "--config", config, "--out", ref, "-q"], check=True)
    ref_seconds = time.time() - t0
    ref_metrics, (ref_name, ref_params) = metrics_without_timing(ref), newest_params(ref)
    max_delay = args.max_delay or 0.8 * ref_seconds
    print(f"reference run: {ref_seconds:.2f} s, {len(ref_metrics) - 1} log points; "
          f"kills after 0–{max_delay:.2f} s")
    failures, total_kills, mid_write = 0, 0, 0
    for trial in range(args.trials):
        run = os.path.join(work, f"trial-{trial}")
        cmd = [args.isorl, "train", "--config", config, "--out", run, "-q"]
        kills, sessions = 0, 0
        while True:
            sessions += 1
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            delay = rng.uniform(0.0, max_delay)
            try:
                _, err = proc.communicate(timeout=delay)
                if proc.returncode != 0:
                    print(f"trial {trial}: session {sessions} failed: {err.decode()}")
                    failures += 1
                    break
                break
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
                proc.communicate()
                kills += 1
                # A temporary left behind: this kill landed inside an atomic write.
                if os.path.isdir(run) and temps(run):
                    mid_write += 1
            # Killed before its config was written: nothing to resume, start it again.
            if os.path.exists(os.path.join(run, "config.toml")):
                cmd = [args.isorl, "train", "--resume", run, "-q"]
            if sessions > 200:
                print(f"trial {trial}: no session finished in 200 tries")
                failures += 1
                break
        total_kills += kills
        problems = []
        if metrics_without_timing(run) != ref_metrics:
            problems.append("metrics differ")
        name, params = newest_params(run)
        if (name, params) != (ref_name, ref_params):
            problems.append(f"final parameters differ ({name} vs {ref_name})")
        left = temps(run)
        if left:
            problems.append(f"temporaries left: {left}")
        if problems:
            failures += 1
        print(f"trial {trial}: {kills} kills, {sessions} sessions: "
              + ("; ".join(problems) if problems else "identical, no temporaries"))
        shutil.rmtree(run, ignore_errors=True)
    shutil.rmtree(work, ignore_errors=True)
    print(f"{args.trials} trials, {total_kills} kills ({mid_write} inside a checkpoint or "
          f"summary write, leaving a temporary), {failures} failed")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
