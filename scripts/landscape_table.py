#!/usr/bin/env python3
"""The paper's loss-landscape table from a `minatar-landscape` study folder.

For each game and method: the TD loss's Hessian condition number κ = |λ_max| / max(|λ_min|,
1e-3), λ_max and the trace, each averaged over the run's log points (before the update) and
then over seeds; and the ratio κ_baseline / κ_SIGReg of those averages (the paper's table),
beside the geometric-mean ratio (κ spans orders of magnitude). Standard library only.

    python3 scripts/landscape_table.py STUDY_DIR [--baseline pqn] [--method pqn-sigreg] > table.md
"""
import argparse
import csv
import math
import pathlib
import statistics


def column(rows, name):
    out = []
    for r in rows:
        v = r.get(name, "")
        if v not in ("", None):
            x = float(v)
            if math.isfinite(x):
                out.append(x)
    return out


def run_means(run_dir):
    rows = list(csv.DictReader(open(run_dir / "metrics.csv")))
    res = {}
    for key in ["hessian_condition", "hessian_lambda_max", "hessian_lambda_min", "hessian_trace",
                "hessian_condition_after", "feature_rank", "episodic_return"]:
        v = column(rows, key)
        res[key] = statistics.fmean(v) if v else float("nan")
        if key == "hessian_condition":
            res["log_kappa"] = statistics.fmean(math.log10(x) for x in v) if v else float("nan")
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=pathlib.Path)
    ap.add_argument("--baseline", default="pqn")
    ap.add_argument("--method", default="pqn-sigreg")
    a = ap.parse_args()
    runs = a.study / "runs"
    games = sorted({p.name for m in runs.iterdir() for p in m.iterdir()})
    print(f"| Game | method | seeds | return AUC | feature rank | λ_max | λ_min | trace | κ | "
          f"log10 κ |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    ratios = []
    for g in games:
        agg = {}
        for m in [a.baseline, a.method]:
            seeds = sorted((runs / m / g).glob("s*"))
            means = [run_means(s) for s in seeds if (s / "summary.json").exists()]
            if not means:
                continue
            agg[m] = {k: statistics.fmean(x[k] for x in means) for k in means[0]}
            r = agg[m]
            print(f"| {g} | {m} | {len(means)} | {r['episodic_return']:.2f} | "
                  f"{r['feature_rank']:.1f} | {r['hessian_lambda_max']:.3g} | "
                  f"{r['hessian_lambda_min']:.3g} | {r['hessian_trace']:.3g} | "
                  f"{r['hessian_condition']:.3g} | {r['log_kappa']:.2f} |")
        if len(agg) == 2:
            b, s = agg[a.baseline], agg[a.method]
            ratios.append((g, b["hessian_condition"] / s["hessian_condition"],
                           10 ** (b["log_kappa"] - s["log_kappa"]),
                           b["hessian_lambda_max"] / s["hessian_lambda_max"],
                           b["hessian_trace"] / s["hessian_trace"]))
    print()
    print(f"| Game | κ_{a.baseline} / κ_{a.method} (means) | geometric-mean ratio | "
          f"λ_max ratio | trace ratio |")
    print("|---|---|---|---|---|")
    for g, r1, r2, r3, r4 in ratios:
        print(f"| {g} | {r1:.2f} | {r2:.2f} | {r3:.2f} | {r4:.2f} |")


if __name__ == "__main__":
    main()
