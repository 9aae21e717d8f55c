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

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree
from torch import nn

from geoal.errors import GeodesicError
from geoal.geometry.curve import curve_energy, resample, segment_lengths, straight_line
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
    tol: float = 1e-9
    """Stop ``discrete`` when a checkpoint improves the energy by less than this fraction."""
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
    (the given latents) or ``grid+knn`` (both, see `_graph`)."""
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


def _discrete(f: Map, start: torch.Tensor, opts: GeodesicOptions):
    """L-BFGS on the interior points; returns the lowest-energy curve and the trace."""
    z0, z1 = start[:1].detach(), start[-1:].detach()
    inner = start[1:-1].detach().clone().requires_grad_(True)  # (T-2, d)
    opt = torch.optim.LBFGS(
        [inner], lr=1.0, max_iter=opts.checkpoint_every, line_search_fn="strong_wolfe"
    )

    def energy() -> torch.Tensor:
        return curve_energy(f, torch.cat([z0, inner, z1]))

    def closure() -> torch.Tensor:
        opt.zero_grad()
        e = energy()
        e.backward()
        return e

    with torch.no_grad():
        trace = [float(energy())]
    best, best_e, iters = inner.detach().clone(), trace[0], 0
    for _ in range(max(opts.max_iter // opts.checkpoint_every, 1)):
        opt.step(closure)
        iters += opts.checkpoint_every
        with torch.no_grad():
            e = float(energy())
        trace.append(e)
        if e < best_e:
            improvement = (best_e - e) / max(abs(best_e), 1e-300)
            best, best_e = inner.detach().clone(), e
            if improvement < opts.tol:
                break
        else:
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


def _edge_weights(
    f: Map, nodes: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, m: int
) -> np.ndarray:
    """Length under f of the straight edges nodes[src] → nodes[dst], as m chords: (E,).

    f is evaluated once per node and once per interior subdivision point of each edge.
    """
    with torch.no_grad():
        y_nodes = torch.cat([f(c) for c in nodes.split(16384)])  # (N, D)
        a, b = nodes[src], nodes[dst]
        if m > 1:
            s = torch.linspace(0, 1, m + 1, dtype=nodes.dtype)[1:-1].view(1, -1, 1)
            inner = (a.unsqueeze(1) + s * (b - a).unsqueeze(1)).reshape(-1, nodes.shape[-1])
            y_inner = torch.cat([f(c) for c in inner.split(16384)]).view(len(a), m - 1, -1)
            y = torch.cat([y_nodes[src].unsqueeze(1), y_inner, y_nodes[dst].unsqueeze(1)], 1)
        else:
            y = torch.stack([y_nodes[src], y_nodes[dst]], 1)  # (E, 2, D)
    return (y[:, 1:] - y[:, :-1]).norm(dim=-1).sum(-1).double().numpy()


def _grid(
    z0: torch.Tensor, z1: torch.Tensor, latents: torch.Tensor | None, opts: GeodesicOptions
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
    """A 2-D grid over the ends and latents with an 8 + 8-neighbour stencil.

    Returns:
        nodes (n², 2), edge sources (E,), edge targets (E,), cell size.
    """
    ends = torch.stack([z0, z1])  # (2, d)
    box = ends if latents is None else torch.cat([ends, latents.to(z0.dtype)])
    lo, hi = box.min(0).values, box.max(0).values
    pad = opts.grid_pad * float((hi - lo).max().clamp(min=1e-6))
    if z0.shape[0] != 2:
        raise GeodesicError("the grid graph is 2-D; use graph='knn' for other latent dimensions")
    n = opts.grid_size
    axes = [torch.linspace(float(lo[i]) - pad, float(hi[i]) + pad, n, dtype=z0.dtype) for i in range(2)]
    gi, gj = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    nodes = torch.stack([axes[0][gi.flatten()], axes[1][gj.flatten()]], 1)  # (n², 2)
    src, dst = [], []
    for di, dj in [(1, 0), (0, 1), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1)]:
        ok = (gi + di < n) & (gj + dj >= 0) & (gj + dj < n)
        a = (gi * n + gj)[ok]
        src.append(a)
        dst.append(a + di * n + dj)
    cell = float(max(axes[0][1] - axes[0][0], axes[1][1] - axes[1][0]))
    return nodes, torch.cat(src), torch.cat(dst), cell


def _knn_edges(nodes: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Each node to its k nearest other nodes (a k-d tree, so N need not fit N² memory)."""
    k = min(k, len(nodes) - 1)
    _, nbr = cKDTree(nodes.double().numpy()).query(nodes.double().numpy(), k=k + 1)
    nbr = torch.as_tensor(nbr[:, 1:], dtype=torch.long)  # (N, k), self dropped
    return torch.arange(len(nodes)).repeat_interleave(k), nbr.flatten()


