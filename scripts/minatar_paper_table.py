#!/usr/bin/env python3
"""Per-run table of a committed paper-agent study (docs/results/README.md § 2).

Reads each finished cell's summary.json and metrics.csv under STUDY/runs/<method>/<game>/s<seed>
and prints one Markdown row per run: return and greedy-eval AUCs, the final greedy return, the
means over the log points of SIGReg, feature rank and dormant trunk units, and the encoder
Hessian's condition number at the log points that measured it. Standard library only.

    python3 scripts/minatar_paper_table.py docs/results/study-minatar-paper
"""
import csv
import json
import math
import sys
from pathlib import Path

METHODS = ["shallow", "deep", "deep-sigreg-1", "deep-sigreg-0.2"]


def mean(values):
    values = [v for v in values if math.isfinite(v)]
    return sum(values) / len(values) if values else float("nan")


def column(rows, name):
    return [float(r[name]) if r.get(name) not in (None, "") else float("nan") for r in rows]


def fmt(v, digits):
    return "–" if not math.isfinite(v) else f"{v:.{digits}f}"


def main(study):
    runs = Path(study) / "runs"
    games = sorted({p.name for m in runs.iterdir() for p in m.iterdir()})
    print("| Game | Method | seed | return AUC | greedy-eval AUC | final greedy (20 ep.) | SIGReg "
          "| feature rank | dormant trunk % | encoder Hessian κ (log points 25, 50) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for game in games:
        for method in METHODS:
            for cell in sorted((runs / method / game).glob("s*")):
                summary = json.loads((cell / "summary.json").read_text())
                with open(cell / "metrics.csv") as f:
                    rows = list(csv.DictReader(f))
                kappa = [v for v in column(rows, "hessian_condition") if math.isfinite(v)]
                print(f"| {game} | {method} | {cell.name[1:]} | {summary['auc_return']:.2f} "
                      f"| {summary['auc_eval_return']:.2f} | {summary['final_eval_return']:.2f} "
                      f"| {fmt(mean(column(rows, 'sigreg')), 3)} "
                      f"| {fmt(mean(column(rows, 'feature_rank')), 1)} "
                      f"| {fmt(mean(column(rows, 'dormant_trunk_pct')), 1)} "
                      f"| {', '.join(f'{k:.3g}' for k in kappa) or '–'} |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
