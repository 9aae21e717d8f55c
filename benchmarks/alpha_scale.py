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
from pendulum_seeds import GAPS, PAIRS, SMOOTH_DEG  # noqa: E402
from stream_rules import _config  # noqa: E402

from geoal.experiments.pendulum import PendulumOracle  # noqa: E402
from geoal.fit import tau_of  # noqa: E402
from geoal.model import with_alpha  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import (  # noqa: E402
    decide,
    frame_points,
    judge,
    pairs,
    round_data,
    round_decisions,
    round_fit,
    round_graph,
)


def round_zero(folder: Path, scale: float) -> dict[str, tuple[float, dict[str, float]]]:
    """Pair name → (largest decoded step in degrees, every rule's ratio) at α × ``scale``."""
    store = RunStore(folder)
    cfg = _config(store)
    data = store.arrays(DATA)
    x0 = data["initial"]
    x = round_data(x0, store, 0)
    fit_ = round_fit(x0, store, 0, x)
    with_alpha(fit_.model, float(fit_.model.rbf.alpha) * scale)
    fit_ = dataclasses.replace(fit_, alpha=float(fit_.model.rbf.alpha),
                               tau=tau_of(fit_.model, fit_.latents, cfg, len(x0))[0])
    decisions = round_decisions(fit_, cfg.stream, cfg.seed, 0, len(x0), x)
    anchors = fit_.model.encoder_means(torch.as_tensor(data["anchors"]))  # (A, d)
    graph = round_graph(fit_, anchors, cfg.stream)
    oracle = PendulumOracle(tuple(cfg.data.anchors), cfg.data.pixel_noise)
    out = {}
    for pair in pairs(len(anchors), cfg.stream.cyclic):
        g = decide(fit_, anchors[pair.i], anchors[pair.j], cfg.stream, graph)
        points, _ = frame_points(g, fit_.model.embedding, cfg.stream)
        with torch.no_grad():
            frames = fit_.model.decoder_mean(points).numpy()  # (F, D)
        out[pair.name] = (oracle.measure(frames)["max_angle_jump"],
                          judge(decisions, fit_, g.points, len(g.t)))
    return out


def before_ok(pairs_: dict[str, tuple[float, dict[str, float]]], rule: str) -> bool:
    """Only the gap pairs above 1 under ``rule``; the in-range pairs smooth (≤ 10°)."""
    return all((r[rule] > 1) == (p in GAPS) for p, (_, r) in pairs_.items()) and all(
        jump <= SMOOTH_DEG for p, (jump, _) in pairs_.items() if p not in GAPS)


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
            cells = " | ".join(f"{p} {got[p][0]:.0f}° mf {got[p][1]['mf']:.2f} "
                               f"stretch {got[p][1]['stretch']:.2f}" for p in PAIRS if p in got)
            print(f"{folder.name[:8]} α × {scale:g}: {cells}", flush=True)
            for rule in ("mf", "stretch"):
                ok.setdefault((scale, rule), []).append(before_ok(got, rule))
    for (scale, rule), hits in sorted(ok.items()):
        print(f"α × {scale:g}, {rule}: before-pattern on {sum(hits)}/{len(hits)} runs")


if __name__ == "__main__":
    main(sys.argv[1:])
