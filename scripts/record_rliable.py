#!/usr/bin/env python3
"""Records rliable 1.2.0's aggregate statistics on fixed score matrices, for isorl's study
report tests (crates/lab/tests/fixtures/rliable-1.2.0.json).

rliable (Agarwal et al. 2021, PyPI `rliable`) is the reference implementation of IQM, mean,
median and optimality gap with stratified-bootstrap confidence intervals, of the
probability of improvement, of performance profiles (`create_performance_profile`, score
distributions with bands) and of IQM-over-steps curves (`get_interval_estimates` of a
per-step IQM on a runs × tasks × steps array). Run it once in a throwaway virtual environment:

    python3 -m venv /tmp/rl && /tmp/rl/bin/pip install rliable==1.2.0 "pandas<3"
    /tmp/rl/bin/python scripts/record_rliable.py

The matrices are drawn here from NumPy's seeded generator and stored with the results, so the
Rust test needs neither NumPy nor rliable.
"""
import json
import pathlib

import numpy as np
from rliable import library as rly
from rliable import metrics

REPS = 5000


def aggregates(x):
    return np.array(
        [
            metrics.aggregate_iqm(x),
            metrics.aggregate_mean(x),
            metrics.aggregate_median(x),
            metrics.aggregate_optimality_gap(x),
        ]
    )


def main():
    rng = np.random.default_rng(20261217)
    cases = []
    for name, (runs, tasks), kind in [
        ("5x5-gamma", (5, 5), "gamma"),
        ("10x3-normal", (10, 3), "normal"),
        ("3x57-gamma", (3, 57), "gamma"),
        ("7x4-ties", (7, 4), "ties"),
    ]:
        def draw():
            if kind == "gamma":
                return rng.gamma(2.0, 0.4, size=(runs, tasks))
            if kind == "normal":
                return rng.normal(0.5, 0.3, size=(runs, tasks))
            return rng.integers(0, 4, size=(runs, tasks)).astype(float) / 3.0

        x, y = draw(), draw()
        np.random.seed(0)  # rliable's bootstrap draws from NumPy's global generator
        point, cis = rly.get_interval_estimates({"x": x}, aggregates, reps=REPS)
        poi, poi_cis = rly.get_interval_estimates(
            {"x,y": (x, y)}, metrics.probability_of_improvement, reps=REPS
        )
        taus = np.linspace(-0.25, 1.75, 9)
        profile, profile_cis = rly.create_performance_profile({"x": x}, taus, reps=REPS)
        cases.append(
            {
                "name": name,
                "x": x.tolist(),
                "y": y.tolist(),
                "iqm": float(point["x"][0]),
                "mean": float(point["x"][1]),
                "median": float(point["x"][2]),
                "optimality_gap": float(point["x"][3]),
                # [low, high] of each, in the same order.
                "ci": cis["x"].T.tolist(),
                "probability_of_improvement": float(np.ravel(poi["x,y"])[0]),
                "probability_of_improvement_ci": np.ravel(poi_cis["x,y"]).tolist(),
                "profile_taus": taus.tolist(),
                "profile": profile["x"].tolist(),
                # [low, high] at each τ.
                "profile_ci": profile_cis["x"].T.tolist(),
            }
        )
    # IQM over steps: runs × tasks × steps, the IQM at every step from the same resamples.
    curve = rng.gamma(2.0, 0.4, size=(6, 4, 7)) + np.linspace(0.0, 1.0, 7)
    np.random.seed(0)
    iqm_point, iqm_cis = rly.get_interval_estimates(
        {"x": curve},
        lambda s: np.array([metrics.aggregate_iqm(s[..., k]) for k in range(s.shape[-1])]),
        reps=REPS,
    )
    out = {
        "source": "rliable 1.2.0 (PyPI), scripts/record_rliable.py",
        "reps": REPS,
        "confidence": 0.95,
        "cases": cases,
        "iqm_curve": {
            # [runs][tasks][steps]
            "x": curve.tolist(),
            "iqm": iqm_point["x"].tolist(),
            "ci": iqm_cis["x"].T.tolist(),
        },
    }
    path = pathlib.Path(__file__).resolve().parent.parent / "crates/lab/tests/fixtures/rliable-1.2.0.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
