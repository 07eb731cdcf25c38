"""SIGReg and the diagnostics on NumPy arrays, against the command line."""

import json
import subprocess

import numpy as np
import pytest

import isorl


def cli_diagnose(isorl_bin, path, *args):
    out = subprocess.run(
        [isorl_bin, "diagnose", str(path), "--json", *args],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_diagnose_and_sigreg_equal_the_command_line(tmp_path, isorl_bin, dtype):
    rng = np.random.default_rng(0)
    z = (rng.standard_normal((200, 12)) @ rng.standard_normal((12, 12))).astype(dtype)
    path = tmp_path / "z.npy"
    np.save(path, z)
    for options, args in [
        ({}, []),
        (dict(slices=32, points=5, t_max=3.0, target="laplace", parts="real", seed=7),
         ["--slices", "32", "--points", "5", "--t-max", "3", "--target", "laplace",
          "--parts", "real", "--seed", "7"]),
        (dict(points=9, flavour="lejepa"), ["--points", "9", "--flavour", "lejepa"]),
    ]:
        cli = cli_diagnose(isorl_bin, path, *args)
        # The same keys and the same values, to the bit (the module runs faer sequentially,
        # as the binary does).
        assert isorl.diagnose(z, **options) == cli
        assert isorl.sigreg(z, **options) == cli["sigreg"]


def test_sigreg_grad_matches_central_differences():
    rng = np.random.default_rng(3)
    z = rng.standard_normal((24, 5)) * 0.7 + 0.3
    value, grad = isorl.sigreg_grad(z, slices=8, seed=2)
    assert grad.shape == z.shape and grad.dtype == np.float64
    assert value == isorl.sigreg(z, slices=8, seed=2)
    h = 1e-6
    for i, j in [(0, 0), (5, 3), (23, 4), (11, 1)]:
        up, down = z.copy(), z.copy()
        up[i, j] += h
        down[i, j] -= h
        numeric = (isorl.sigreg(up, slices=8, seed=2) - isorl.sigreg(down, slices=8, seed=2)) / (2 * h)
        assert abs(numeric - grad[i, j]) <= 1e-6 + 1e-5 * abs(grad[i, j]), (i, j, numeric, grad[i, j])


def test_bad_arrays_and_options_raise_value_errors_with_the_messages():
    z = np.ones((4, 3))
    with pytest.raises(ValueError, match="2-D"):
        isorl.sigreg(np.ones(3))
    with pytest.raises(ValueError, match="unknown target 'cauchy'"):
        isorl.sigreg(z, target="cauchy")
    with pytest.raises(ValueError, match="slices"):
        isorl.sigreg(z, slices=0)
    bad = z.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="row 2"):
        isorl.diagnose(bad)
    with pytest.raises(ValueError, match="real numbers"):
        isorl.sigreg(np.array([["a", "b"]]))
