"""Training, evaluation and the command line from Python, against the binary."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import isorl

TIMING = {"sps", "wall_seconds", "hessian_seconds"}
SETTINGS = {
    "pqn.num_envs": 4,
    "pqn.num_steps": 16,
    "log.points": 4,
    "log.eval_episodes": 2,
    "log.final_eval_episodes": 3,
    "log.eval_max_steps": 100,
}


def cli_train(isorl_bin, out):
    args = [isorl_bin, "train", "--preset", "pqn-cartpole", "--steps", "1024", "--seed", "3",
            "--sigreg", "0.5", "--out", str(out), "-q"]
    for key, value in SETTINGS.items():
        args += ["--set", f"{key}={value}"]
    subprocess.run(args, check=True, capture_output=True)


def test_train_writes_the_run_the_command_line_writes(tmp_path, isorl_bin):
    run = isorl.train("pqn-cartpole", steps=1024, seed=3, sigreg=0.5, set=SETTINGS,
                      out=tmp_path / "py", progress=False)
    assert run.dir == tmp_path / "py"
    assert run.summary["status"] == "finished" and run.summary["steps"] == 1024
    assert run.config["env"] == "CartPole-v1" and run.config["reg_coef"] == 0.5
    cli_train(isorl_bin, tmp_path / "cli")
    other = isorl.load_run(tmp_path / "cli")
    assert run.metrics.keys() == other.metrics.keys()
    for column, values in run.metrics.items():
        if column not in TIMING:
            np.testing.assert_array_equal(values, other.metrics[column], err_msg=column)
    assert len(run.metrics["step"]) == 4
    for key, value in run.summary.items():
        if key not in TIMING | {"train_sps"}:
            assert value == other.summary[key], key
    # Evaluation: the command line's JSON, for either folder.
    ours = isorl.evaluate(run.dir, episodes=3, seed=5)
    out = subprocess.run([isorl_bin, "eval", str(run.dir), "--episodes", "3", "--seed", "5",
                          "--json"], check=True, capture_output=True, text=True)
    assert ours == json.loads(out.stdout)
    assert len(ours["returns"]) == 3


def test_metrics_frame_is_a_dataframe_where_pandas_is_installed(tmp_path):
    run = isorl.train("pqn-cartpole", steps=256, set=SETTINGS, out=tmp_path / "r", progress=False)
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pip install pandas"):
            run.metrics_frame()
    else:
        frame = run.metrics_frame()
        assert list(frame.columns) == list(run.metrics)
    assert math.isfinite(run.metrics["step"][-1])


def test_bad_arguments_raise_the_right_exceptions_with_the_messages(tmp_path):
    with pytest.raises(ValueError, match="nope"):
        isorl.train("pqn-cartpole", steps=256, set={"pqn.nope": 1}, out=tmp_path / "a")
    with pytest.raises(ValueError, match="pqn-cartpole"):
        isorl.train("no-such-preset", out=tmp_path / "b")
    with pytest.raises(FileNotFoundError):
        isorl.load_run(tmp_path / "missing")
    with pytest.raises(FileNotFoundError):
        isorl.evaluate(tmp_path / "missing")
    with pytest.raises(FileNotFoundError):
        isorl.resume(tmp_path / "missing")
    with pytest.raises(ValueError, match="--episodes 0"):
        isorl.evaluate(tmp_path, episodes=0)


def test_python_dash_m_isorl_is_the_command_line():
    def run(*args):
        return subprocess.run([sys.executable, "-m", "isorl", *args], capture_output=True,
                              text=True)

    help_ = run("--help")
    assert help_.returncode == 0 and "Usage" in help_.stdout and "train" in help_.stdout
    bad = run("train", "--no-such-flag")
    assert bad.returncode == 2 and "--no-such-flag" in bad.stderr
    failed = run("eval", "/no/such/run")
    assert failed.returncode == 1 and failed.stderr.startswith("error:")
    listed = run("envs", "list")
    assert listed.returncode == 0 and "Breakout-MinAtar" in listed.stdout
