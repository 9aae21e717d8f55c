"""The whole pool flow against a plain hand-written PyTorch training loop.

Workload: configs/toy.yaml with seeds [0, 1] and one acquisition round — 12 trainings of
600 + 600 steps, batch 150, K = 5 (each seed's round-0 model and its five strategies' round-1
models; round 1 trains on n_train + k points).

Baseline, in this process: the plain loop a user would write for those 12 trainings — the same
IWAE module, ``DataLoader(TensorDataset, shuffle=True)``, ``torch.optim.Adam``, float32, the
same two phases (the K-means switch to the RBF head in between), ``torch_threads`` threads; no
Lightning, no compile, no evaluation, no tracking.

Rows: ``geoal run`` of the workload in a fresh process each (Prefect's temporary API, a fresh
sqlite MLflow store: start-up, calibration, acquisition, figures and tracking included), with
the precision and runner of the row. The ratio is the row's wall time over the baseline's,
measured in the same run.

Run: .venv/bin/python benchmarks/bench_pool_flow.py [--quick] [--rows 1 2]   (--quick: 200 + 200
steps; --rows: a subset of the geoal rows)
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import torch
from torch.utils.data import DataLoader, TensorDataset

from geoal import settings
from geoal.config_loader import load_config
from geoal.data import make_toy
from geoal.machine import cpu_model, resolve_precision
from geoal.model import IWAE

CONFIG = settings.PROJECT_ROOT / "configs" / "toy.yaml"
WORKLOAD = ["acquisition.seeds=[0, 1]", "acquisition.rounds=1"]
ROWS = [  # (label, extra --set items, extra CLI arguments)
    ("sequential, float32, 2 threads", ["train.precision=32-true", "torch_threads=2"], []),
    ("sequential, precision auto, 2 threads", ["torch_threads=2"], []),
    ("dask 2 workers × 1 thread, precision auto", ["torch_threads=1"],
     ["--runner", "dask", "--workers", "2"]),
]


def plain_training(cfg, x: torch.Tensor, seed: int) -> float:
    """One training as a user would hand-write it; returns the last batch's negative bound."""
    torch.manual_seed(seed)
    model = IWAE(cfg.model)
    with torch.no_grad():
        model.log_std_global.copy_((x.std(0).clamp(min=1e-3) * cfg.train.init_std_fraction).log())
    loss = torch.zeros(())
    for phase, steps in (("warmup", cfg.train.warmup_steps), ("rbf", cfg.train.rbf_steps)):
        if phase == "rbf":
            model.switch_to_rbf(x, seed=seed)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr)
        loader = DataLoader(TensorDataset(x), batch_size=cfg.train.batch_size, shuffle=True,
                            drop_last=True)
        step = 0
        while step < steps:
            for (xb,) in loader:
                loss = -model.bound(xb, cfg.train.n_importance).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                step += 1
                if step == steps:
                    break
    return float(loss.detach())


def baseline(overrides: list[str]) -> float:
    """Wall time of the 12 plain trainings, in seconds."""
    cfg = load_config(CONFIG, WORKLOAD + overrides)
    torch.set_num_threads(cfg.torch_threads or 2)
    d = cfg.data
    data = make_toy(d.n_train, d.n_test, d.n_pool, d.noise, d.seed)
    x, extra = torch.as_tensor(data.train), torch.as_tensor(data.pool)
    t0 = time.perf_counter()
    for seed in cfg.acquisition.seeds:
        plain_training(cfg, x, seed)  # round 0
        x1 = torch.cat([x, extra[: cfg.acquisition.k]])  # round 1: n_train + k points
        for _ in cfg.acquisition.strategies:
            plain_training(cfg, x1, seed)
    return time.perf_counter() - t0


def flow(overrides: list[str], args: list[str]) -> float:
    """Wall time of ``geoal run`` of the workload in a fresh process, in seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "CI": "true", "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/mlflow.db",
               "GEOAL_OUTPUTS": f"{tmp}/out", "PREFECT_HOME": f"{tmp}/prefect"}
        sets = [a for item in WORKLOAD + overrides for a in ("--set", item)]
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "geoal.cli", "run", str(CONFIG), *sets, *args],
                       env=env, check=True, capture_output=True)
        return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="200 + 200 steps per training")
    parser.add_argument("--rows", type=int, nargs="*", default=list(range(len(ROWS))),
                        help="which geoal rows to run (0-based; default all)")
    args = parser.parse_args()
    quick = ["train.warmup_steps=200", "train.rbf_steps=200"] if args.quick else []
    precision = resolve_precision(load_config(CONFIG, ["device=cpu"]))
    print(f"{CONFIG.name} seeds [0, 1], rounds 1 (12 trainings){' --quick' if quick else ''}; "
          f"{cpu_model()}, {len(os.sched_getaffinity(0))} cores, device cpu, precision auto = "
          f"{precision}\n")
    base = baseline(quick + ["torch_threads=2"])
    print("| run | wall time (s) | ratio to the plain loop | target |")
    print("|---|---|---|---|")
    print(f"| plain PyTorch loop, float32, 2 threads (baseline) | {base:.0f} | 1.00 | |", flush=True)
    for label, sets, extra in (ROWS[i] for i in args.rows):
        seconds = flow(quick + sets, extra)
        print(f"| geoal flow: {label} | {seconds:.0f} | {seconds / base:.2f} | ≤ 0.60 |", flush=True)


if __name__ == "__main__":
    main()
