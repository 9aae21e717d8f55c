"""False alarms and misses of every decision rule per decision, on many curves of each saved
pendulum round, not only the four anchor pairs: geodesics between random pairs of the initial
training images, solved and judged as the loop judges the anchors' (`geoal.stream.trajectories`).

    .venv/bin/python benchmarks/in_distribution.py RUN_FOLDER [RUN_FOLDER ...] \
        [--pairs 30] [--gaps 15] [--csv OUT.csv] [--set KEY=VALUE ...]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a pendulum stream run. In its first and
last trained round:

* ``--pairs`` *in-distribution* pairs: both images in one range of the data
  (``data.ranges_deg``), 60–100° apart (the anchors are 80° apart), 5° or more inside the range;
* in round 0 only, ``--gaps`` *gap* pairs: one image 5–40° before a range's end and one 5–40°
  after the next range's start, so that the movement between them crosses the gap in the data.

The oracle's verdict on a pair is the decoded movement's largest angle jump per frame
(the experiment's oracle, ``stream.frames`` frames): more than 10° is bad. A rule's *false
alarm* is a flagged in-distribution pair the oracle calls smooth; its *miss* a bad pair not
flagged. The curve-level rules promise at most ``stream.reference.false_alarm`` (α) false alarms
per decision; the report's targets are ≤ 2α, and ≥ 95 % of the round-0 gap pairs flagged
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
from stream_rules import SMOOTH_DEG, _config  # noqa: E402

from geoal.data.pendulum import angle_difference, recover_angle  # noqa: E402
from geoal.decision import BUILTIN  # noqa: E402
from geoal.experiments import experiment  # noqa: E402
from geoal.report import markdown  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import (  # noqa: E402
    Pair,
    round_data,
    round_decisions,
    round_fit,
    round_graph,
    trajectory,
)


def _nearest(angles: np.ndarray, target: float) -> int:
    """The index of the image whose angle is nearest ``target`` (degrees, on the circle)."""
    return int(np.argmin(np.abs(angle_difference(angles, target))))


def sample_pairs(angles: np.ndarray, ranges: list[tuple[float, float]], n_in: int, n_gap: int,
                 rng: np.random.Generator) -> list[tuple[int, int, str]]:
    """(i, j, kind) image pairs: ``n_in`` inside one range, ``n_gap`` across a gap (the gap after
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


def run_rows(folder: Path, n_in: int, n_gap: int, sets: list[str] = ()) -> list[dict]:
    """One row per decision of the run's first and last trained round, the run's config
    changed by ``sets`` (``KEY=VALUE``: decision settings, which training does not read)."""
    store = RunStore(folder)
    cfg = _config(store, sets)
    if cfg.data.kind != "pendulum":
        raise SystemExit(f"in_distribution: {folder} is a {cfg.data.kind} run; pendulum runs only")
    x0 = store.arrays(DATA)["initial"]
    angles = recover_angle(x0)
    oracle = experiment(cfg).oracle
    rounds = store.fitted_rounds()
    rows = []
    for r in sorted({rounds[0], rounds[-1]}):
        t0 = time.perf_counter()
        x = round_data(x0, store, r)
        fit_ = round_fit(x0, store, r, x)
        decisions = round_decisions(fit_, cfg.stream, cfg.seed, r, len(x0), x)
        rng = np.random.default_rng([cfg.seed, r])
        chosen = sample_pairs(angles, list(cfg.data.ranges_deg), n_in, n_gap if r == 0 else 0, rng)
        z = fit_.latents[: len(x0)]  # (N0, d) the initial images' latents
        graph = round_graph(fit_, torch.stack([z[k] for i, j, _ in chosen for k in (i, j)]),
                            cfg.stream)
        for i, j, kind in chosen:  # Pair(i, j): the two images' indices, a label only
            t = trajectory(fit_, oracle, cfg.stream, decisions, Pair(i, j), z[i], z[j], graph)
            rows.append({"run": folder.name, "seed": cfg.seed, "round": r, "kind": kind,
                         "separation": float(abs(angle_difference(angles[j], angles[i]))),
                         "jump": t.metrics["max_angle_jump"], **t.ratios})
        print(f"{folder.name[:8]} seed {cfg.seed} round {r}: {len(chosen)} decisions, "
              f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows


def summary(table: pd.DataFrame, alpha: float) -> pd.DataFrame:
    """Per rule: smooth in-distribution pairs flagged (false alarms, against α), bad
    in-distribution pairs missed, round-0 gap pairs flagged."""
    inside, gap = table[table["kind"] == "in"], table[table["kind"] == "gap"]
    smooth, bad = inside[inside["jump"] <= SMOOTH_DEG], inside[inside["jump"] > SMOOTH_DEG]
    out = []
    for rule in (n for n in BUILTIN if n in table):
        fa = int((smooth[rule] > 1).sum())
        out.append({"rule": rule,
                    "smooth in-distribution flagged": f"{fa}/{len(smooth)}",
                    "rate": fa / max(len(smooth), 1),
                    "≤ 2α": fa / max(len(smooth), 1) <= 2 * alpha,
                    "bad in-distribution missed": f"{int((bad[rule] <= 1).sum())}/{len(bad)}",
                    "round-0 gaps flagged": f"{int((gap[rule] > 1).sum())}/{len(gap)}",
                    "largest smooth ratio": float(smooth[rule].max()) if len(smooth) else np.nan,
                    "smallest bad ratio": float(bad[rule].min()) if len(bad) else np.nan})
    return pd.DataFrame(out)


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--pairs", type=int, default=30)
    parser.add_argument("--gaps", type=int, default=15)
    parser.add_argument("--csv", type=Path)
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="judge under the run's config changed so (stream.reference.*)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    table = pd.DataFrame([row for f in args.folders for row in run_rows(f, args.pairs, args.gaps, args.sets)])
    if args.csv:
        table.to_csv(args.csv, index=False)
    alpha = _config(RunStore(args.folders[0]), args.sets).stream.reference.false_alarm
    print(markdown(summary(table, alpha), digits=3))


if __name__ == "__main__":
    main(sys.argv[1:])
