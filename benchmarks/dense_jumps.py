"""A saved pendulum round's anchor geodesics decoded at their frames and densely: per pair, the
largest angle step between the run's decoded frames (the oracle's figure) and between 2 048
points equally spaced in latent arc length along the same geodesic. A cut across a fold or a
cross-fade stays a large step however densely the curve is decoded; a blur that the frames
cross quickly shrinks to a few degrees.

    .venv/bin/python benchmarks/dense_jumps.py RUN_FOLDER [RUN_FOLDER ...] [--points 2048]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a pendulum stream run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from geoal.data.pendulum import angle_difference, recover_angle
from geoal.geometry import resample
from geoal.model.iwae import load_model
from geoal.report import markdown
from geoal.store import TRAJECTORIES, RunStore


def steps(frames: np.ndarray) -> tuple[float, float, float]:
    """(largest step, its start angle, its end angle) of decoded frames (F, D), degrees."""
    a = recover_angle(frames)
    d = np.abs(angle_difference(a[1:], a[:-1]))
    k = int(d.argmax())
    return float(d[k]), float(a[k]), float(a[k + 1])


def run_rows(folder: Path, n: int) -> list[dict]:
    """One row per saved round and pair of the run in ``folder``, decoded at ``n`` points."""
    store = RunStore(folder)
    rows = []
    for r in store.fitted_rounds():
        rd = store.round_dir(r)
        if not (rd / f"{TRAJECTORIES}.npz").exists():
            continue
        model, _ = load_model(rd / "model.pt")
        saved = np.load(rd / f"{TRAJECTORIES}.npz")
        for pair in (k.removesuffix("_points") for k in saved.files if k.endswith("_points")):
            framed = steps(saved[f"{pair}_frames"])
            with torch.no_grad():
                dense = model.decoder_mean(resample(torch.as_tensor(saved[f"{pair}_points"]), n))
            fine = steps(dense.numpy())
            rows.append({"run": folder.name[:8], "round": r,
                         "pair": pair, "frame step °": framed[0],
                         "at": f"{framed[1]:.0f}→{framed[2]:.0f}", "dense step °": fine[0],
                         "dense at": f"{fine[1]:.0f}→{fine[2]:.0f}"})
    return rows


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--points", type=int, default=2048)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(markdown(pd.DataFrame([r for f in args.folders for r in run_rows(f, args.points)]), 3))


if __name__ == "__main__":
    main(sys.argv[1:])
