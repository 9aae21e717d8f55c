"""Per-seed table of pendulum stream runs: before (round 0) and after (last round) the deciding
rule's ratio (max MF / τ for the paper's ``mf``) and the largest decoded angle jump per pair,
the fold measure, demonstrations, rounds, and whether each run shows the paper's pattern.

    .venv/bin/python benchmarks/pendulum_seeds.py RUN_ID [RUN_ID ...]

Each RUN_ID is a parent run of `geoal run configs/pendulum*.yaml` in the MLflow store of
``MLFLOW_TRACKING_URI`` (default: the project's), with its folder under ``GEOAL_OUTPUTS``.

The pattern (the paper's Figs. pendulum_*): *before* — only the gap-crossing pairs
A2A3 and A4A1 exceed their threshold, and the pairs inside a range (A1A2, A3A4) are below it
with angle jumps ≤ 10° per frame; *after* — all four pairs below it and ≤ 10°, and the loop
stopped by itself.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from common import ratio_key, rule_of, run_rounds, seed_main, verdict  # noqa: E402

PAIRS = ("A1A2", "A2A3", "A3A4", "A4A1")
GAPS = ("A2A3", "A4A1")
SMOOTH_DEG = 10.0


def cell(row: pd.Series, pair: str) -> str:
    return f"{row[ratio_key(row, pair)]:.2f} ({row[f'max_angle_jump_{pair}']:.0f}°)"


def before_ok(row: pd.Series) -> bool:
    """Only the gap pairs above the threshold; the within-range pairs below it and smooth."""
    return all((row[ratio_key(row, p)] > 1) == (p in GAPS) for p in PAIRS) and all(
        row[f"max_angle_jump_{p}"] <= SMOOTH_DEG for p in PAIRS if p not in GAPS)


def after_ok(row: pd.Series) -> bool:
    """Every pair at most at the threshold and smooth."""
    return all(row[ratio_key(row, p)] <= 1 and row[f"max_angle_jump_{p}"] <= SMOOTH_DEG
               for p in PAIRS)


def summary(run_id: str) -> dict:
    cfg, rounds = run_rounds(run_id, "pendulum_seeds")
    first, last = rounds.iloc[0], rounds.iloc[-1]
    stopped = int(last["n_exceeding"]) == 0  # nothing left above τ: the loop ended by itself
    return {
        "config": cfg.get("name", "?"), "rule": rule_of(cfg), "seed": cfg.get("seed", "?"),
        **{f"before {p}": cell(first, p) for p in PAIRS},
        **{f"after {p}": cell(last, p) for p in PAIRS},
        "fold before/after": f"{first['fold_share']:.4f} / {last['fold_share']:.4f}",
        "demos": int(last["n_demonstrations"]),
        **verdict(run_id, rounds, before_ok(first), bool(after_ok(last) and stopped), stopped),
    }


if __name__ == "__main__":
    seed_main(summary)
