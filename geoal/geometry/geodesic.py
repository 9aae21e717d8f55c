"""Geodesics: shortest curves between two latents under the pull-back metric of f.

`geodesic(f, z0, z1, method=...)` minimises the discretised energy
E = (T − 1) Σ ‖f(p_{i+1}) − f(p_i)‖² (see `geoal.geometry.curve`) and reports the length.

Methods:

* ``nn`` — the paper's solver (Section methods-geodesic): a small network curve with the ends
  fixed by construction, γ(t) = (1 − t) z0 + t z1 + t (1 − t) g_θ(t), trained with Adam on E.
* ``discrete`` — the T − 2 interior points of a piecewise-linear curve, optimised on E by
  L-BFGS with a strong-Wolfe line search, from the straight line.
* ``graph`` — Dijkstra on a latent graph whose edges are weighted by their length under f: a
  grid over a box (default), or the k-NN graph of given latents.
* ``graph+discrete`` (default) — the graph path as warm start, refined by ``discrete``.

Every method starts from (or is compared with) the straight line, and no method returns a
curve longer than the one it started from: the length is measured densely (``mf_points``
points equally spaced in latent arc length) under f, the same way for every method.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from torch import nn

from geoal.errors import GeodesicError
from geoal.geometry.curve import curve_energy, resample, segment_lengths, straight_line
from geoal.geometry.graph import LatentGraph
from geoal.geometry.metric import METRIC_EPS, Map, log_magnification_factor

METHODS = ("graph+discrete", "discrete", "nn", "graph")


@dataclass(frozen=True)
class GeodesicOptions:
    """Solver settings, one default each (no solver hard-codes its own)."""

    mf_points: int = 1024
    """Points at which length and MF are evaluated, equally spaced in latent arc length; the
    MF spacing is (latent length) / (mf_points − 1) and is reported with the result."""
    max_iter: int = 300
    """L-BFGS iterations of ``discrete`` (in total)."""
    checkpoint_every: int = 10
    """Iterations between energy checkpoints (``discrete``) / ×10 steps (``nn``)."""
    tol: float = 1e-4
    """A checkpoint of ``discrete`` counts as shorter when it shortens the dense length by at
    least this fraction."""
    patience: int = 5
    """Stop ``discrete`` after this many checkpoints in a row that were not shorter."""
    nn_steps: int = 1500
    """Adam steps of ``nn``."""
    nn_lr: float = 1e-2
    """Adam learning rate of ``nn``."""
    nn_width: int = 32
    """Width of the two tanh layers of g_θ in ``nn``."""
    seed: int = 0
    """Seed of g_θ's initialisation in ``nn`` (the caller's global RNG is left untouched)."""
    graph: str = "grid"
    """Latent graph of ``graph``: ``grid`` (a box around the ends and the latents), ``knn``
    (the given latents) or ``grid+knn`` (both, see `geoal.geometry.graph.LatentGraph.build`)."""
    grid_size: int = 48
    """Grid nodes per axis."""
    grid_pad: float = 0.25
    """Padding of the grid box, as a fraction of its largest side."""
    knn: int = 8
    """Neighbours per node of the ``knn`` graph."""
    edge_subdivisions: int = 2
    """Chords per edge when weighting an edge by its length under f."""
    metric_eps: float = METRIC_EPS
    """Floor on G for the MF along the curve (see `geoal.geometry.metric.half_logdet`)."""


@dataclass
class Geodesic:
    """A computed geodesic and what was measured along it."""

    points: torch.Tensor
    """(T, d) the curve's points, z0 first and z1 last."""
    length: float
    """Length under f, measured on the dense resampling."""
    energy: float
    """Discretised energy of ``points``: (T − 1) Σ ‖f(p_{i+1}) − f(p_i)‖²."""
    t: torch.Tensor
    """(M,) parameter of the dense samples: fraction of latent arc length, 0 … 1."""
    mf: torch.Tensor
    """(M,) magnification factor at the dense samples."""
    mf_spacing: float
    """Latent distance between consecutive MF samples."""
    method: str
    """Solver used."""
    iterations: int
    """Optimiser iterations (0 for a pure graph path)."""
    seconds: float
    """Wall time."""
    start_length: float
    """Length of the curve the solver started from (straight line or graph path)."""
    energy_trace: list[float] = field(default_factory=list)
    """Energy at the solver's checkpoints."""

    @property
    def max_mf(self) -> float:
        """Largest MF along the curve."""
        return float(self.mf.max())


