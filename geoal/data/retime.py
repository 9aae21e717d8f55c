"""A path of joint configurations made into a trajectory in time (numpy only).

A decoded geodesic is a sequence of configurations with no time attached. To execute it the
robot needs positions, velocities and accelerations at its control rate. `retime` fits a C²
path through the configurations, parametrised by joint-space arc length, and moves along it with
a rest-to-rest minimum-jerk time law whose duration is the shortest that keeps every joint
within a fraction of its velocity limit (and at least ``min_seconds``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PEAK_RATE = 1.875
"""max over [0, 1] of dσ/dτ for σ(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (at τ = ½)."""


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rest-to-rest minimum-jerk phase and its first two derivatives in τ ∈ [0, 1]: (σ, σ', σ'')."""
    return (10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4,
            60 * tau - 180 * tau**2 + 120 * tau**3)


@dataclass(frozen=True)
class Timed:
    """A joint trajectory sampled at ``rate_hz``."""

    q: np.ndarray
    """(T, n) positions."""
    qd: np.ndarray
    """(T, n) velocities."""
    qdd: np.ndarray
    """(T, n) accelerations."""
    rate_hz: float

    @property
    def seconds(self) -> float:
        return (len(self.q) - 1) / self.rate_hz


def arc_length(frames: np.ndarray) -> np.ndarray:
    """Cumulative joint-space distance along frames (F, n), normalised to [0, 1]: (F,)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(frames, axis=0), axis=1))])
    return s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(frames))


def retime(
    frames: np.ndarray, v_max: np.ndarray, rate_hz: float = 1000.0, min_seconds: float = 2.0,
    velocity_fraction: float = 0.5,
) -> Timed:
    """A minimum-jerk, velocity-limited trajectory through configurations.

    The path q(s) is the cubic spline through ``frames`` at their normalised joint-space arc
    length s (frames closer than 1e-9 to the previous one are dropped); the phase is
    s(t) = σ(t / T). Joint velocities are q'(s) σ'(t/T) / T, at most max|q'| · 1.875 / T, so
    T = max(min_seconds, 1.875 max_i(max_s |q_i'(s)| / (velocity_fraction v_max,i))), rounded
    up to the sample grid.

    Args:
        frames: (F, n) configurations in order, F ≥ 2.
        v_max: (n,) joint velocity limits.
        rate_hz: sample rate of the result.
        min_seconds: shortest duration.
        velocity_fraction: share of the limits the peak velocity may use.

    Returns:
        The trajectory at rate_hz, at rest at both ends.
    """
    from scipy.interpolate import CubicSpline

    frames = np.asarray(frames, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(frames, axis=0), axis=1) > 1e-9])
    frames = frames[keep]
    if len(frames) < 2:  # no motion: hold the configuration
        n = int(np.ceil(min_seconds * rate_hz)) + 1
        q = np.repeat(frames[:1], n, axis=0)
        return Timed(q, np.zeros_like(q), np.zeros_like(q), rate_hz)
    path = CubicSpline(arc_length(frames), frames, axis=0)
    dense = np.linspace(0.0, 1.0, 20 * len(frames))
    slope = np.abs(path(dense, 1)).max(0)  # (n,) max_s |q_i'(s)|
    seconds = max(min_seconds, PEAK_RATE * float((slope / (velocity_fraction * v_max)).max()))
    n = int(np.ceil(seconds * rate_hz)) + 1
    seconds = (n - 1) / rate_hz
    sig, dsig, ddsig = min_jerk(np.linspace(0.0, 1.0, n))  # (T,) each
    s, sd, sdd = sig, dsig / seconds, ddsig / seconds**2
    d1, d2 = path(s, 1), path(s, 2)  # (T, n)
    return Timed(path(s), d1 * sd[:, None], d2 * sd[:, None] ** 2 + d1 * sdd[:, None], rate_hz)


def rms_jerk(q: np.ndarray, rate_hz: float) -> float:
    """RMS over time of ‖d³q/dt³‖ by third differences of positions (T, n) at rate_hz."""
    if len(q) < 4:
        return 0.0
    third = np.diff(q, n=3, axis=0) * rate_hz**3  # (T - 3, n)
    return float(np.sqrt((third**2).sum(1).mean()))
