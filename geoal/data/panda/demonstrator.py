"""The scripted demonstrator in place of kinaesthetic teaching: inverse kinematics, Cartesian
via-point paths and minimum-jerk demonstrations between the scene's targets."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from geoal.data.panda.scene import PandaScene
from geoal.data.retime import min_jerk

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------- the demonstrator

DOWN = np.array([0.0, 0.0, -1.0])
"""Gripper axis of every demonstration: pointing down at the table."""
HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0 - np.pi / 2, 0.785])
"""A ready pose (MJCF joint zeros): end effector at (0.48, 0, 0.41), gripper down — the IK's first
guess for every demonstration's start, never a pose the arm is put in (its hand is inside the
default wall)."""


def solve_ik(
    scene: PandaScene, pos: np.ndarray, q0: np.ndarray, iters: int = 200, damping: float = 0.05,
    axis_weight: float = 0.3, tol: float = 1e-5,
) -> np.ndarray:
    """Damped least squares on the end-effector site: position ``pos`` (3,) and the gripper
    axis pointing down (weighted by ``axis_weight``), from q0 (7,), clipped to the limits."""
    q = q0.copy()
    for _ in range(iters):
        p, axis, jp, ja = scene.jacobian(q)
        err = np.concatenate([pos - p, axis_weight * (DOWN - axis)])  # (6,)
        if np.linalg.norm(err[:3]) < tol and np.linalg.norm(err[3:]) < tol:
            break
        J = np.vstack([jp, axis_weight * ja])  # (6, 7)
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), err)
        q = np.clip(q + dq, scene.lower, scene.upper)
    return q


def cartesian_path(via: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Positions along a smooth curve through via-points (V, 3) at phases (T,) in [0, 1]: a
    cubic spline parametrised by chord length, at rest at both ends."""
    from scipy.interpolate import CubicSpline

    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(via, axis=0), axis=1))])
    spline = CubicSpline(chord / chord[-1], via, axis=0, bc_type="clamped")
    return spline(phase)


def track(scene: PandaScene, path: np.ndarray, q0: np.ndarray, iters: int = 3) -> np.ndarray:
    """Joint trajectory following Cartesian positions (T, 3) from q0, a few DLS iterations per
    sample warm-started from the previous one: (T, 7)."""
    out = np.empty((len(path), 7))
    q = q0
    for i, p in enumerate(path):
        q = solve_ik(scene, p, q, iters=iters)
        out[i] = q
    return out


@dataclass(frozen=True)
class PandaDemo:
    """A recorded demonstration."""

    q: np.ndarray
    """(T, 7) joint angles (MJCF zeros), at ``rate_hz``."""
    target: str
    """Which target it reaches (``a``, ``b``), or ``a->b`` for a transition."""
    rate_hz: float


def reaching_via(scene: PandaScene, target: str, rng: np.random.Generator) -> np.ndarray:
    """Via-points of one reaching demonstration: a start low on the target's side of the table
    (``layout.start_height``, below the obstacles' tops; ``layout.start_outward`` beyond the
    target, 0.15 m nearer the base), a point above the target, the target —
    each jittered (natural variation), the end by at most 5 mm so that the demonstration still
    ends within 1 cm of the target."""
    t = scene.target(target)
    away = t - np.mean([scene.target(k) for k in scene.layout.targets], axis=0)
    away[2] = 0.0
    away /= max(float(np.linalg.norm(away)), 1e-9)  # (3,) horizontal, from the middle to t
    start = t + np.array([-0.15, 0.0, 0.0]) + scene.layout.start_outward * away
    start[2] = scene.layout.start_height
    start += rng.uniform(-0.03, 0.03, 3)
    above = t + np.array([0.0, 0.0, 0.18]) + rng.uniform(-0.02, 0.02, 3)
    end = t + rng.uniform(-0.003, 0.003, 3)
    return np.stack([start, above, end])


def transition_via(scene: PandaScene, src: str, dst: str, rng: np.random.Generator) -> np.ndarray:
    """Via-points of the transition between two targets over the obstacles: up from the source,
    across ``layout.clearance`` (± 2 cm) above the highest obstacle midway, down to the target."""
    a, b = scene.target(src), scene.target(dst)
    height = max(o.top for o in scene.layout.obstacles) + scene.layout.clearance + rng.uniform(-0.02, 0.02)
    mid = 0.5 * (a + b)
    return np.stack([a, [a[0], a[1], height], [mid[0], mid[1], height], [b[0], b[1], height],
                     b + rng.uniform(-0.003, 0.003, 3)])


def demonstrate(
    scene: PandaScene, via: np.ndarray, q_start: np.ndarray, seconds: float, rate_hz: float = 1000.0,
    target: str = "",
) -> PandaDemo:
    """Record a demonstration through via-points: minimum-jerk phase, spline path, IK tracking,
    sampled at ``rate_hz`` (paper: 1 kHz)."""
    n = int(round(seconds * rate_hz)) + 1
    q0 = solve_ik(scene, via[0], q_start)
    phase = min_jerk(np.linspace(0.0, 1.0, n))[0]  # (n,)
    return PandaDemo(track(scene, cartesian_path(via, phase), q0), target, rate_hz)


# ----------------------------------------------------------------------------- data


class JointScaling:
    """Joint angles ↔ model inputs: x = 0.1 + 0.8 (q − lower) / (upper − lower), per joint.

    With ``lower``, ``upper`` the joint limits every configuration maps into [0.1, 0.9], where a
    softplus mean can represent it without reaching its flat end near 0. The Panda flow uses the
    range of the reaching demonstrations instead (`geoal.experiments.panda.PandaOracle`): the
    limits leave the data a variance of 0.003 per input, and training on that failed
    (reconstruction MSE 0.021, measured); a transition beyond that range still maps to positive
    inputs unless it leaves it by more than 1/8 of its span.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, min_span: float = 0.2):
        lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        mid, span = 0.5 * (lower + upper), np.maximum(upper - lower, min_span)  # a joint that
        self.lower, self.span = mid - 0.5 * span, span  # barely moves gets min_span (radians)

    def to_x(self, q: np.ndarray) -> np.ndarray:
        """(…, 7) radians → (…, 7) float32 inputs."""
        return (0.1 + 0.8 * (q - self.lower) / self.span).astype(np.float32)

    def to_q(self, x: np.ndarray) -> np.ndarray:
        """(…, 7) inputs → (…, 7) radians."""
        return self.lower + (np.asarray(x, dtype=np.float64) - 0.1) / 0.8 * self.span


def reaching_demos(
    scene: PandaScene, per_target: int = 5, rate_hz: float = 1000.0, seconds: float = 2.0,
    seed: int = 0,
) -> list[PandaDemo]:
    """``per_target`` reaching demonstrations to each target (paper: five), from the ready pose,
    each with its own jittered via-points and a duration within ±10 % of ``seconds``."""
    rng = np.random.default_rng(seed)
    demos = []
    for target in scene.layout.targets:
        for _ in range(per_target):
            via = reaching_via(scene, target, rng)
            duration = seconds * rng.uniform(0.9, 1.1)
            demos.append(demonstrate(scene, via, HOME, duration, rate_hz, target))
    return demos
