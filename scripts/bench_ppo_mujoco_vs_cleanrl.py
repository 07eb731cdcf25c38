"""PPO training speed on a MuJoCo task: isorl's `ppo-mujoco` next to CleanRL's own
`ppo_continuous_action.py`, whose settings the preset copies, in one run on this machine.

CleanRL is not vendored: pass its script from a checkout (the gymnasium-1.x version, e.g.
commit 016ca33 of github.com/vwxyzjn/cleanrl, `cleanrl/ppo_continuous_action.py`) and a Python
that has its requirements. PyTorch is too heavy for CI, so this runs by hand:
    python3 -m venv /tmp/cleanrl-venv
    /tmp/cleanrl-venv/bin/pip install torch==2.15.0 "gymnasium[mujoco]==1.4.0" mujoco==3.17.0 \
        tyro tensorboard
    .venv/bin/python scripts/bench_ppo_mujoco_vs_cleanrl.py --cleanrl PATH/ppo_continuous_action.py \
        --cleanrl-python /tmp/cleanrl-venv/bin/python [--env HalfCheetah-v5] [--steps 100000]
Both train the same number of environment steps with the same hyper-parameters (1 env × 2048
steps, 32 minibatches, 10 epochs); isorl with SIGReg off and no evaluation episodes (CleanRL
runs none), but with its diagnostics at every log point. Prints steps per second of each and
the ratio; `--json FILE` also writes them.
"""
import argparse
import json
import os
import re
import subprocess
import tempfile


# CleanRL's script calls `TransformObservation(env, f)`, the gymnasium 0.29 signature; gymnasium
# 1.x also wants the new observation space (None keeps the old one). The script itself runs
# unchanged, with that default added.
LAUNCH = """
import runpy, sys
import gymnasium as gym
init = gym.wrappers.TransformObservation.__init__
gym.wrappers.TransformObservation.__init__ = (
    lambda self, env, func, observation_space=None: init(self, env, func, observation_space))
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def cleanrl_sps(python, script, env, steps, seed):
    work = tempfile.mkdtemp(prefix="isorl-cleanrl-")
    out = subprocess.run([python, "-c", LAUNCH, os.path.abspath(script), "--env-id", env,
                          "--total-timesteps", str(steps), "--seed", str(seed), "--no-cuda"],
                         cwd=work, check=True, capture_output=True, text=True).stdout
    sps = re.findall(r"^SPS: (\d+)", out, flags=re.M)
    if not sps:
        raise SystemExit(f"no SPS line in CleanRL's output:\n{out[-2000:]}")
    return float(sps[-1])


def isorl_sps(binary, env, steps, seed):
    out_dir = os.path.join(tempfile.mkdtemp(prefix="isorl-ppo-mujoco-"), "run")
    subprocess.run([binary, "train", "--preset", "ppo-mujoco", "--env", env, "--steps", str(steps),
                    "--seed", str(seed), "--sigreg", "0", "--set", "log.eval_episodes=0",
                    "--set", "log.final_eval_episodes=0", "--out", out_dir, "-q"],
                   check=True, capture_output=True, text=True)
    with open(os.path.join(out_dir, "summary.json")) as f:
        return json.load(f)["sps"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cleanrl", required=True, help="CleanRL's ppo_continuous_action.py")
    ap.add_argument("--cleanrl-python", required=True, help="a Python with torch and tyro")
    ap.add_argument("--isorl", default="target/release/isorl")
    ap.add_argument("--env", default="HalfCheetah-v5")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", help="also write the numbers to this file")
    args = ap.parse_args()
    theirs = cleanrl_sps(args.cleanrl_python, args.cleanrl, args.env, args.steps, args.seed)
    ours = isorl_sps(os.path.abspath(args.isorl), args.env, args.steps, args.seed)
    print(f"{args.env}, {args.steps} steps, {os.cpu_count()} cores: CleanRL {theirs:,.0f} steps/s, "
          f"isorl {ours:,.0f} steps/s, isorl / CleanRL {ours / theirs:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"env": args.env, "steps": args.steps, "cpus": os.cpu_count(),
                       "cleanrl_steps_per_second": theirs, "isorl_steps_per_second": ours}, f,
                      indent=1)


if __name__ == "__main__":
    main()
