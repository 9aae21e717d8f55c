"""Geodesics: shortest curves between two latents under the pull-back metric of f.

`geodesic(f, z0, z1, method=...)` minimises a discretised energy
E = (T − 1) Σ ‖f(p_{i+1}) − f(p_i)‖² of a curve (see `geoal.geometry.curve`) and reports the
length.

Methods:

* ``nn`` — the paper's solver (Section methods-geodesic): a small network curve with the ends
  fixed by construction, γ(t) = (1 − t) z0 + t z1 + t (1 − t) g_θ(t), trained with Adam on E.
* ``discrete`` — the T − 2 interior points of a piecewise-linear curve, optimised by
  Levenberg–Marquardt (Gauss–Newton with damping) on the energy of the curve subdivided into
  ``energy_subdivisions`` chords per segment, from the straight line.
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
from geoal.geometry.curve import (
    curve_energy,
    resample,
    segment_lengths,
    straight_line,
    subdivide,
)
from geoal.geometry.graph import LatentGraph
from geoal.geometry.metric import (
    METRIC_EPS,
    Map,
    half_logdet_of_jacobian,
    value_and_jacobian,
)

METHODS = ("graph+discrete", "discrete", "nn", "graph")


@dataclass(frozen=True)
class GeodesicOptions:
    """Solver settings, one default each (no solver hard-codes its own)."""

    mf_points: int = 1024
    """Points at which length and MF are evaluated, equally spaced in latent arc length; the
    MF spacing is (latent length) / (mf_points − 1) and is reported with the result."""
    max_iter: int = 50
    """Levenberg–Marquardt iterations of ``discrete``, at most."""
    tol: float = 1e-3
    """``discrete`` stops after an iteration that lowers the energy by less than this fraction
    (the dense length then moves by less than a tenth of that)."""
    length_tol: float = 5e-3
    """``discrete`` also stops once the length has settled: after an iteration that shortens
    the curve by less than this fraction (and does not lengthen it) while lowering the energy
    by less than twice it. The length is read at the subdivided points the energy is evaluated
    at (the same pass of f). The energy keeps falling for iterations after the length has
    settled, while the points only respace along the curve; an energy still falling fast, or
    a curve growing longer, is the curve still moving (`benchmarks/bench_decision.py` gives the
    length and time against the energy's stop alone). 0 stops by the energy alone."""
    energy_subdivisions: int = 4
    """Chords per segment of the energy ``discrete`` minimises (`_discrete`); 1 is the energy
    of the T points alone."""
    trace_every: int = 100
    """Adam steps of ``nn`` between entries of its energy trace."""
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
    """Energy of ``points`` subdivided into ``energy_subdivisions`` chords per segment (what
    ``discrete`` minimises; `geoal.geometry.curve.curve_energy` of `subdivide`)."""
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
    """Dense resampling: length under f, and MF, at ``mf_points`` latent-equispaced points —
    both from one pass of f and its Jacobian (`value_and_jacobian`), G formed in float64
    (`half_logdet_of_jacobian`). A `geoal.model.Embedding` evaluates J in the curve's dtype
    (float32 for a trained model) rather than in float64 as the MF maps do: the max MF along a
    curve is a well-conditioned G, and the pass is 2× cheaper."""
    dense = resample(points.detach(), opts.mf_points)  # (M, d)
    with torch.no_grad():
        y, J = value_and_jacobian(f, dense)  # (M, D), (M, D, d)
        length = float((y[1:] - y[:-1]).norm(dim=-1).sum())
        mf = torch.exp(half_logdet_of_jacobian(J, eps=opts.metric_eps))
    step = (dense[1:] - dense[:-1]).norm(dim=-1)
    cum = torch.cat([step.new_zeros(1), step.cumsum(0)])
    total = float(cum[-1])
    t = cum / total if total > 0 else torch.linspace(0, 1, len(dense))
    return length, t, mf, total / (opts.mf_points - 1)


def _dense_length(f: Map, points: torch.Tensor, opts: GeodesicOptions) -> float:
    with torch.no_grad():
        return float(segment_lengths(f, resample(points.detach(), opts.mf_points)).sum())


# ---------------------------------------------------------------------------- solvers


def _block_system(J: torch.Tensor, r: torch.Tensor, s: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Gauss–Newton system of the subdivided energy in the interior points of a (T, d) curve
    (the curve energy of paper Section methods-geodesic, discretised as in `geoal.geometry.curve`;
    Gauss–Newton is geoal's solver, not the paper's network curve).

    Residual m of the subdivided curve q = `subdivide`(p, s) is r_m = f(q_{m+1}) − f(q_m); it
    lies on segment k = m // s, between the fractions a0 = (m mod s)/s and a1 = a0 + 1/s, so
    ∂r_m/∂p_k = (1 − a1) J(q_{m+1}) − (1 − a0) J(q_m) and ∂r_m/∂p_{k+1} = a1 J(q_{m+1}) − a0 J(q_m):
    every residual touches two consecutive points, and H = Σ_m L_mᵀ L_m is block-tridiagonal.

    Args:
        J: (M, D, d) Jacobians at the M = (T − 1) s + 1 subdivided points, float64.
        r: (M − 1, D) residuals, float64.
        s: chords per segment.

    Returns:
        H ((T − 2) d, (T − 2) d) and the gradient g ((T − 2) d,) of ½ Σ ‖r_m‖².
    """
    R, d = len(r), J.shape[-1]
    T = R // s + 1
    a0 = torch.arange(s, dtype=J.dtype).div(s).repeat(T - 1).view(R, 1, 1)  # (R, 1, 1)
    a1 = a0 + 1.0 / s
    seg = torch.arange(T - 1).repeat_interleave(s)  # (R,)
    L = torch.cat([(1 - a1) * J[1:] - (1 - a0) * J[:-1], a1 * J[1:] - a0 * J[:-1]], 2)  # (R, D, 2d)
    LtL = L.transpose(1, 2) @ L  # (R, 2d, 2d)
    Ltr = (L.transpose(1, 2) @ r.unsqueeze(-1)).squeeze(-1)  # (R, 2d)
    H = J.new_zeros(T, T, d, d)
    g = J.new_zeros(T, d)
    for bi in range(2):
        g.index_add_(0, seg + bi, Ltr[:, bi * d:(bi + 1) * d])
        for bj in range(2):
            H.index_put_((seg + bi, seg + bj), LtL[:, bi * d:(bi + 1) * d, bj * d:(bj + 1) * d],
                         accumulate=True)
    n = (T - 2) * d  # the ends are fixed
    return H[1:-1, 1:-1].permute(0, 2, 1, 3).reshape(n, n), g[1:-1].reshape(n)


def _discrete(f: Map, start: torch.Tensor, opts: GeodesicOptions):
    """Levenberg–Marquardt on the interior points, from ``start``, minimising the energy of the
    curve subdivided into ``opts.energy_subdivisions`` chords per segment (`subdivide`).

    The energy is a sum of squares, so Gauss–Newton's H = Σ LᵀL (`_block_system`) uses the
    Jacobians only, and converges in a few iterations where L-BFGS on the same energy takes
    hundreds of evaluations. A step is kept only if it lowers the energy (the damping λ grows
    until one does, Nielsen's update after one that does); the solver stops when a step lowers
    the energy by less than the fraction ``opts.tol``, or when no damping finds a lower energy.

    Subdividing is a choice of discretisation: the energy of the T points alone (s = 1) rewards
    curves whose chords jump across regions where f bends — the chord of a curved image is shorter
    than the image — and its minimum can be longer, measured densely, than its start (on the
    pendulum's round-0 model A1→A2 went from 12.3 to 12.5 while its dense length passed 11.4 on
    the way). With four chords per segment the dense length falls with the energy
    (`benchmarks/bench_decision.py`).

    Returns:
        The curve (T, d), the iterations run, and the energy after each of them.
    """
    s = opts.energy_subdivisions
    p = start.detach().clone()
    T, d = p.shape
    scale = (T - 1) * s  # the energy's factor: (M − 1) Σ ‖r_m‖²

    def measured(y: torch.Tensor) -> tuple[float, float]:  # (M, D) f at the subdivided points
        r = y[1:] - y[:-1]
        return scale * float(r.pow(2).sum()), float(r.norm(dim=-1).sum())  # energy, length

    def evaluate(points: torch.Tensor) -> tuple[float, float]:  # energy, length of a trial curve
        with torch.no_grad():
            return measured(f(subdivide(points, s)).double())

    def linearise(points: torch.Tensor):  # f and J at the subdivided points, float64
        with torch.no_grad():
            y, J = value_and_jacobian(f, subdivide(points, s))  # (M, D), (M, D, d)
        return y.double(), J.double()

    y, J = linearise(p)
    e, length = measured(y)
    trace, lam, iters = [e], None, 0
    while iters < opts.max_iter and T > 2:
        H, g = _block_system(J, y[1:] - y[:-1], s)
        if lam is None:
            lam = 1e-4 * float(H.diagonal().mean().clamp(min=1e-300))
        step, (e_step, length_step), lam = _damped_step(
            H, g, lam, lambda delta, p=p: evaluate(_moved(p, delta)), (e, length), scale)
        if step is None:  # no damping lowers the energy: a minimum to working precision
            break
        iters += 1
        decrease, shortening = (e - e_step) / e, (length - length_step) / length
        p, e, length = _moved(p, step), e_step, length_step
        trace.append(e)
        settled = 0 <= shortening < opts.length_tol and decrease < 2 * opts.length_tol
        if decrease < opts.tol or settled:
            break
        y, J = linearise(p)
    return p, iters, trace


def _moved(p: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """The curve p (T, d) with its interior points moved by ``delta`` ((T − 2) d,)."""
    out = p.clone()
    out[1:-1] += delta.view(len(p) - 2, -1).to(p.dtype)
    return out


def _damped_step(H: torch.Tensor, g: torch.Tensor, lam: float, evaluate, current: tuple,
                 scale: float):
    """One Levenberg–Marquardt step: solve (H + λI) δ = −g, raising λ (by 2, 4, 8, … ×) until
    ``evaluate(δ)`` — (energy, anything measured with it) — has an energy below the current
    one, ``current[0]``; after a step that does, λ follows Nielsen's update from the ratio of
    the actual to the predicted decrease.

    Returns:
        (δ, what ``evaluate(δ)`` returned, the next λ), or (None, ``current``, λ) when no
        damping below 1e300 finds a lower energy.
    """
    eye = torch.eye(len(g), dtype=H.dtype)
    e, grow = current[0], 2.0
    while lam < 1e300:
        delta = torch.linalg.solve(H + lam * eye, -g)  # (n,)
        trial = evaluate(delta)
        if trial[0] < e:
            gain = float(-(g @ delta) - 0.5 * delta @ (H @ delta))  # of ½ Σ ‖r‖²
            rho = (e - trial[0]) / (2 * scale * max(gain, 1e-300))  # actual / predicted
            return delta, trial, lam * max(1 / 3, 1 - (2 * rho - 1) ** 3)
        lam, grow = lam * grow, grow * 2
    return None, current, lam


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
        if step % opts.trace_every == 0:
            trace.append(value)
        if step == opts.nn_steps:
            break
        opt.zero_grad()
        e.backward()
        opt.step()
    return best, opts.nn_steps, trace


# ---------------------------------------------------------------------------- entry point


def _start(f: Map, z0: torch.Tensor, z1: torch.Tensor, method: str, n_points: int,
           latents: torch.Tensor | None, opts: GeodesicOptions, graph: LatentGraph | None):
    """The curve a method starts from, (n_points, d), and its dense length: the straight line,
    or for the ``graph`` methods the graph path where it is shorter."""
    line = straight_line(z0, z1, n_points)
    start, start_length = line, _dense_length(f, line, opts)
    if method.startswith("graph"):
        if graph is None:
            graph = LatentGraph.build(f, latents, opts, ends=torch.stack([z0, z1]))
        path = resample(graph.path(z0, z1), n_points, f=f)
        if (path_length := _dense_length(f, path, opts)) < start_length:
            start, start_length = path, path_length
    return start, start_length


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
    start, start_length = _start(f, z0, z1, method, n_points, latents, opts, graph)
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
    if method in ("graph+discrete", "discrete") and curve is not start:
        energy = trace[-1]  # `_discrete`'s last energy is the returned curve's
    else:
        with torch.no_grad():
            energy = float(curve_energy(f, subdivide(curve, opts.energy_subdivisions)))
    return Geodesic(points=curve.detach(), length=length, energy=energy, t=t, mf=mf,
                    mf_spacing=spacing, method=method, iterations=iters,
                    seconds=time.perf_counter() - t0, start_length=start_length,
                    energy_trace=trace)
