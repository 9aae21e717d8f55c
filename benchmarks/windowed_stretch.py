"""The ``stretch`` rule at the data's resolution: its profile averaged over a latent window of
c median k-NN edges (the curve's length under G across the window / the window's latent length),
on every saved anchor decision of pendulum stream runs, against the oracle.

    .venv/bin/python benchmarks/windowed_stretch.py RUN_FOLDER [RUN_FOLDER ...] [--windows 0 1 2]

Each RUN_FOLDER is ``outputs/<name>/<parent run id>/`` of a pendulum stream run. The question it
answers: is a flag on a smooth pair a narrow ridge of G that the geodesic grazes (a spike of the
pointwise stretch whose length under G is less than a frame's), which a window would ignore?

Geodesics and reference curves are resampled at the same latent spacing, a quarter of the round's
median k-NN edge (the loop reads geodesics at 1 024 points and references at one point per
median edge); c = 0 is the pointwise rule at that spacing. The references, their unit (median)
and the conformal threshold per curve length are the loop's (`geoal.decision`), each window's
maxima in place of the pointwise ones. A global rescale of the latent moves the window with the
median edge, so the statistic stays invariant.

Printed per window: round-0 gap pairs flagged, smooth in-distribution pairs flagged (in-range
pairs, and pairs the loop asked demonstrations of in an earlier round, ≤ 10° per frame), bad
ones missed, and the runs' before / after patterns where the window flags the pairs the loop
flagged (a run that would have asked for other demonstrations is not counted after).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from pendulum_seeds import GAPS, after_ok, before_ok  # noqa: E402
from stream_rules import IN_RANGE, SMOOTH_DEG, _config, round_models  # noqa: E402

from geoal.decision import Stretch, Threshold, along, reference_curves  # noqa: E402
from geoal.geometry import resample  # noqa: E402
from geoal.seeding import derive_seed  # noqa: E402
from geoal.store import DATA, RunStore  # noqa: E402


def _dense(poly: torch.Tensor, h: float) -> tuple[torch.Tensor, float]:
    """The polyline (P, d) resampled every ≈ h of latent length, and its length."""
    length = float((poly[1:] - poly[:-1]).norm(dim=-1).sum())
    return resample(poly, max(2, math.ceil(length / h) + 1)), length


def _windowed(p: torch.Tensor, k: int) -> torch.Tensor:
    """Moving average of k consecutive values of a profile (M,) sampled at equal latent
    spacing: the length under G over the window divided by its latent length."""
    if k <= 1:
        return p
    if len(p) <= k:
        return p.mean().reshape(1)
    c = torch.cat([p.new_zeros(1), p.cumsum(0)])
    return (c[k:] - c[:-k]) / k


def run_decisions(folder: Path, windows: list[float]) -> list[dict]:
    """Per saved round and anchor pair: the oracle's jump, the loop's ratio, the ratio per
    window."""
    store = RunStore(folder)
    cfg = _config(store)
    ref = cfg.stream.reference
    n_initial = len(store.arrays(DATA)["initial"])
    table = store.table("trajectories")
    asked: set[str] = set()
    out = []
    for r, saved, x, fit_ in round_models(store):
        rows = table[table["round"] == r]
        if rows.empty:
            continue
        f = fit_.model.embedding
        n = n_initial if ref.data == "initial" else len(fit_.latents)
        latents = fit_.latents[:n]
        curves = reference_curves(latents, ref, torch.Generator().manual_seed(
            derive_seed(cfg.seed, "reference", r)), x[:n])
        z = latents[torch.randperm(n, generator=torch.Generator().manual_seed(0))[:ref.nodes]]
        dist, _ = torch.cdist(z.double(), z.double()).fill_diagonal_(math.inf).topk(
            ref.knn, largest=False)  # (nodes, knn)
        median = float(dist[dist > 0].median())
        h = median / 4
        dense = [_dense(c.double(), h) for c in curves]
        a = along(f, torch.cat([p for p, _ in dense]).to(latents.dtype))
        ends = np.cumsum([0] + [len(p) for p, _ in dense])
        # per curve, as geoal.decision.calibrate: a tangent must not span two curves' join
        profiles = [Stretch().profile(a.part(i, j)) for i, j in zip(ends[:-1], ends[1:], strict=True)]
        scale = float(torch.cat(profiles).median())
        lengths = tuple(length for _, length in dense)
        ks = {c: max(1, round(c * median / h)) for c in windows}
        thresholds = {c: Threshold(None, scale, tuple(float(_windowed(p, k).max()) / scale
                                                      for p in profiles), lengths, ref.false_alarm)
                      for c, k in ks.items()}
        for _, row in rows.iterrows():
            name = row["pair"]
            g, length = _dense(torch.as_tensor(saved[f"{name}_points"]).double(), h)
            b = along(f, g.to(latents.dtype))
            p = Stretch().profile(b)
            out.append({"seed": cfg.seed, "round": r, "pair": name, "jump": row["max_angle_jump"],
                        "loop": row["ratio"], "limit": cfg.stream.rounds,
                        "in_distribution": name in IN_RANGE["pendulum"] or name in asked,
                        **{c: float(_windowed(p, ks[c]).max()) / scale / thresholds[c].at(length)
                           for c in windows}})
        asked |= set(rows.loc[rows["exceeds"].astype(bool), "pair"])
    return out


def _row(now: list[dict], key) -> dict:
    """One round's decisions under ``key`` as `pendulum_seeds.before_ok` / `after_ok` read a
    rounds row."""
    return {**{f"ratio_{d['pair']}": d[key] for d in now},
            **{f"max_angle_jump_{d['pair']}": d["jump"] for d in now}}


def patterns(decisions: list[dict], key) -> tuple[bool, bool | None]:
    """(before ok, after ok) of one run judged by ``key``'s ratios; after is None where the
    ratios flag other pairs than the loop did before the run ends."""
    rounds = sorted({d["round"] for d in decisions})
    before = before_ok(_row([d for d in decisions if d["round"] == 0], key))
    for r in rounds:
        now = [d for d in decisions if d["round"] == r]
        flags = [d[key] > 1 for d in now]
        if not any(flags):
            return before, after_ok(_row(now, key))
        if flags != [d["loop"] > 1 for d in now]:
            return before, None
        if r == now[0]["limit"]:
            return before, False
    return before, None


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--windows", nargs="+", type=float, default=[0.0, 0.5, 1.0, 2.0, 4.0],
                        help="window lengths in median k-NN edges (0: pointwise)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    runs = [run_decisions(folder, args.windows) for folder in args.folders]
    print("| window (median edges) | round-0 gaps flagged | smooth in-distribution flagged | "
          "bad in-distribution missed | before ok | after ok (exact) |")
    print("|---|---|---|---|---|---|")
    for key in ["loop", *args.windows]:
        every = [d for run in runs for d in run]
        gaps = [d for d in every if d["round"] == 0 and d["pair"] in GAPS]
        inside = [d for d in every if d["in_distribution"]]
        smooth = [d for d in inside if d["jump"] <= SMOOTH_DEG]
        bad = [d for d in inside if d["jump"] > SMOOTH_DEG]
        got = [patterns(run, key) for run in runs]
        known = [a for _, a in got if a is not None]
        print(f"| {'the loop (1 024 points)' if key == 'loop' else f'{key:g}'} | "
              f"{sum(d[key] > 1 for d in gaps)}/{len(gaps)} | "
              f"{sum(d[key] > 1 for d in smooth)}/{len(smooth)} | "
              f"{sum(d[key] <= 1 for d in bad)}/{len(bad)} | {sum(b for b, _ in got)}/{len(got)} | "
              f"{sum(known)}/{len(known)} |")


if __name__ == "__main__":
    main(sys.argv[1:])
