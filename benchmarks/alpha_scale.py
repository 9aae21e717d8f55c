"""Round 0 of saved pendulum runs decided again under a scaled α (`calibration.alpha_scale`):
per scale, each anchor pair's largest decoded step and every rule's ratio, and whether the
before-pattern holds under each rule.

    .venv/bin/python benchmarks/alpha_scale.py RUN_FOLDER [RUN_FOLDER ...] [--scales 1 3]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a pendulum stream run. α is set after
training (`geoal.fit.fit`: calibrated, then scaled), so round 0's saved model with its α scaled,
τ and the reference curves recomputed under it, is the model a run with that
``calibration.alpha_scale`` decides with at round 0. Later rounds depend on the loop's history
and are not judged here.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import pendulum_seeds  # noqa: E402
from stream_rules import _config  # noqa: E402

from geoal.experiments import experiment  # noqa: E402
from geoal.fit import tau_of  # noqa: E402
from geoal.model import with_alpha  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import Trajectory, round_data, round_decisions, round_fit, trajectories  # noqa: E402


def round_zero(folder: Path, scale: float) -> list[Trajectory]:
    """Round 0's anchor trajectories (`geoal.stream.trajectories`) at α × ``scale``."""
    store = RunStore(folder)
    cfg = _config(store)
    x0 = store.arrays(DATA)["initial"]
    x = round_data(x0, store, 0)
    fit_ = round_fit(x0, store, 0, x)
    with_alpha(fit_.model, float(fit_.model.rbf.alpha) * scale)
    fit_ = dataclasses.replace(fit_, alpha=float(fit_.model.rbf.alpha),
                               tau=tau_of(fit_.model, fit_.latents, cfg, len(x0))[0])
    decisions = round_decisions(fit_, cfg.stream, cfg.seed, 0, len(x0), x)
    return trajectories(fit_, experiment(cfg).oracle, cfg.stream, decisions)


def before_ok(trajs: list[Trajectory], rule: str) -> bool:
    """`pendulum_seeds.before_ok` under ``rule``'s ratios."""
    return pendulum_seeds.before_ok({
        **{f"ratio_{t.name}": t.ratios[rule] for t in trajs},
        **{f"max_angle_jump_{t.name}": t.metrics["max_angle_jump"] for t in trajs}})


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--scales", nargs="+", type=float, default=[1.0, 3.0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    ok = {}
    for folder in args.folders:
        for scale in args.scales:
            got = round_zero(folder, scale)
            cells = " | ".join(f"{t.name} {t.metrics['max_angle_jump']:.0f}° mf "
                               f"{t.ratios['mf']:.2f} stretch {t.ratios['stretch']:.2f}"
                               for t in got)
            print(f"{folder.name[:8]} α × {scale:g}: {cells}", flush=True)
            for rule in ("mf", "stretch"):
                ok.setdefault((scale, rule), []).append(before_ok(got, rule))
    for (scale, rule), hits in sorted(ok.items()):
        print(f"α × {scale:g}, {rule}: before-pattern on {sum(hits)}/{len(hits)} runs")


if __name__ == "__main__":
    main(sys.argv[1:])
