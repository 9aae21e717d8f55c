"""bf16-mixed against float32 training, seed for seed: the numerics bf16 gives where the
hardware has it, against float32's.

For each seed: configs/toy.yaml's round-0 training (600 + 600 steps, batch 150, K = 5) in each
precision, then α calibration and τ as the flows do (`geoal.fit.fit`; the geometry is float64
in both), and the test error. Prints the per-seed table and, per quantity, the paired mean
relative difference bf16 / float32 − 1 with its spread across seeds (the seed-to-seed spread of
float32 itself is the scale it should be judged against), and the training time ratio.

Run: .venv/bin/python benchmarks/bench_precision.py [N_SEEDS]   (default 6)
"""

from __future__ import annotations

import statistics
import sys

import torch

from geoal import settings
from geoal.config_loader import load_config
from geoal.data import make_toy
from geoal.fit import fit
from geoal.model import reconstruction_error

KEYS = ("train_neg_bound", "test_error", "alpha", "tau", "train_seconds")


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    torch.set_num_threads(2)
    rows = {p: [] for p in ("32-true", "bf16-mixed")}
    for precision in rows:
        cfg = load_config(settings.PROJECT_ROOT / "configs" / "toy.yaml",
                          [f"train.precision={precision}"])
        d = cfg.data
        ds = make_toy(d.n_train, d.n_test, d.n_pool, d.noise, d.seed)
        x, test = torch.as_tensor(ds.train), torch.as_tensor(ds.test)
        for seed in range(n):
            result = fit(cfg, x, seed)
            rows[precision].append({**result.record(),
                                    "test_error": reconstruction_error(result.model, test)})
            print(precision, seed, {k: round(rows[precision][-1][k], 4) for k in KEYS},
                  file=sys.stderr, flush=True)
    print(f"configs/toy.yaml round-0 trainings, seeds 0..{n - 1}, 2 threads, cpu\n")
    print("| seed | " + " | ".join(f"{k} fp32 | {k} bf16" for k in KEYS) + " |")
    print("|---" * (1 + 2 * len(KEYS)) + "|")
    for seed in range(n):
        a, b = rows["32-true"][seed], rows["bf16-mixed"][seed]
        print(f"| {seed} | " + " | ".join(f"{a[k]:.4g} | {b[k]:.4g}" for k in KEYS) + " |")
    print("\n| quantity | mean bf16/fp32 − 1 | std over seeds | fp32's own spread (std / mean) |")
    print("|---|---|---|---|")
    for k in KEYS:
        rel = [b[k] / a[k] - 1 for a, b in zip(rows["32-true"], rows["bf16-mixed"], strict=True)]
        own = [a[k] for a in rows["32-true"]]
        print(f"| {k} | {statistics.mean(rel):+.3f} | {statistics.stdev(rel):.3f} | "
              f"{statistics.stdev(own) / abs(statistics.mean(own)):.3f} |")


if __name__ == "__main__":
    main()
