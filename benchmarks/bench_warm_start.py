"""Retraining from scratch (the paper's protocol, configs/toy.yaml) against the warm start (the
paper's future work, configs/toy-warm.yaml), paired by strategy and seed.

Reads two finished runs' folders (their rounds.csv and run wall times) and prints, per
strategy: final error and AUC of each protocol, the paired ratio warm / scratch (geometric mean
over seeds, seeds where warm is lower), each protocol's comparison against random (AUC and final
ratios with their paired-test p), and the training time.

Run: .venv/bin/python benchmarks/bench_warm_start.py outputs/toy/<run id> outputs/toy-warm/<run id>
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from geoal import report


def ratio_p(lanes: pd.DataFrame, a: str, b: str, column: str) -> tuple[float, float]:
    """Geometric-mean ratio a / b over the seeds both ran, and the paired t-test's p of the log
    ratio against 0 (docs/reports/toy.md's test)."""
    wide = lanes.pivot(index="seed", columns="strategy", values=column)[[a, b]].dropna()
    logr = np.log(wide[a] / wide[b])
    return float(np.exp(logr.mean())), float(stats.ttest_1samp(logr, 0.0).pvalue)


def main() -> None:
    scratch_dir, warm_dir = (Path(a) for a in sys.argv[1:3])
    rounds = {k: pd.read_csv(d / "rounds.csv") for k, d in (("scratch", scratch_dir), ("warm", warm_dir))}
    summary = {k: report.lane_summary(r) for k, r in rounds.items()}
    print("| strategy | final scratch | final warm | AUC scratch | AUC warm | AUC warm / scratch "
          "(seeds lower) | AUC / random: scratch (p) | warm (p) | final / random: scratch (p) "
          "| warm (p) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for strategy in summary["scratch"]["strategy"].unique():
        row = [strategy]
        s = summary["scratch"].query("strategy == @strategy").set_index("seed")
        w = summary["warm"].query("strategy == @strategy").set_index("seed")
        seeds = s.index.intersection(w.index)
        row += [f"{s.loc[seeds, 'final'].mean():.3f}", f"{w.loc[seeds, 'final'].mean():.3f}",
                f"{s.loc[seeds, 'auc'].mean():.3f}", f"{w.loc[seeds, 'auc'].mean():.3f}"]
        log = np.log(w.loc[seeds, "auc"] / s.loc[seeds, "auc"])
        row.append(f"{np.exp(log.mean()):.3f} ({int((log < 0).sum())}/{len(seeds)})")
        for column in ("auc", "final"):
            for k in ("scratch", "warm"):
                if strategy == "random":
                    row.append("1")
                    continue
                ratio, p = ratio_p(summary[k], strategy, "random", column)
                row.append(f"{ratio:.3f} ({p:.2g})")
        print("| " + " | ".join(row) + " |")
    print()
    for k, r in rounds.items():
        trained = r[r["round"] > 0]["train_seconds"].sum() + r[r["round"] == 0].drop_duplicates("seed")["train_seconds"].sum()
        print(f"{k}: {trained / 60:.1f} min of training over {len(r[r['round'] > 0]) + r['seed'].nunique()} trainings")
    s = summary["scratch"].set_index(["strategy", "seed"])["auc"]
    w = summary["warm"].set_index(["strategy", "seed"])["auc"]
    both = s.index.intersection(w.index)
    t = stats.ttest_1samp(np.log(w[both] / s[both]), 0.0)
    print(f"all lanes: AUC warm / scratch {np.exp(np.log(w[both] / s[both]).mean()):.3f}, p = {t.pvalue:.2g}")


if __name__ == "__main__":
    main()
