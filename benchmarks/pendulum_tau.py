"""Per round of pendulum stream runs: the MF over the round's training latents (median, 99.9th
percentile and their ratio) and each pair's max MF against τ — how the threshold moves between
retrainings (README, "Report: the pendulum", "Why the after-part is fragile").

    .venv/bin/python benchmarks/pendulum_tau.py RUN_FOLDER [RUN_FOLDER ...]

A RUN_FOLDER is outputs/<name>/<parent run id>/ of `geoal run configs/pendulum*.yaml` (the
initial images are rebuilt from the config's defaults: 15 000 images, R1 ∪ R2, noise 0.05,
data seed 0 — the shipped configs').
"""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd
import torch

from geoal.data.pendulum import make_pendulum
from geoal.geometry import log_magnification_factor
from geoal.model import load_model


def main(folders: list[str]) -> None:
    x0 = make_pendulum(15000, ((0.0, 150.0), (180.0, 330.0)), 0.05, 0).images
    for folder in folders:
        demos, trajs = np.load(f"{folder}/demos.npz"), pd.read_csv(f"{folder}/trajectories.csv")
        for r in sorted(trajs["round"].unique()):
            model, _ = load_model(f"{folder}/round-{r}/model.pt")
            x = np.concatenate([x0, demos["observations"][demos["round"] < r]])
            z = model.encoder_means(torch.as_tensor(x, dtype=torch.float32))
            with torch.no_grad():
                mf = log_magnification_factor(model.embedding, z).exp().double()
            med, q = float(mf.median()), float(torch.quantile(mf, 0.999))
            peaks = trajs[trajs["round"] == r].set_index("pair")["max_mf"]
            print(f"{folder.rstrip('/')[-8:]} round {r}: n {len(x)}, median MF {med:.1f}, "
                  f"q0.999 {q:.0f} ({q / med:.1f}× median); max MF / q0.999 "
                  + " ".join(f"{p} {peaks[p] / q:.2f}" for p in peaks.index))


if __name__ == "__main__":
    main(sys.argv[1:])
