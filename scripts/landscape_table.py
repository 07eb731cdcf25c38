#!/usr/bin/env python3
"""The condition-number tables of a `minatar-landscape` study folder (standard library only).

Two condition numbers, baseline against SIGReg, per game:
- the embedding covariance's (`condition_number`): the paper's tab:cond_avg, "the
  time-averaged ratio κ_baseline / κ_SIGReg" — here the ratio at each log point of runs of the
  same seed, averaged over the log points, then over seeds;
- the TD loss's Hessian's (`hessian_condition`, |λ_max| / max(|λ_min|, 1e-3)), the same way,
  beside the Hessian's λ_max and trace ratios (time-averaged alike).
Also the geometric mean of the per-point ratios, since κ spans orders of magnitude.

    python3 scripts/landscape_table.py STUDY_DIR [--pair pqn:pqn-sigreg ...] > table.md
"""
import argparse
import csv
import math
import pathlib
import statistics


def load(run_dir):
    rows = list(csv.DictReader(open(run_dir / "metrics.csv")))
    return {int(r["iteration"]): r for r in rows}


def value(row, key):
    v = row.get(key, "")
    if v in ("", None):
        return None
    x = float(v)
    return x if math.isfinite(x) and x > 0 else None


def ratios(base, other, key):
    """Per-log-point ratios base/other over the iterations both measured."""
    out = []
    for it, rb in base.items():
        ro = other.get(it)
        if ro is None:
            continue
        a, b = value(rb, key), value(ro, key)
        if a is not None and b is not None:
            out.append(a / b)
    return out


def mean_of(rows, key):
    v = [value(r, key) for r in rows.values()]
    v = [x for x in v if x is not None]
    return statistics.fmean(v) if v else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=pathlib.Path)
    ap.add_argument("--pair", action="append",
                    help="BASELINE:METHOD method names (default pqn:pqn-sigreg and, when "
                         "present, pqn-trunk-hessian:pqn-sigreg-trunk-hessian)")
    a = ap.parse_args()
    runs = a.study / "runs"
    pairs = a.pair or [p for p in ["pqn:pqn-sigreg",
                                   "pqn-trunk-hessian:pqn-sigreg-trunk-hessian"]
                       if all((runs / m).is_dir() for m in p.split(":"))]
    keys = [("condition_number", "embedding κ"), ("hessian_condition", "Hessian κ"),
            ("hessian_lambda_max", "Hessian λ_max"), ("hessian_trace", "Hessian trace")]
    print("Time-averaged ratios baseline / SIGReg (mean over log points of the per-point ratio, "
          "then over seeds; in brackets the geometric mean of the per-point ratios).\n")
    print("| Hessian over | Game | seeds | " + " | ".join(h for _, h in keys) + " |")
    print("|---|---|---|" + "---|" * len(keys))
    for pair in pairs:
        b_name, s_name = pair.split(":")
        group = "trunk" if "trunk" in b_name else "all"
        games = sorted(p.name for p in (runs / b_name).iterdir())
        for g in games:
            seeds = sorted(p.name for p in (runs / b_name / g).iterdir())
            cells = []
            used = 0
            per_key = {k: ([], []) for k, _ in keys}
            for s in seeds:
                bd, sd = runs / b_name / g / s, runs / s_name / g / s
                if not ((bd / "summary.json").exists() and (sd / "summary.json").exists()):
                    continue
                used += 1
                base, other = load(bd), load(sd)
                for k, _ in keys:
                    r = ratios(base, other, k)
                    if r:
                        per_key[k][0].append(statistics.fmean(r))
                        per_key[k][1].append(statistics.fmean(math.log10(x) for x in r))
            for k, _ in keys:
                arith, logs = per_key[k]
                if arith:
                    cells.append(f"{statistics.fmean(arith):.3g} [{10 ** statistics.fmean(logs):.3g}]")
                else:
                    cells.append("–")
            print(f"| {group} | {g} | {used} | " + " | ".join(cells) + " |")
    print("\nMeans over log points and seeds:\n")
    cols = [("episodic_return", "return AUC"), ("feature_rank", "feature rank"),
            ("condition_number", "embedding κ"), ("hessian_lambda_max", "λ_max"),
            ("hessian_lambda_min", "λ_min"), ("hessian_trace", "trace"),
            ("hessian_condition", "Hessian κ")]
    print("| Method | Game | " + " | ".join(h for _, h in cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for m in sorted(p.name for p in runs.iterdir()):
        for g in sorted(p.name for p in (runs / m).iterdir()):
            loaded = [load(d) for d in sorted((runs / m / g).iterdir())
                      if (d / "summary.json").exists()]
            if not loaded:
                continue
            cells = []
            for k, _ in cols:
                if k == "hessian_lambda_min":
                    v = [float(r[k]) for rows in loaded for r in rows.values() if r.get(k)]
                    cells.append(f"{statistics.fmean(v):.3g}" if v else "–")
                elif k == "episodic_return":
                    v = [float(r[k]) for rows in loaded for r in rows.values() if r.get(k)]
                    cells.append(f"{statistics.fmean(v):.2f}" if v else "–")
                else:
                    cells.append(f"{statistics.fmean(mean_of(rows, k) for rows in loaded):.3g}")
            print(f"| {m} | {g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
