"""False alarms and misses of every decision rule per decision, on many curves of each round,
not only the anchor pairs: geodesics between random pairs of the initial training data, solved
and judged as the loop judges the anchors' (`geoal.stream.trajectory`). Pendulum and Panda.

    .venv/bin/python benchmarks/in_distribution.py RUN_FOLDER [RUN_FOLDER ...] \
        [--pairs 30] [--gaps 15] [--csv OUT.csv] [--set KEY=VALUE ...] [--alpha-scale S]
    .venv/bin/python benchmarks/in_distribution.py --train CONFIG --seeds 0 1 2 3 4 \
        [--set KEY=VALUE ...]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a stream run, judged in its first and
last trained round; ``--alpha-scale S`` judges each round with its saved α × S, τ recomputed (as
`alpha_scale.py`: the model a run with that ``calibration.alpha_scale`` decides with, where its
earlier rounds asked for the same demonstrations). ``--train`` trains round 0 of CONFIG afresh
per seed (nothing saved) and judges it: a training recipe's round 0 compared per decision
without running the loop.

* ``--pairs`` *in-distribution* pairs per round. Pendulum: both images in one range of the data
  (``data.ranges_deg``), 60–100° apart (the anchors are 80° apart), 5° or more inside the
  range. Panda: two configurations of one reaching demonstration (one reach, as the pendulum's
  one range), at least 30 % of its duration apart.
* in round 0 only, ``--gaps`` *gap* pairs, whose movement crosses where there are no data.
  Pendulum: one image 5–40° before a range's end and one 5–40° after the next range's start.
  Panda: one configuration of a reach to each target (the transition over the wall).

The oracle's verdict on a pair (the experiment's oracle on the decoded movement,
``stream.frames`` frames): the pendulum's largest angle jump per frame above 10° is bad; a
Panda motion that touches anything (executed in MuJoCo) is bad. A rule's *false alarm* is a
flagged in-distribution pair the oracle calls good; its *miss* a bad pair not flagged. The
curve-level rules promise at most ``stream.reference.false_alarm`` (α) false alarms per
decision; the report's targets are ≤ 2α, and ≥ 95 % of the round-0 gap pairs flagged
(docs/reports/decisions.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
from common import at_alpha, round_zero_fit  # noqa: E402
from stream_rules import ORACLE_FIGURE, _config, oracle_bad  # noqa: E402

from geoal.config import ExperimentConfig  # noqa: E402
from geoal.config_loader import load_config  # noqa: E402
from geoal.data.pendulum import angle_difference, recover_angle  # noqa: E402
from geoal.decision import BUILTIN  # noqa: E402
from geoal.experiments import experiment  # noqa: E402
from geoal.fit import Fit  # noqa: E402
from geoal.report import markdown  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import (  # noqa: E402
    Pair,
    round_data,
    round_decisions,
    round_fit,
    round_graph,
    shown_before,
    trajectory,
)

Chosen = list[tuple[int, int, str]]
"""(i, j, kind) pairs of initial-data rows, kind ``in`` or ``gap``."""


def _nearest(angles: np.ndarray, target: float) -> int:
    """The index of the image whose angle is nearest ``target`` (degrees, on the circle)."""
    return int(np.argmin(np.abs(angle_difference(angles, target))))


def sample_pairs(angles: np.ndarray, ranges: list[tuple[float, float]], n_in: int, n_gap: int,
                 rng: np.random.Generator) -> Chosen:
    """Pendulum image pairs: ``n_in`` inside one range, ``n_gap`` across a gap (the gap after
    range k runs to range k + 1's start, the last range's to the first's)."""
    out = []
    for _ in range(n_in):
        lo, hi = ranges[rng.integers(len(ranges))]
        sep = rng.uniform(60.0, min(100.0, hi - lo - 10.0))
        a = rng.uniform(lo + 5.0, hi - 5.0 - sep)
        out.append((_nearest(angles, a), _nearest(angles, a + sep), "in"))
    for _ in range(n_gap):
        k = rng.integers(len(ranges))
        end, start = ranges[k][1], ranges[(k + 1) % len(ranges)][0]
        a, b = end - rng.uniform(5.0, 40.0), start + rng.uniform(5.0, 40.0)
        out.append((_nearest(angles, a), _nearest(angles, b), "gap"))
    return out


MIN_REACH_APART = 0.3
"""Panda in-distribution pairs: the two configurations at least this share of a reach apart."""


def sample_reach_pairs(lengths: list[int], targets: list[str], n_in: int, n_gap: int,
                       rng: np.random.Generator) -> Chosen:
    """Panda configuration pairs, as rows of the reaching demonstrations concatenated in order
    (demonstration k has ``lengths[k]`` rows and reaches ``targets[k]``): ``n_in`` inside one
    reach (its times in [0, 1] at least `MIN_REACH_APART` apart), ``n_gap`` from a reach to each
    target, in random order."""
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    by_target = {t: [k for k, s in enumerate(targets) if s == t] for t in dict.fromkeys(targets)}
    names = list(by_target)

    def row(k: int, u: float) -> int:
        return int(starts[k] + round(u * (lengths[k] - 1)))

    out = []
    for _ in range(n_in):
        k = int(rng.integers(len(lengths)))
        u = rng.uniform(0.0, 1.0, 2)
        while abs(u[1] - u[0]) < MIN_REACH_APART:
            u = rng.uniform(0.0, 1.0, 2)
        out.append((row(k, u[0]), row(k, u[1]), "in"))
    for _ in range(n_gap):
        first, second = rng.permutation(len(names))[:2]
        out.append((row(rng.choice(by_target[names[first]]), rng.uniform()),
                    row(rng.choice(by_target[names[second]]), rng.uniform()), "gap"))
    return out


def choose(cfg: ExperimentConfig, exp, x0: np.ndarray, n_in: int, n_gap: int,
           rng: np.random.Generator) -> Chosen:
    """The pairs of one round of the experiment ``exp`` (initial data x0 (N0, D))."""
    if cfg.data.kind == "pendulum":
        return sample_pairs(recover_angle(x0), list(cfg.data.ranges_deg), n_in, n_gap, rng)
    if cfg.data.kind == "panda":
        return sample_reach_pairs([len(d.q) for d in exp.demos], [d.target for d in exp.demos],
                                  n_in, n_gap, rng)
    raise SystemExit(f"in_distribution: {cfg.data.kind} is not a stream experiment with an "
                     "oracle verdict here (pendulum, panda)")


def round_rows(cfg: ExperimentConfig, exp, fit_: Fit, x0: np.ndarray, x: torch.Tensor, r: int,
               n_in: int, n_gap: int, shown=(), label: str = "") -> list[dict]:
    """One row per decision under round r's model ``fit_`` (training data x (N, D), the initial
    data x0 (N0, D) first): ``n_in`` in-distribution pairs, and ``n_gap`` gap pairs in round 0."""
    t0 = time.perf_counter()
    oracle = exp.oracle
    decisions = round_decisions(fit_, cfg.stream, cfg.seed, r, len(x0), x)
    rng = np.random.default_rng([cfg.seed, r])
    chosen = choose(cfg, exp, x0, n_in, n_gap if r == 0 else 0, rng)
    z = fit_.latents[: len(x0)]  # (N0, d) the initial data's latents
    graph = round_graph(fit_, torch.stack([z[k] for i, j, _ in chosen for k in (i, j)]), cfg.stream)
    rows = []
    for i, j, kind in chosen:  # Pair(i, j): the two rows' indices, a label only
        t = trajectory(fit_, oracle, cfg.stream, decisions, Pair(i, j), z[i], z[j], graph, shown)
        rows.append({"run": label, "seed": cfg.seed, "round": r, "kind": kind,
                     "figure": t.metrics[ORACLE_FIGURE[cfg.data.kind]],
                     "bad": oracle_bad(cfg.data.kind, t.metrics), **t.ratios})
    print(f"{label[:8]} seed {cfg.seed} round {r}: {len(chosen)} decisions, "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows


def run_rows(folder: Path, n_in: int, n_gap: int, sets: list[str] = (),
             alpha_scale: float = 1.0) -> list[dict]:
    """One row per decision of the saved run's first and last trained round, the run's config
    changed by ``sets`` (``KEY=VALUE``: decision settings, which training does not read), its
    α × ``alpha_scale``."""
    store = RunStore(folder)
    cfg = _config(store, sets)
    exp = experiment(cfg)
    x0 = store.arrays(DATA)["initial"]
    rounds = store.fitted_rounds()
    rows = []
    for r in sorted({rounds[0], rounds[-1]}):
        x = round_data(x0, store, r)
        fit_ = round_fit(x0, store, r, x)
        if alpha_scale != 1.0:
            fit_ = at_alpha(fit_, cfg, len(x0), float(fit_.model.rbf.alpha) * alpha_scale)
        rows += round_rows(cfg, exp, fit_, x0, x, r, n_in, n_gap,
                           shown_before(store, r), folder.name)
    return rows


def train_rows(config: str, seed: int, n_in: int, n_gap: int, sets: list[str],
               threads: int | None = None) -> list[dict]:
    """Round 0 of ``config`` trained afresh on ``seed`` (as the loop's round 0), judged."""
    t0 = time.perf_counter()
    cfg, exp, x0, fit_ = round_zero_fit(config, seed, sets, threads)
    print(f"seed {seed}: round 0 trained in {time.perf_counter() - t0:.0f} s", file=sys.stderr,
          flush=True)
    return round_rows(cfg, exp, fit_, x0, torch.as_tensor(x0, dtype=torch.float32), 0, n_in,
                      n_gap, label=f"train-{seed}")


def summary(table: pd.DataFrame, alpha: float) -> pd.DataFrame:
    """Per rule: good in-distribution pairs flagged (false alarms, against α), bad
    in-distribution pairs missed, round-0 gap pairs flagged."""
    inside, gap = table[table["kind"] == "in"], table[table["kind"] == "gap"]
    good, bad = inside[~inside["bad"]], inside[inside["bad"]]
    out = []
    for rule in (n for n in BUILTIN if n in table):
        fa = int((good[rule] > 1).sum())
        out.append({"rule": rule,
                    "good in-distribution flagged": f"{fa}/{len(good)}",
                    "rate": fa / max(len(good), 1),
                    "≤ 2α": fa / max(len(good), 1) <= 2 * alpha,
                    "bad in-distribution missed": f"{int((bad[rule] <= 1).sum())}/{len(bad)}",
                    "round-0 gaps flagged": f"{int((gap[rule] > 1).sum())}/{len(gap)}",
                    "largest good ratio": float(good[rule].max()) if len(good) else np.nan,
                    "smallest bad ratio": float(bad[rule].min()) if len(bad) else np.nan})
    return pd.DataFrame(out)


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="*", type=Path)
    parser.add_argument("--train", metavar="CONFIG", help="train round 0 of CONFIG per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--pairs", type=int, default=30)
    parser.add_argument("--gaps", type=int, default=15)
    parser.add_argument("--csv", type=Path)
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="the config changed so (saved runs: stream.reference.* only)")
    parser.add_argument("--alpha-scale", type=float, default=1.0,
                        help="saved runs: judge with each round's α × this")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: 1 for saved runs, the config's with --train)")
    args = parser.parse_args(argv)
    if bool(args.folders) == bool(args.train):
        parser.error("give RUN_FOLDERs or --train CONFIG, not both")
    if args.train:
        cfg = load_config(args.train, args.sets)
        rows = [row for s in args.seeds
                for row in train_rows(args.train, s, args.pairs, args.gaps, args.sets, args.threads)]
    else:
        cfg = _config(RunStore(args.folders[0]), args.sets)
        torch.set_num_threads(args.threads or 1)
        rows = [row for f in args.folders for row in run_rows(f, args.pairs, args.gaps, args.sets,
                                                                args.alpha_scale)]
    table = pd.DataFrame(rows)
    if args.csv:
        table.to_csv(args.csv, index=False)
    print(markdown(summary(table, cfg.stream.reference.false_alarm), digits=3))


if __name__ == "__main__":
    main(sys.argv[1:])
