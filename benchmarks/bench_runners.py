"""Wall time of one pool experiment on the sequential runner and on a Dask LocalCluster.

Each row is a full ``geoal run`` in a fresh process (Prefect's temporary API, a fresh sqlite
store in a temporary folder), so start-up is included. Rows with the same ``torch_threads`` must
give identical results; the last column checks it against the first such row.

Run: .venv/bin/python benchmarks/bench_runners.py [CONFIG]   (default configs/toy-quick.yaml)
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROWS = [  # (label, extra arguments)
    ("sequential, torch_threads 1", ["--set", "torch_threads=1"]),
    ("sequential, torch_threads 2", ["--set", "torch_threads=2"]),
    ("dask 2 workers × 1 thread", ["--set", "torch_threads=1", "--runner", "dask", "--workers", "2"]),
]


def run(config: str, extra: list[str]) -> tuple[float, pd.DataFrame]:
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "CI": "true", "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/mlflow.db",
               "GEOAL_OUTPUTS": f"{tmp}/out"}
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "geoal.cli", "run", config, *extra], env=env,
                       check=True, capture_output=True)
        seconds = time.perf_counter() - t0
        rounds = pd.read_csv(next(Path(tmp, "out").glob("*/*/rounds.csv")))
    cols = ["strategy", "seed", "round", "test_recon_error", "tau", "alpha"]
    return seconds, rounds.sort_values(cols[:3]).reset_index(drop=True)[cols]


if __name__ == "__main__":
    config = sys.argv[1] if len(sys.argv) > 1 else "configs/toy-quick.yaml"
    print(f"{config} on {len(os.sched_getaffinity(0))} cores\n")
    print("| runner | wall time (s) | same results as the first row with these threads |")
    print("|---|---|---|")
    first: dict[str, pd.DataFrame] = {}
    for label, extra in ROWS:
        seconds, rounds = run(config, extra)
        threads = extra[extra.index("--set") + 1]
        same = first.setdefault(threads, rounds).equals(rounds)
        print(f"| {label} | {seconds:.0f} | {'yes' if same else 'NO'} |", flush=True)
