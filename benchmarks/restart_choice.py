"""Which round-0 restart does each criterion keep? Per seed, round 0 of a stream config trained
from each restart's seed (as `geoal.stream.initial_fit` and ``train.restarts`` derive them):
its IWAE bound over the training data (what ``train.restarts`` keeps the highest of), its
errors on the data-labelled check pairs under the config's rule (what
``stream.initial_restarts`` keeps the fewest of), and the oracle's per-decision verdicts of
`in_distribution` (random in-range and gap pairs, which neither criterion sees).

    .venv/bin/python benchmarks/restart_choice.py configs/pendulum.yaml --seeds 4 8 9 \
        --restarts 3 [--set KEY=VALUE ...] [--csv OUT.csv]

Trains restarts × seeds models at the config's torch threads; nothing is saved.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
from in_distribution import round_rows  # noqa: E402

from geoal.config_loader import load_config  # noqa: E402
from geoal.experiments import experiment  # noqa: E402
from geoal.fit import fit  # noqa: E402
from geoal.model.training import training_bound  # noqa: E402
from geoal.report import markdown  # noqa: E402
from geoal.seeding import restart_seed  # noqa: E402
from geoal.stream import check_errors, initial_check_pairs  # noqa: E402


def seed_rows(config: str, seed: int, restarts: int, sets: list[str], n_in: int, n_gap: int,
              ) -> list[dict]:
    """One row per restart of ``seed``: the two criteria and the oracle's verdicts."""
    cfg = load_config(config, [*sets, f"seed={seed}"])
    torch.set_num_threads(cfg.torch_threads or torch.get_num_threads())
    exp = experiment(cfg)
    x0 = exp.initial_data()
    x = torch.as_tensor(x0, dtype=torch.float32)
    checks = initial_check_pairs(x, cfg.stream, seed)  # the pairs `initial_fit` draws
    rows = []
    for k in range(restarts):
        f = fit(cfg, x, restart_seed(seed, k), n_initial=len(x))
        table = pd.DataFrame(round_rows(cfg, exp, f, x0, x, 0, n_in, n_gap, label=f"{seed}/{k}"))
        inside, gap = table[table["kind"] == "in"], table[table["kind"] == "gap"]
        good = inside[~inside["bad"]]
        spec = cfg.stream.decision
        rule = spec if isinstance(spec, str) else str(spec["name"])  # a built-in rule's column
        rows.append({
            "seed": seed, "restart": k,
            "IWAE bound": training_bound(f.model, x, cfg.train.n_importance, seed),
            "check errors": f"{check_errors(f, cfg.stream, seed, x, checks)}/{len(checks.across)}",
            "in-range pairs bad": f"{int(inside['bad'].sum())}/{len(inside)}",
            f"`{rule}`: smooth flagged": f"{int((good[rule] > 1).sum())}/{len(good)}",
            f"`{rule}`: gaps flagged": f"{int((gap[rule] > 1).sum())}/{len(gap)}",
        })
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--restarts", type=int, default=3)
    parser.add_argument("--pairs", type=int, default=30)
    parser.add_argument("--gaps", type=int, default=15)
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--csv", type=Path)
    args = parser.parse_args(argv)
    table = pd.DataFrame([row for s in args.seeds for row in seed_rows(
        args.config, s, args.restarts, args.sets, args.pairs, args.gaps)])
    if args.csv:
        table.to_csv(args.csv, index=False)
    print(markdown(table, digits=4))


if __name__ == "__main__":
    main(sys.argv[1:])
