"""One table of stream runs under each decision rule: per config, rule and seed, whether the
paper's before- and after-patterns hold, the retrainings, the demonstrations asked for and the
wall time, and the count per config and rule.

    .venv/bin/python benchmarks/stream_seeds.py RUN_ID [RUN_ID ...]

Pendulum and Panda runs may be mixed; each is judged by its own criteria
(`pendulum_seeds.summary`, `panda_seeds.summary`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
import panda_seeds  # noqa: E402
import pendulum_seeds  # noqa: E402
from common import run_rounds  # noqa: E402

COLUMNS = ["config", "warm-up steps", "steps scale", "warm start", "rule", "seed", "before ok", "after ok", "retrainings", "demos",
           "stopped itself", "wall s"]


def row(run_id: str) -> dict:
    cfg, rounds = run_rounds(run_id, "stream_seeds")
    kind = cfg.get("data", {}).get("kind")
    out = (pendulum_seeds if kind == "pendulum" else panda_seeds).summary(run_id)
    out["demos"] = int(rounds.iloc[-1]["n_demonstrations"])
    out["warm-up steps"] = cfg.get("train", {}).get("warmup_steps")
    out["steps scale"] = cfg.get("train", {}).get("steps_scale", "fixed")
    warm = cfg.get("stream", {}).get("warm_start", False)
    out["warm start"] = cfg.get("train", {}).get("warm_phases", "rbf") if warm else "no"
    return {k: out.get(k) for k in COLUMNS}


def main(run_ids: list[str]) -> None:
    from geoal.report import markdown

    table = pd.DataFrame([row(r) for r in run_ids])
    print(markdown(table, digits=3))
    counts = table.groupby(["config", "warm-up steps", "steps scale", "warm start", "rule"], sort=False).agg(
        seeds=("seed", "size"), before=("before ok", "sum"), after=("after ok", "sum"))
    print()
    print(markdown(counts.reset_index(), digits=3))


if __name__ == "__main__":
    main(sys.argv[1:])
