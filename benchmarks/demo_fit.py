"""How well each round of a saved pendulum stream run fits its own training frames, by angle:
per band of true angles, the median and 95th-percentile angle error of the frames decoded at
their encoder means (the angle read off each decoding by `geoal.data.pendulum.recover_angle`,
the initial images' angles read off the images themselves, the demonstrations' from their
recorded states).

    .venv/bin/python benchmarks/demo_fit.py RUN_FOLDER [RUN_FOLDER ...] [--band 30]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a pendulum stream run. The gap bands
(150–180° and 330–360° with the default data) hold only demonstrated frames; a retraining that
fits them worse than the data is what a decoded movement across the gap blurs at.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).parent))
from stream_rules import _config  # noqa: E402

from geoal.data.pendulum import angle_difference, recover_angle  # noqa: E402
from geoal.report import markdown  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402
from geoal.stream import round_data, shown_before  # noqa: E402


def run_rows(folder: Path, band: float) -> list[dict]:
    """One row per retraining (round ≥ 1): the run, seed, numerics, round, and per band of ``band``
    degrees the median / p95 angle error of that round's training frames."""
    store = RunStore(folder)
    cfg = _config(store)
    x0 = store.arrays(DATA)["initial"]
    rows = []
    for r in (r for r in store.fitted_rounds() if r > 0):  # the retrainings
        x = round_data(x0, store, r)  # (N, D) in the order of the round's latents
        angles = np.concatenate([recover_angle(x0)] + [np.mod(d.states[:, 0], 360.0)
                                                       for d in shown_before(store, r)])
        fit_ = store.load_fit(r, x)  # its latents: the encoder means of x
        with torch.no_grad():
            decoded = torch.cat([fit_.model.decoder_mean(z) for z in fit_.latents.split(4096)])
        error = np.abs(angle_difference(recover_angle(decoded.numpy()), angles))  # (N,) degrees
        row = {"run": folder.name[:8], "seed": cfg.seed, "train.precision": cfg.train.precision,
               "demo repeats": cfg.train.demo_repeats, "round": r, "frames": len(x)}
        for lo in np.arange(0.0, 360.0, band):
            inside = (angles >= lo) & (angles < lo + band)
            if inside.any():
                row[f"{lo:.0f}–{lo + band:.0f}°"] = (f"{np.median(error[inside]):.1f} / "
                                                     f"{np.quantile(error[inside], 0.95):.0f}")
        rows.append(row)
        print(f"{folder.name[:8]} round {r}", file=sys.stderr, flush=True)
    return rows


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--band", type=float, default=30.0, help="band width, degrees")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(markdown(pd.DataFrame([row for f in args.folders for row in run_rows(f, args.band)])))


if __name__ == "__main__":
    main(sys.argv[1:])
