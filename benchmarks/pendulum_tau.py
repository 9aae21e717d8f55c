"""Per round of pendulum stream runs: the MF over the round's training latents (median, 99.9th
percentile and their ratio) and each pair's max MF against that percentile — how the threshold
moves between retrainings (docs/reports/pendulum.md, "Why the after-part is fragile").

    .venv/bin/python benchmarks/pendulum_tau.py RUN_FOLDER [RUN_FOLDER ...]

A RUN_FOLDER is outputs/<name>/<parent run id>/ of `geoal run configs/pendulum*.yaml`; each
round's model and training latents are read back by `geoal.stream.round_fit`.
"""

from __future__ import annotations

import sys

import torch

from geoal.geometry import log_magnification_factor
from geoal.store import RunStore
from geoal.stream import round_fit


def main(folders: list[str]) -> None:
    for folder in folders:
        store = RunStore(folder)
        x0, trajs = store.arrays("data")["initial"], store.table("trajectories")
        for r in store.fitted_rounds():
            fit_ = round_fit(x0, store, r)
            with torch.no_grad():
                mf = log_magnification_factor(fit_.model.embedding, fit_.latents).exp().double()
            med, q = float(mf.median()), float(torch.quantile(mf, 0.999))
            peaks = trajs[trajs["round"] == r].set_index("pair")["max_mf"]
            print(f"{folder.rstrip('/')[-8:]} round {r}: n {len(mf)}, median MF {med:.1f}, "
                  f"q0.999 {q:.0f} ({q / med:.1f}× median); max MF / q0.999 "
                  + " ".join(f"{p} {peaks[p] / q:.2f}" for p in peaks.index))


if __name__ == "__main__":
    main(sys.argv[1:])