# ---------------------------------------------------------------------------- measuring


def _measure(f: Map, points: torch.Tensor, opts: GeodesicOptions):
    """Dense resampling: length under f, and MF, at ``mf_points`` latent-equispaced points."""
    dense = resample(points.detach(), opts.mf_points)  # (M, d)
    with torch.no_grad():
        length = float(segment_lengths(f, dense).sum())
        mf = torch.exp(log_magnification_factor(f, dense, eps=opts.metric_eps))
    step = (dense[1:] - dense[:-1]).norm(dim=-1)
    cum = torch.cat([step.new_zeros(1), step.cumsum(0)])
    total = float(cum[-1])
    t = cum / total if total > 0 else torch.linspace(0, 1, len(dense))
    return length, t, mf, total / (opts.mf_points - 1)


def _dense_length(f: Map, points: torch.Tensor, opts: GeodesicOptions) -> float:
    with torch.no_grad():
        return float(segment_lengths(f, resample(points.detach(), opts.mf_points)).sum())


# ---------------------------------------------------------------------------- solvers


def _discrete(f: Map, start: torch.Tensor, start_length: float, opts: GeodesicOptions):
    """L-BFGS on the interior points, from ``start``.

    Every ``checkpoint_every`` iterations the curve's dense length (the length `geodesic`
    reports) is measured; the curve with the shortest one is kept, and the solver stops after
    ``patience`` checkpoints in a row that did not shorten it by ``tol``. Lowering the energy of
    T points further can cut corners between them through high-MF regions and lengthen the dense
    curve: on the pendulum's round-0 model, 300 iterations took A2→A3 from 42.6 to 82 while its
    shortest checkpoint, the third, was 42.2 (`benchmarks/bench_decision.py`).

    Returns:
        The kept curve (T, d), the iterations run, and the energy at each checkpoint.
    """
    z0, z1 = start[:1].detach(), start[-1:].detach()
    inner = start[1:-1].detach().clone().requires_grad_(True)  # (T-2, d)
    opt = torch.optim.LBFGS(
        [inner], lr=1.0, max_iter=opts.checkpoint_every, line_search_fn="strong_wolfe"
    )

    def curve() -> torch.Tensor:
        return torch.cat([z0, inner, z1])

    def closure() -> torch.Tensor:
        opt.zero_grad()
        e = curve_energy(f, curve())
        e.backward()
        return e

    with torch.no_grad():
        trace = [float(curve_energy(f, curve()))]
    best, best_len, iters, waited = inner.detach().clone(), start_length, 0, 0
    for _ in range(max(opts.max_iter // opts.checkpoint_every, 1)):
        opt.step(closure)
        iters += opts.checkpoint_every
        with torch.no_grad():
            trace.append(float(curve_energy(f, curve())))
        length = _dense_length(f, curve(), opts)
        if length < best_len * (1 - opts.tol):
            best, best_len, waited = inner.detach().clone(), length, 0
        else:
            waited += 1
            if waited >= opts.patience:
                break
    return torch.cat([z0, best, z1]), iters, trace


class _CurveNet(nn.Module):
    """γ(t) = (1 − t) z0 + t z1 + t (1 − t) g_θ(t): the ends are fixed by construction."""

    def __init__(self, z0: torch.Tensor, z1: torch.Tensor, width: int):
        super().__init__()
        d = z0.shape[-1]
        self.z0, self.z1 = z0, z1
        self.g = nn.Sequential(
            nn.Linear(1, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh(), nn.Linear(width, d)
        ).to(z0.dtype)
        nn.init.zeros_(self.g[-1].weight)  # start at the straight line
        nn.init.zeros_(self.g[-1].bias)

    def forward(self, t: torch.Tensor) -> torch.Tensor:  # (T,) → (T, d)
        t = t.unsqueeze(-1)
        return (1 - t) * self.z0 + t * self.z1 + t * (1 - t) * self.g(t)


def _nn(f: Map, z0: torch.Tensor, z1: torch.Tensor, n_points: int, opts: GeodesicOptions):
    """The paper's neural-network curve, Adam on the discretised energy."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(opts.seed)
        net = _CurveNet(z0, z1, opts.nn_width)
    t = torch.linspace(0, 1, n_points, dtype=z0.dtype)
    opt = torch.optim.Adam(net.parameters(), lr=opts.nn_lr)
    trace: list[float] = []
    best, best_e = None, float("inf")
    for step in range(opts.nn_steps + 1):
        e = curve_energy(f, net(t))
        value = float(e.detach())
        if value < best_e:
            best, best_e = net(t).detach().clone(), value
        if step % (10 * opts.checkpoint_every) == 0:
            trace.append(value)
        if step == opts.nn_steps:
            break
        opt.zero_grad()
        e.backward()
        opt.step()
    return best, opts.nn_steps, trace


# ---------------------------------------------------------------------------- entry point


def geodesic(
    f: Map,
    z0: torch.Tensor,
    z1: torch.Tensor,
    method: str = "graph+discrete",
    n_points: int = 32,
    latents: torch.Tensor | None = None,
    options: GeodesicOptions | None = None,
    graph: LatentGraph | None = None,
) -> Geodesic:
    """Shortest curve from z0 to z1 under the pull-back metric of f.

    Args:
        f: (B, d) → (B, D) differentiable map (e.g. ``model.embedding``).
        z0, z1: (d,) end points.
        method: one of ``graph+discrete`` (default), ``discrete``, ``nn``, ``graph``.
        n_points: T, points of the returned curve (and of the energy being minimised).
        latents: (N, d) training latents: they set the grid's box, or are the k-NN graph.
        options: solver settings.
        graph: a `LatentGraph` of f built before (shared by the pairs of a round); None builds
            one for this pair (its box covering z0, z1 and ``latents``).

    Returns:
        The `Geodesic` (points, length, energy, MF along the curve, timing).

    Raises:
        GeodesicError: unknown method, or start and end not connected in the graph.
    """
    opts = options or GeodesicOptions()
    if method not in METHODS:
        raise GeodesicError(f"unknown geodesic method {method!r}: use one of {', '.join(METHODS)}")
    if n_points < 3:
        raise GeodesicError("n_points must be at least 3")
    z0, z1 = z0.detach().flatten(), z1.detach().flatten()
    t0 = time.perf_counter()
    line = straight_line(z0, z1, n_points)
    line_length = _dense_length(f, line, opts)
    start, start_length = line, line_length
    if method.startswith("graph"):
        if graph is None:
            graph = LatentGraph.build(f, latents, opts, ends=torch.stack([z0, z1]))
        path = resample(graph.path(z0, z1), n_points, f=f)
        path_length = _dense_length(f, path, opts)
        if path_length < line_length:
            start, start_length = path, path_length
    iters, trace = 0, []
    if method in ("graph+discrete", "discrete"):
        curve, iters, trace = _discrete(f, start, start_length, opts)
    elif method == "nn":
        curve, iters, trace = _nn(f, z0, z1, n_points, opts)
    else:
        curve = start
    length, t, mf, spacing = _measure(f, curve, opts)
    if length > start_length:  # never return a curve longer than the one it started from
        curve = start
        length, t, mf, spacing = _measure(f, curve, opts)
    with torch.no_grad():
        energy = float(curve_energy(f, curve))
    return Geodesic(
        points=curve.detach(),
        length=length,
        energy=energy,
        t=t,
        mf=mf,
        mf_spacing=spacing,
        method=method,
        iterations=iters,
        seconds=time.perf_counter() - t0,
        start_length=start_length,
        energy_trace=trace,
    )
