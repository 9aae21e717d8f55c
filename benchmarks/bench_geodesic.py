"""Geodesics: length and time of each geoal method vs stochman's
`EmbeddedManifold.connecting_geodesic` (cubic spline, Adam) and vs a dense graph reference.

Every curve's length is measured the same way: resampled to 1024 points equally spaced in
latent arc length, then Σ‖f(p_{i+1}) − f(p_i)‖.

Run: .venv/bin/pip install -c constraints.txt stochman && .venv/bin/python benchmarks/bench_geodesic.py
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch
from stochman.manifold import EmbeddedManifold

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import toy_model  # noqa: E402

from geoal.geometry import GeodesicOptions, curve_length, geodesic, resample  # noqa: E402

METHODS = ["graph+discrete", "discrete", "nn", "graph"]


class Embedded(EmbeddedManifold):
    """stochman's view of our map f: it asks only for `embed` of (B, N, d) points."""

    def __init__(self, f):
        self.f = f

    def embed(self, points: torch.Tensor, jacobian: bool = False):
        shape = points.shape
        y = self.f(points.reshape(-1, shape[-1]))
        return y.reshape(*shape[:-1], -1)


def dense_length(f, points: torch.Tensor) -> float:
    return curve_length(f, resample(points.detach(), 1024))


def stochman_geodesic(f, z0, z1):
    t0 = time.perf_counter()
    curve, _ = Embedded(f).connecting_geodesic(z0.view(1, -1), z1.view(1, -1))
    seconds = time.perf_counter() - t0
    with torch.no_grad():
        pts = curve(torch.linspace(0, 1, 1024, dtype=z0.dtype)).reshape(-1, z0.shape[-1])
    return dense_length(f, pts), seconds


def random_mlp(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(2, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(),
        torch.nn.Linear(64, 10),
    )
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def cases():
    model, z_train = toy_model()
    g = torch.Generator().manual_seed(0)
    idx = torch.randint(len(z_train), (6, 2), generator=g)
    for i, (a, b) in enumerate(idx.tolist()):
        yield f"toy model #{i}", model.embedding, z_train[a], z_train[b], z_train
    for seed in range(3):
        f = random_mlp(seed)
        for j in range(2):
            z0, z1 = torch.rand(2, 2, generator=g) * 4 - 2
            yield f"random MLP {seed}.{j}", f, z0, z1, None


def main() -> None:
    torch.set_num_threads(2)
    rows = []
    for name, f, z0, z1, latents in cases():
        s_len, s_sec = stochman_geodesic(f, z0, z1)
        ref = geodesic(f, z0, z1, method="graph", latents=latents,
                       options=GeodesicOptions(grid_size=160)).length
        row = {"case": name, "stochman": (s_len, s_sec), "dense graph (160²)": (ref, None)}
        for m in METHODS:
            geo = geodesic(f, z0, z1, method=m, latents=latents)
            row[m] = (geo.length, geo.seconds)
        rows.append(row)
        print(name, {k: round(v[0] / s_len, 3) for k, v in row.items() if k != "case"}, file=sys.stderr)

    cols = ["stochman", "dense graph (160²)", *METHODS]
    print("Per case: length relative to stochman's curve (lower is shorter)")
    print("| case | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for r in rows:
        s = r["stochman"][0]
        print(f"| {r['case']} | " + " | ".join(f"{r[c][0] / s:.3f}" for c in cols) + " |")
    print()
    print("Summary over all cases")
    print("| method | median length / stochman | worst | median seconds |")
    print("|---|---|---|---|")
    for c in cols:
        ratios = [r[c][0] / r["stochman"][0] for r in rows]
        secs = [r[c][1] for r in rows if r[c][1] is not None]
        med_s = f"{statistics.median(secs):.3f}" if secs else "—"
        print(f"| {c} | {statistics.median(ratios):.3f} | {max(ratios):.3f} | {med_s} |")


if __name__ == "__main__":
    main()
