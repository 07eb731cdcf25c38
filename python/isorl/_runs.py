"""Training and evaluation as functions: the command line's own code, run in this process with
the GIL released, returning plain Python data. A run folder written here is the one
`isorl train` writes with the same arguments (the same files, the same numbers).
"""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
from typing import Any, Mapping, Optional, Union

import numpy as np

from . import _isorl

__all__ = ["Run", "evaluate", "load_run", "resume", "train"]

PathLike = Union[str, "os.PathLike[str]"]

_EXCEPTIONS = {
    "usage": ValueError,
    "error": ValueError,
    "not_found": FileNotFoundError,
    "diverged": RuntimeError,
}


def _raise(kind: str, message: str):
    raise _EXCEPTIONS.get(kind, RuntimeError)(message.strip())


def _cli(args: list) -> Optional[str]:
    kind, run_dir, text = _isorl.cli([str(a) for a in args])
    if kind == "help":
        print(text, end="")
        return None
    if kind != "ok":
        _raise(kind, text)
    return run_dir


class Run:
    """A run folder read back: `dir`, `config` (the run's config.toml as a dict), `summary`
    (summary.json; `None` while the run has not finished) and `metrics` (metrics.csv: column
    name → 1-D float64 array, NaN where a cell is empty)."""

    def __init__(self, dir: PathLike):
        self.dir = pathlib.Path(dir)
        if not self.dir.is_dir():
            raise FileNotFoundError(f"{self.dir} is not a run folder (no such folder)")
        config = self.dir / "config.toml"
        if not config.is_file():
            raise FileNotFoundError(f"{self.dir} is not a run folder: it has no config.toml")
        self.config: dict = json.loads(_isorl.toml_to_json(config.read_text()))
        summary = self.dir / "summary.json"
        self.summary: Optional[dict] = (
            json.loads(summary.read_text()) if summary.is_file() else None
        )
        self.metrics: dict = _read_metrics(self.dir / "metrics.csv")

    def metrics_frame(self):
        """`metrics` as a pandas DataFrame (needs pandas)."""
        try:
            import pandas
        except ImportError as e:
            raise ImportError("metrics_frame() needs pandas: pip install pandas") from e
        return pandas.DataFrame(self.metrics)

    def __repr__(self) -> str:
        status = (self.summary or {}).get("status", "unfinished")
        return f"Run({str(self.dir)!r}, env={self.config.get('env')!r}, {status})"


def _read_metrics(path: pathlib.Path) -> dict:
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header, body = rows[0], rows[1:]

    def number(cell: str) -> float:
        return float(cell) if cell != "" else math.nan

    return {
        name: np.array([number(r[i]) if i < len(r) else math.nan for r in body], dtype=np.float64)
        for i, name in enumerate(header)
    }


def load_run(dir: PathLike) -> Run:
    """The run folder `dir` read back as a [`Run`]."""
    return Run(dir)


def train(
    preset: Optional[str] = None,
    *,
    config: Optional[PathLike] = None,
    env: Optional[str] = None,
    steps: Optional[int] = None,
    seed: Optional[int] = None,
    sigreg: Optional[float] = None,
    set: Optional[Mapping[str, Any]] = None,
    out: Optional[PathLike] = None,
    threads: Optional[int] = None,
    progress: bool = True,
) -> Run:
    """`isorl train` as a function: a shipped `preset` or a TOML `config`, the same overrides
    (`set`: a dict of `--set` keys, e.g. `{"pqn.lr": 3e-4}`), the same run folder (`out`, else
    `runs/<name>-<env>-s<seed>` made unique). Returns the finished run. Bad arguments and config
    keys raise ValueError, a missing file FileNotFoundError, divergence RuntimeError (the folder
    keeps what was written)."""
    args: list = ["train"]
    if preset is not None:
        args += ["--preset", preset]
    if config is not None:
        args += ["--config", os.fspath(config)]
    for flag, value in (("--env", env), ("--steps", steps), ("--seed", seed), ("--sigreg", sigreg),
                        ("--out", out), ("--threads", threads)):
        if value is not None:
            args += [flag, os.fspath(value) if flag == "--out" else value]
    for key, value in (set or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        args += ["--set", f"{key}={value}"]
    if not progress:
        args.append("--quiet")
    return Run(_cli(args))


def resume(dir: PathLike, *, threads: Optional[int] = None, progress: bool = True) -> Run:
    """`isorl train --resume DIR`: continues the run from its newest checkpoint."""
    args: list = ["train", "--resume", os.fspath(dir)]
    if threads is not None:
        args += ["--threads", threads]
    if not progress:
        args.append("--quiet")
    return Run(_cli(args))


def evaluate(
    dir: PathLike,
    *,
    episodes: int = 10,
    checkpoint: Optional[PathLike] = None,
    seed: int = 0,
    max_steps: Optional[int] = None,
    threads: Optional[int] = None,
) -> dict:
    """`isorl eval DIR --json` as a function: the greedy policy of the run's newest checkpoint
    (or `checkpoint`) over `episodes` episodes; the same dict as the command line's JSON."""
    args: list = [os.fspath(dir), "--episodes", episodes, "--seed", seed]
    if checkpoint is not None:
        args += ["--checkpoint", os.fspath(checkpoint)]
    if max_steps is not None:
        args += ["--max-steps", max_steps]
    if threads is not None:
        args += ["--threads", threads]
    kind, text, message = _isorl.evaluate_json([str(a) for a in args])
    if kind != "ok":
        _raise(kind, message)
    return json.loads(text)
