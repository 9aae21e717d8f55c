"""Round 0 of a stream config on several seeds, under config overrides: every rule's ratio and
the oracle's figures per pair, without the loop (one training and the round's decisions per
seed) — to compare training recipes on the before-pattern quickly.

    .venv/bin/python benchmarks/round_zero.py configs/pendulum-quick.yaml --seeds 0 1 2 3 4 \
        [--set KEY=VALUE ...]

Prints one line per seed and pair, then whether each seed shows the before-pattern under each
rule (the pendulum: only A2A3 and A4A1 above 1, A1A2 and A3A4 at most 10° per frame).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import pendulum_seeds  # noqa: E402
from common import round_zero_fit  # noqa: E402

from geoal.decision import BUILTIN  # noqa: E402
from geoal.stream import round_decisions, trajectories  # noqa: E402


def seed_rows(config: str, seed: int, sets: list[str]) -> list[dict]:
    t0 = time.perf_counter()
    cfg, exp, x0, result = round_zero_fit(config, seed, sets)
    x = torch.as_tensor(x0, dtype=torch.float32)
    decisions = round_decisions(result, cfg.stream, seed, 0, len(x), x)
    trajs = trajectories(result, exp.oracle, cfg.stream, decisions)
    seconds = time.perf_counter() - t0
    return [{"seed": seed, "pair": t.name, **t.ratios, **t.metrics, "seconds": seconds} for t in trajs]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("config")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--set", dest="sets", action="append", default=[])
    args = parser.parse_args()
    ok = {rule: 0 for rule in BUILTIN}
    for seed in args.seeds:
        rows = seed_rows(args.config, seed, args.sets)
        for row in rows:
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}),
                  flush=True)
        for rule in BUILTIN:
            flat = {f"{k}_{r['pair']}": v for r in rows for k, v in r.items()}
            flat |= {f"ratio_{r['pair']}": r[rule] for r in rows}
            ok[rule] += pendulum_seeds.before_ok(flat)
    print(f"before-pattern ({' '.join(args.sets) or 'as configured'}): "
          + ", ".join(f"{rule} {n}/{len(args.seeds)}" for rule, n in ok.items()), flush=True)


if __name__ == "__main__":
    main()
