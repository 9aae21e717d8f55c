"""`geoal compare` under load: a store of 200 finished parent runs × 25 lanes × 8 rounds.

The store is built once (≈ 1–2 min) under outputs/bench/compare/ through geoal's own Tracker —
parents with their config, lanes tagged strategy and seed, every round's metrics at step = round,
each lane's `CURVES` tag — and reused. Then, in one run:

    geoal compare             the command, in a fresh process (Python start-up included)
    child_histories (tag)     the in-process read it makes: two searches
    child_histories (history) the same read from the metric histories (a call per lane and key:
                              what compare did before the tag), the baseline

and checks that both reads give the same table. Target: the command under 10 s.

Run: .venv/bin/python benchmarks/bench_compare.py [--parents 200]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np
import pandas as pd
from mlflow.entities import Metric

from geoal import report, settings
from geoal.tracking import Tracker

NAME = "bench-compare"
STRATEGIES = ("mf", "max_entropy", "random", "mf_diverse", "uncertainty")
SEEDS = range(5)
ROUNDS = 8
KEYS = ("test_recon_error", "test_recon_error_gap", "test_recon_error_dense",
        "test_recon_error_edge", "tau", "alpha", "n_train")


def build(uri: str, parents: int) -> None:
    """The store: ``parents`` finished parent runs of lanes with seeded random curves."""
    tracker = Tracker(NAME, uri)
    rng = np.random.default_rng(0)
    for p in range(parents):
        parent = tracker.start_parent(f"{NAME}-{p}", {"name": NAME, "run": p},
                                      tags={"config_digest": f"digest{p % 4}"})
        for strategy in STRATEGIES:
            for seed in SEEDS:
                child = tracker.start_child(parent, f"{strategy}-seed{seed}",
                                            {"strategy": strategy, "seed": seed})
                curve = np.cumprod(rng.uniform(0.85, 1.0, (ROUNDS, len(KEYS))), axis=0)
                rows = pd.DataFrame(curve, columns=list(KEYS)).assign(round=range(ROUNDS))
                now = int(time.time() * 1000)
                tracker.client.log_batch(child, metrics=[
                    Metric(k, float(rows.at[r, k]), now, r) for r in range(ROUNDS) for k in KEYS])
                tracker.log_curves(child, rows, report.ERROR)
                tracker.end(child)
        tracker.end(parent)
        if (p + 1) % 20 == 0:
            print(f"  built {p + 1}/{parents} parent runs", flush=True)


class _HistoryTracker(Tracker):
    """The read without the tag: a metric-history call per lane and key (the baseline)."""

    def _curves(self, run, prefix):
        keys = [k for k in run.data.metrics if k.startswith(prefix)]
        return (pd.DataFrame({k: dict(self.metric_history(run.info.run_id, k)) for k in keys})
                .rename_axis("step").reset_index())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--parents", type=int, default=200)
    args = parser.parse_args()
    folder = settings.OUTPUTS_DIR / "bench" / f"compare-{args.parents}"
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    if not (folder / "built").exists():
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "mlflow.db").unlink(missing_ok=True)
        print(f"building {args.parents} parents × {len(STRATEGIES) * len(SEEDS)} lanes × "
              f"{ROUNDS} rounds in {folder} …", flush=True)
        t = time.perf_counter()
        build(uri, args.parents)
        (folder / "built").write_text(f"{time.perf_counter() - t:.0f} s\n")

    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "geoal.cli", "compare", NAME], env=env,
                          capture_output=True, text=True, check=True)
    command = time.perf_counter() - t
    tags = ("strategy", "seed")
    t = time.perf_counter()
    fast = Tracker(NAME, uri).child_histories(report.ERROR, tags)
    tag_read = time.perf_counter() - t
    t = time.perf_counter()
    slow = _HistoryTracker(NAME, uri).child_histories(report.ERROR, tags)
    history_read = time.perf_counter() - t
    key = ["parent_run_id", "strategy", "seed", "step"]
    same = fast.sort_values(key, ignore_index=True).equals(slow.sort_values(key, ignore_index=True))
    lanes = fast.groupby(["parent_run_id", "strategy", "seed"]).ngroups
    print(done.stdout.strip().splitlines()[0])
    print(f"\n{args.parents} parent runs, {lanes} lanes, {len(fast)} (lane, round) rows; "
          f"both reads equal: {same}\n")
    table = pd.DataFrame([
        {"what": "geoal compare (fresh process)", "seconds": command, "target": "< 10 s",
         "vs history read": command / history_read},
        {"what": "child_histories, CURVES tag", "seconds": tag_read, "target": "",
         "vs history read": tag_read / history_read},
        {"what": "child_histories, metric histories", "seconds": history_read, "target": "",
         "vs history read": 1.0},
    ])
    print(report.markdown(table, digits=3))


if __name__ == "__main__":
    main()
