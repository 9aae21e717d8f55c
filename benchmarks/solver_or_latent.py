"""Is a failing stream decision the geodesic solver's or the latent's? Each saved round's
geodesic between two anchors against the demonstrations of that movement, under the round's
model: their lengths under G and the largest MF along them.

    .venv/bin/python benchmarks/solver_or_latent.py RUN_FOLDER [RUN_FOLDER ...] [--pair A1A2]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a stream run. A demonstration of the
pair recorded before round r is in round r's training data; its encoder means, from the
geodesic's start latent to its end latent, are a curve between the same ends. If that curve is
shorter under G than the saved geodesic, a shorter way exists that the solver did not find (the
solver's failure); if every one is longer while the geodesic runs through high MF and they do
not, the metric prefers the geodesic's way (the latent's, that is the training's). Longer alone
is no verdict: a learned transition's geodesic can be shorter than the demonstrations too
(docs/reports/decisions.md). Both curves are measured alike: ``POINTS`` points equally spaced in latent
arc length, each segment subdivided ``SUBDIVISIONS`` times, chords of [μ, σ] summed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from stream_rules import _config  # noqa: E402

from geoal.geometry import resample  # noqa: E402
from geoal.geometry.curve import curve_length, subdivide  # noqa: E402
from geoal.geometry.metric import magnification_factor  # noqa: E402
from geoal.store import DATA, DEMOS, RunStore  # noqa: E402
from geoal.stream import pairs, recorded, round_data, round_fit  # noqa: E402

POINTS = 64
"""Points of each measured curve (the stream loop's ``geodesic_points``)."""
SUBDIVISIONS = 8
"""Chords per segment when measuring a length."""


def measure(f, points: torch.Tensor, tau: float) -> tuple[float, float]:
    """(length under G, paper eq. length_final as summed chords of [μ, σ]; max MF / τ, MF of
    eq. acqfct) of the curve through ``points`` (T, d)."""
    dense = subdivide(resample(points.double(), POINTS), SUBDIVISIONS).float()  # (M, d)
    return curve_length(f, dense), float(magnification_factor(f, dense).detach().max()) / tau


def rows(folder: Path, only: str | None) -> list[dict]:
    """One row per saved round and demonstrated pair (``only``: that pair alone)."""
    store = RunStore(folder)
    cfg = _config(store)
    data = store.arrays(DATA)
    x0 = data["initial"]
    names = [p.name for p in pairs(len(data["anchors"]), cfg.stream.cyclic)]
    demos = recorded(store.arrays(DEMOS))
    table = store.table("trajectories")
    out = []
    for r in store.fitted_rounds():
        saved = store.arrays(f"round-{r}/trajectories")
        if saved is None:
            continue
        fit_ = round_fit(x0, store, r, round_data(x0, store, r))
        f = fit_.model.embedding
        for k, name in enumerate(names):
            shown = [d for d in demos if d.pair == k and d.round < r]
            if (only and name != only) or not shown:
                continue
            g = torch.as_tensor(saved[f"{name}_points"])  # (T, d)
            g_len, g_mf = measure(f, g, fit_.tau)
            d_len, d_mf = [], []
            with torch.no_grad():
                for d in shown:
                    z = fit_.model.encoder_means(torch.as_tensor(d.demo.observations,
                                                                 dtype=torch.float32))
                    length, mf = measure(f, torch.cat([g[:1], z, g[-1:]]), fit_.tau)
                    d_len.append(length)
                    d_mf.append(mf)
            row = table[(table["round"] == r) & (table["pair"] == name)].iloc[0]
            oracle = {k_: row[k_] for k_ in ("contacts", "max_angle_jump") if k_ in row}
            out.append({"run": folder.name[:8], "seed": cfg.seed, "round": r, "pair": name,
                        "geodesic length": g_len, "shortest demo length": min(d_len),
                        "median demo length": float(np.median(d_len)),
                        "demos": len(shown), "geodesic max MF/τ": g_mf,
                        "demo max MF/τ (shortest)": d_mf[int(np.argmin(d_len))],
                        "a demo is shorter": min(d_len) < g_len, **oracle})
    return out


def main(argv: list[str]) -> None:
    import pandas as pd

    from geoal.report import markdown

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--pair", default=None, help="only this pair (A1A2)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    table = pd.DataFrame([r for f in args.folders for r in rows(f, args.pair)])
    print(markdown(table, digits=3))


if __name__ == "__main__":
    main(sys.argv[1:])
