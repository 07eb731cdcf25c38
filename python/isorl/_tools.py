"""SIGReg and the collapse diagnostics (docs/algorithms.md §1, §3) on NumPy arrays.

Each takes `z`, an `(n, d)` array of float32 or float64 (one embedding per row), and the
options of `isorl diagnose`; the numbers are the command line's for the same values and
options (computed in float64, with the SIGReg directions of step 0 of `seed`).
"""

from __future__ import annotations

import json

import numpy as np

from . import _isorl

__all__ = ["diagnose", "sigreg", "sigreg_grad"]


def _matrix(z) -> np.ndarray:
    a = np.asarray(z)
    if a.ndim != 2:
        raise ValueError(f"z must be a 2-D array (n, d), one embedding per row; got shape {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"z must hold real numbers; got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.float64)


def _options(slices, points, t_max, target, parts, flavour, seed):
    for name, v in (("slices", slices), ("points", points), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name} {v!r}: a non-negative int")
    return (int(slices), int(points), float(t_max), str(target), str(parts), str(flavour), int(seed))


def sigreg_grad(
    z,
    *,
    slices: int = 16,
    points: int = 8,
    t_max: float = 5.0,
    target: str = "gaussian",
    parts: str = "both",
    flavour: str = "paper",
    seed: int = 0,
):
    """SIGReg of `z` and its gradient with respect to `z`: `(value, grad)`, `grad` of `z`'s
    shape in float64.

    `target`: gaussian, laplace or logistic; `parts`: both, real or imaginary; `flavour`: paper,
    or lejepa (Epps–Pulley weights, an odd `points`).
    """
    value, grad = _isorl.sigreg_grad(
        _matrix(z), *_options(slices, points, t_max, target, parts, flavour, seed)
    )
    return float(value), grad


def sigreg(
    z,
    *,
    slices: int = 16,
    points: int = 8,
    t_max: float = 5.0,
    target: str = "gaussian",
    parts: str = "both",
    flavour: str = "paper",
    seed: int = 0,
) -> float:
    """SIGReg of `z`: the same number as `isorl diagnose --json`'s `sigreg` for the same values
    and options."""
    return sigreg_grad(
        z, slices=slices, points=points, t_max=t_max, target=target, parts=parts,
        flavour=flavour, seed=seed,
    )[0]


def diagnose(
    z,
    *,
    slices: int = 16,
    points: int = 8,
    t_max: float = 5.0,
    target: str = "gaussian",
    parts: str = "both",
    flavour: str = "paper",
    seed: int = 0,
) -> dict:
    """Every diagnostic of `z` — SIGReg and its parts, the ranks, the spectrum, the moments —
    with exactly the keys and values of `isorl diagnose --json`."""
    text = _isorl.diagnose_json(
        _matrix(z), *_options(slices, points, t_max, target, parts, flavour, seed)
    )
    return json.loads(text)
