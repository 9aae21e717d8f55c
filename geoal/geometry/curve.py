"""Discrete curves in latent space and their length and energy under a map f.

A curve is a (T, d) tensor of points p_0..p_{T-1}, read as the piecewise-linear curve through
them. Under f the curve's length (paper eq. length_final, discretised) and energy are

    L = Σ_i ‖f(p_{i+1}) − f(p_i)‖,        E = (T − 1) Σ_i ‖f(p_{i+1}) − f(p_i)‖²,

with E ≥ L² and equality iff the points are equally spaced under f; minimising E over the
interior points gives a constant-speed geodesic. `subdivide` puts s − 1 points on each segment,
so that the energy of the subdivided curve sums s chords per segment under f.
"""

from __future__ import annotations

import torch

from geoal.geometry.metric import Map


def segment_lengths(f: Map, points: torch.Tensor) -> torch.Tensor:
    """‖f(p_{i+1}) − f(p_i)‖ for a curve (T, d) → (T − 1,)."""
    y = f(points)  # (T, D)
    return (y[1:] - y[:-1]).norm(dim=-1)


def curve_length(f: Map, points: torch.Tensor) -> float:
    """Σ ‖f(p_{i+1}) − f(p_i)‖ of a curve (T, d)."""
    with torch.no_grad():
        return float(segment_lengths(f, points).sum())


def curve_energy(f: Map, points: torch.Tensor) -> torch.Tensor:
    """(T − 1) Σ ‖f(p_{i+1}) − f(p_i)‖², differentiable in the points: (T, d) → ()."""
    y = f(points)  # (T, D)
    return (points.shape[0] - 1) * (y[1:] - y[:-1]).pow(2).sum()


def subdivide(points: torch.Tensor, s: int) -> torch.Tensor:
    """The curve (T, d) with s − 1 equally spaced points inserted on each segment:
    ((T − 1) s + 1, d), a linear function of the points (s = 1 returns them)."""
    if s == 1:
        return points
    a = torch.arange(s, dtype=points.dtype, device=points.device).div(s).view(1, s, 1)  # (1, s, 1)
    inner = points[:-1].unsqueeze(1) + a * (points[1:] - points[:-1]).unsqueeze(1)  # (T−1, s, d)
    return torch.cat([inner.reshape(-1, points.shape[1]), points[-1:]])


def resample(points: torch.Tensor, n: int, f: Map | None = None) -> torch.Tensor:
    """n points along the piecewise-linear curve, equally spaced in arc length.

    Args:
        points: (T, d) curve.
        n: number of output points (≥ 2); the end points are kept.
        f: if given, equal spacing of the length under f (of the segments' chords), otherwise
            in latent (Euclidean) arc length.

    Returns:
        (n, d) points.
    """
    with torch.no_grad():
        seg = segment_lengths(f, points) if f is not None else (points[1:] - points[:-1]).norm(dim=-1)
    return _equal_spacing(points, n, seg.to(points.dtype))[0]


def _equal_spacing(points: torch.Tensor, n: int, seg: torch.Tensor):
    """n points equally spaced in the cumulative ``seg`` (T − 1,) along ``points`` (T, d):
    the points (n, d), and for each the segment it lies on (its end index, (n,)) and where on
    it (0 … 1, (n,))."""
    cum = torch.cat([seg.new_zeros(1), seg.cumsum(0)])  # (T,)
    total = cum[-1]
    if total <= 0:
        return points[:1].expand(n, -1).clone(), torch.ones(n, dtype=torch.long), seg.new_zeros(n)
    s = torch.linspace(0, float(total), n, dtype=points.dtype)
    idx = torch.searchsorted(cum, s, right=True).clamp(1, len(points) - 1)  # segment ends
    lo, hi = cum[idx - 1], cum[idx]
    w = ((s - lo) / (hi - lo).clamp(min=torch.finfo(points.dtype).tiny)).clamp(0, 1)
    out = points[idx - 1] + w.unsqueeze(-1) * (points[idx] - points[idx - 1])
    out[0], out[-1] = points[0], points[-1]
    return out, idx, w


def constant_speed(points: torch.Tensor, n: int, f: Map) -> tuple[torch.Tensor, torch.Tensor]:
    """n points along a curve, equally spaced in its length under f (the discretised length of
    paper eq. length_final) — the curve traversed at constant speed, as a geodesic is — and
    where they lie as fractions of its latent (Euclidean) arc length.

    Args:
        points: (T, d) curve; each segment's length under f is its chord's, so pass a dense
            one (e.g. `resample`d to 1 024 points).
        n: number of output points (≥ 2); the end points are kept.
        f: the map whose length is equalised.

    Returns:
        (n, d) points and (n,) fractions of latent arc length in [0, 1].
    """
    with torch.no_grad():
        seg = segment_lengths(f, points).to(points.dtype)  # (T − 1,)
    out, idx, w = _equal_spacing(points, n, seg)
    step = (points[1:] - points[:-1]).norm(dim=-1)  # (T − 1,) latent lengths
    cum = torch.cat([step.new_zeros(1), step.cumsum(0)])  # (T,)
    t = cum[idx - 1] + w * step[idx - 1]
    t[0], t[-1] = 0.0, cum[-1]
    return out, t / cum[-1] if cum[-1] > 0 else torch.linspace(0, 1, n, dtype=points.dtype)


def straight_line(z0: torch.Tensor, z1: torch.Tensor, n: int) -> torch.Tensor:
    """n equally spaced points from z0 to z1: (d,), (d,) → (n, d)."""
    t = torch.linspace(0, 1, n, dtype=z0.dtype).unsqueeze(-1)
    return (1 - t) * z0 + t * z1