def _graph(
    f: Map, z0: torch.Tensor, z1: torch.Tensor, latents: torch.Tensor | None, opts: GeodesicOptions
) -> torch.Tensor:
    """Dijkstra on a grid, k-NN or grid ∪ k-NN latent graph; returns the path's nodes (P, d).

    ``grid+knn``: the grid's nodes and stencil edges plus k-NN edges over the grid nodes and the
    latents together — the latents let the path follow thin data manifolds that the grid cuts
    across, and the grid keeps data islands connected through the empty space between them.
    """
    ends = torch.stack([z0, z1])  # (2, d)
    attach_radius, attach_k = None, None
    if opts.graph in ("grid", "grid+knn"):
        nodes, src, dst, cell = _grid(z0, z1, latents, opts)
        attach_radius = 1.5 * cell
        if opts.graph == "grid+knn":
            if latents is None or len(latents) < 2:
                raise GeodesicError("graph='grid+knn' needs latents=(N, d) training latents")
            nodes = torch.cat([nodes, latents.to(z0.dtype)])
            ks, kd = _knn_edges(nodes, opts.knn)
            src, dst = torch.cat([src, ks]), torch.cat([dst, kd])
            attach_radius, attach_k = None, opts.knn
    elif opts.graph == "knn":
        if latents is None or len(latents) < 2:
            raise GeodesicError("graph='knn' needs latents: pass latents=(N, d) training latents")
        nodes = latents.to(z0.dtype)
        src, dst = _knn_edges(nodes, opts.knn)
        attach_k = min(opts.knn, len(nodes) - 1)
    else:
        raise GeodesicError(f"unknown graph {opts.graph!r}: use 'grid', 'knn' or 'grid+knn'")
    N = len(nodes)
    # attach z0 (node N) and z1 (node N + 1) to the graph
    for e, z in enumerate((z0, z1)):
        d = (nodes - z).norm(dim=1)
        if attach_k is None:
            near = (d <= attach_radius).nonzero().flatten()
        else:
            near = d.topk(attach_k, largest=False).indices
        src = torch.cat([src, torch.full_like(near, N + e)])
        dst = torch.cat([dst, near])
    allnodes = torch.cat([nodes, ends])
    w = _edge_weights(f, allnodes, src, dst, opts.edge_subdivisions)
    w = np.maximum(w, 1e-300)  # scipy drops explicit zeros
    graph = coo_matrix((w, (src.numpy(), dst.numpy())), shape=(N + 2, N + 2)).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=N, return_predecessors=True)
    if not np.isfinite(dist[N + 1]):
        raise GeodesicError(
            f"start and end are not connected in the {opts.graph} graph "
            f"({N} nodes{'' if attach_k is None else f', k = {attach_k}'}): "
            "raise GeodesicOptions.knn, or use graph='grid'"
        )
    path = [N + 1]
    while path[-1] != N:
        path.append(int(pred[path[-1]]))
    return allnodes[torch.as_tensor(path[::-1])]


# ---------------------------------------------------------------------------- entry point


def geodesic(
    f: Map,
    z0: torch.Tensor,
    z1: torch.Tensor,
    method: str = "graph+discrete",
    n_points: int = 32,
    latents: torch.Tensor | None = None,
    options: GeodesicOptions | None = None,
) -> Geodesic:
    """Shortest curve from z0 to z1 under the pull-back metric of f.

    Args:
        f: (B, d) → (B, D) differentiable map (e.g. ``model.embedding``).
        z0, z1: (d,) end points.
        method: one of ``graph+discrete`` (default), ``discrete``, ``nn``, ``graph``.
        n_points: T, points of the returned curve (and of the energy being minimised).
        latents: (N, d) training latents: they set the grid's box, or are the k-NN graph.
        options: solver settings.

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
        path = resample(_graph(f, z0, z1, latents, opts), n_points, f=f)
        path_length = _dense_length(f, path, opts)
        if path_length < line_length:
            start, start_length = path, path_length
    iters, trace = 0, []
    if method in ("graph+discrete", "discrete"):
        curve, iters, trace = _discrete(f, start, opts)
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
