"""Shared helpers: the isorl binary the command-line comparisons run."""

import os
import pathlib
import shutil

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def isorl_bin() -> str:
    """`$ISORL_BIN`, else the workspace's release build, else `isorl` on the PATH."""
    for candidate in (os.environ.get("ISORL_BIN"), ROOT / "target" / "release" / "isorl"):
        if candidate and pathlib.Path(candidate).is_file():
            return str(candidate)
    found = shutil.which("isorl")
    if found is None:
        pytest.fail("no isorl binary: build it (cargo build --release) or set ISORL_BIN")
    return found
