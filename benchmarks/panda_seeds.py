"""Per-seed table of Panda stream runs: the executed geodesic before (round 0) and after (last
round) — the deciding rule's ratio (max MF / τ for the paper's ``mf``), contact steps, jerk, distance of the end effector to the demonstrations —
the naive interpolation, and whether each run shows the paper's pattern.

    .venv/bin/python benchmarks/panda_seeds.py RUN_ID [RUN_ID ...]

Each RUN_ID is a parent run of `geoal run configs/panda*.yaml --set seed=N` (the seed is the
training's and the demonstrator's) in the MLflow store of ``MLFLOW_TRACKING_URI`` (default: the
project's), with its folder under ``GEOAL_OUTPUTS``.

The pattern (the paper's Figs. franka_*): *before* — the ratio > 1 and the executed
geodesic touches the wall; *after* — the ratio ≤ 1 (the loop stopped by itself), no contact,
a lower jerk and a smaller distance to the demonstrations than before.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from common import ratio_key, rule_of, run_rounds, seed_main, verdict  # noqa: E402

PAIR = "A1A2"


def summary(run_id: str) -> dict:
    cfg, rounds = run_rounds(run_id, "panda_seeds")
    first, last = rounds.iloc[0], rounds.iloc[-1]

    def m(row: pd.Series, key: str) -> float:
        return float(row[f"{key}_{PAIR}"])

    stopped = int(last["n_exceeding"]) == 0
    ratio = ratio_key(first, PAIR).removesuffix(f"_{PAIR}")
    before_ok = m(first, ratio) > 1 and m(first, "contacts") > 0
    after_ok = (stopped and m(last, "contacts") == 0 and m(last, "jerk") < m(first, "jerk")
                and m(last, "dist_to_demos") < m(first, "dist_to_demos"))
    return {
        "config": cfg.get("name", "?"), "rule": rule_of(cfg), "seed": cfg.get("seed", "?"),
        "ratio before → after": f"{m(first, ratio):.2f} → {m(last, ratio):.2f}",
        "MF/τ before → after": f"{m(first, 'max_mf_over_tau'):.2f} → {m(last, 'max_mf_over_tau'):.2f}",
        "contact steps": f"{m(first, 'contacts'):.0f} → {m(last, 'contacts'):.0f}",
        "peak force (N)": f"{m(first, 'peak_force'):.0f} → {m(last, 'peak_force'):.0f}",
        "jerk (rad/s³)": f"{m(first, 'jerk'):.3g} → {m(last, 'jerk'):.3g}",
        "EE to demos (mm)": f"{1000 * m(first, 'dist_to_demos'):.0f} → {1000 * m(last, 'dist_to_demos'):.0f}",
        "duration (s)": f"{m(first, 'duration'):.1f} → {m(last, 'duration'):.1f}",
        "naive contacts": f"{float(first['naive_contacts']):.0f}",
        **verdict(run_id, rounds, before_ok, after_ok, stopped),
    }


if __name__ == "__main__":
    seed_main(summary)
