"""Saved rounds of stream runs decided again under a scaled α (`calibration.alpha_scale`): per
scale, each anchor pair's geodesic again, the oracle's figures of it (the pendulum's largest
decoded step, the Panda's contact steps) and every rule's ratio; for the pendulum's round 0,
whether the before-pattern holds under each rule.

    .venv/bin/python benchmarks/alpha_scale.py RUN_FOLDER [RUN_FOLDER ...] [--scales 1 3]
        [--rounds 0 1 2]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a stream run. α is set after
training (`geoal.fit.fit`: calibrated, then scaled), so round r's saved model with its α scaled,
τ and the reference curves recomputed under it, is the model a run with that
``calibration.alpha_scale`` decides with at round r — when the run's earlier rounds would have
requested the same demonstrations under that scale. That holds for round 0 always, and for every
round of a run with one pair whose every earlier round flagged it and that trains each round
from scratch (panda-quick: the demonstrations a request records do not depend on the model).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import pendulum_seeds  # noqa: E402
from common import at_alpha  # noqa: E402
from stream_rules import _config  # noqa: E402

from geoal.experiments import experiment  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import (  # noqa: E402
    Trajectory,
    round_data,
    round_decisions,
    round_fit,
    shown_before,
    trajectories,
)


def scaled_round(folder: Path, scales: list[float], r: int = 0) -> dict[float, list[Trajectory]]:
    """Round r's anchor trajectories (`geoal.stream.trajectories`) at α × each of ``scales``,
    the round's model loaded once."""
    store = RunStore(folder)
    cfg = _config(store)
    x0 = store.arrays(DATA)["initial"]
    x = round_data(x0, store, r)
    fit_ = round_fit(x0, store, r, x)
    alpha = float(fit_.model.rbf.alpha)  # the run's own (already calibrated and scaled) α
    oracle = experiment(cfg).oracle
    shown = shown_before(store, r)
    out = {}
    for scale in scales:
        scaled = at_alpha(fit_, cfg, len(x0), alpha * scale)
        decisions = round_decisions(scaled, cfg.stream, cfg.seed, r, len(x0), x)
        out[scale] = trajectories(scaled, oracle, cfg.stream, decisions, shown)
    return out


def before_ok(trajs: list[Trajectory], rule: str) -> bool:
    """`pendulum_seeds.before_ok` under ``rule``'s ratios."""
    return pendulum_seeds.before_ok({
        **{f"ratio_{t.name}": t.ratios[rule] for t in trajs},
        **{f"max_angle_jump_{t.name}": t.metrics["max_angle_jump"] for t in trajs}})


def _figures(t: Trajectory) -> str:
    """The oracle's figures of one trajectory: the largest decoded step, or contact steps, jerk
    and distance to the demonstrations."""
    m = t.metrics
    if "max_angle_jump" in m:
        return f"{m['max_angle_jump']:.0f}°"
    return (f"{m['contacts']:.0f} contact steps, jerk {m['jerk']:.3g}, "
            f"{1000 * m['dist_to_demos']:.0f} mm to the demos")


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--scales", nargs="+", type=float, default=[1.0, 3.0])
    parser.add_argument("--rounds", nargs="+", type=int, default=[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    ok = {}
    for folder in args.folders:
        for r in args.rounds:
            for scale, got in scaled_round(folder, args.scales, r).items():
                cells = " | ".join(f"{t.name} {_figures(t)} mf {t.ratios['mf']:.2f} stretch "
                                   f"{t.ratios['stretch']:.2f}" for t in got)
                print(f"{folder.name[:8]} round {r} α × {scale:g}: {cells}", flush=True)
                if r == 0 and "max_angle_jump" in got[0].metrics:
                    for rule in ("mf", "stretch"):
                        ok.setdefault((scale, rule), []).append(before_ok(got, rule))
    for (scale, rule), hits in sorted(ok.items()):
        print(f"α × {scale:g}, {rule}: before-pattern on {sum(hits)}/{len(hits)} runs")


if __name__ == "__main__":
    main(sys.argv[1:])
