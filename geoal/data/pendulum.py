"""The image pendulum (paper Section pendulum_experiment): a rod seen only as a 16 × 16 image.

Angle convention: θ in degrees, counter-clockwise **from the downward vertical** as seen in the
image (θ = 0 hangs straight down, θ = 90 points right, θ = 180 points up). The pivot is the image
centre; the rod is a segment of length ``ROD_LENGTH`` pixels. Image row 0 is the top row;
pixel (i, j) has its centre at x = j + ½ − 8, y = 8 − (i + ½) (pixels, y up).

Rendering is anti-aliased by a distance ramp: a pixel's value is clip(h + ½ − d, 0, 1), d the
distance of its centre to the segment and h the rod's half-width — a one-pixel linear ramp, the
box-filter approximation of coverage. The image is a pure function of θ mod 360 (reduced first,
in float64, so θ and θ + 360 give identical images).

Noise (`add_noise`): i.i.d. Gaussian, σ = 0.05 (paper), then **clipped to [0, 1]** — images stay
images. Clipping is not in the paper; it biases the background up by about σ/sqrt(2π) ≈ 0.02
(half of the background noise is cut at 0).

The demonstrator `demonstrate(θ0, θ1)` stands in for asking a person to demonstrate a movement
(`geoal.experiments.pendulum` makes it the experiment's oracle): the angles follow a minimum-jerk
time law θ(s) = θ0 + Δ (10s³ − 15s⁴ + 6s⁵) (rest to rest), the shorter way round unless told
otherwise, rendered with the data set's noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

SIZE = 16
"""Image side in pixels (images are SIZE × SIZE, flattened to SIZE² values)."""
ROD_LENGTH = 7.0
"""Rod length in pixels, from the pivot (the image centre)."""
HALF_WIDTH = 0.75
"""Half-width of the rod in pixels."""

_j, _i = np.meshgrid(np.arange(SIZE), np.arange(SIZE))
_PIXELS = np.stack([_j.ravel() + 0.5 - SIZE / 2, SIZE / 2 - (_i.ravel() + 0.5)], 1)  # (256, 2)


def render(theta_deg: np.ndarray | float) -> np.ndarray:
    """Clean images of the rod at angles θ (degrees): (N,) → (N, 256) float32 in [0, 1]."""
    theta = np.deg2rad(np.mod(np.atleast_1d(np.asarray(theta_deg, dtype=np.float64)), 360.0))
    tip = ROD_LENGTH * np.stack([np.sin(theta), -np.cos(theta)], 1)  # (N, 2), x right, y up
    u = tip / ROD_LENGTH  # (N, 2) unit direction
    along = np.clip(_PIXELS @ u.T, 0.0, ROD_LENGTH)  # (256, N) projection onto the segment
    nearest = along.T[:, :, None] * u[:, None, :]  # (N, 256, 2)
    dist = np.linalg.norm(_PIXELS[None] - nearest, axis=-1)  # (N, 256)
    return np.clip(HALF_WIDTH + 0.5 - dist, 0.0, 1.0).astype(np.float32)


def add_noise(images: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian pixel noise, then clipped to [0, 1] (see the module docstring)."""
    noisy = images + sigma * rng.standard_normal(images.shape)
    return np.clip(noisy, 0.0, 1.0).astype(np.float32)


@dataclass(frozen=True)
class PendulumImages:
    """Images with the angles that made them."""

    images: np.ndarray
    """(N, 256) float32 in [0, 1]."""
    angles: np.ndarray
    """(N,) degrees in [0, 360)."""


def make_pendulum(
    n_images: int = 15_000,
    ranges_deg: tuple[tuple[float, float], ...] = ((0.0, 150.0), (180.0, 330.0)),
    pixel_noise: float = 0.05,
    seed: int = 0,
) -> PendulumImages:
    """The training set: angles uniform over the union of half-open ranges [a, b) (paper: R1,
    R2, equal lengths), rendered with noise. Deterministic under ``seed``."""
    ranges = np.asarray(ranges_deg, dtype=np.float64)  # (R, 2)
    if ranges.ndim != 2 or ranges.shape[1] != 2 or (ranges[:, 1] <= ranges[:, 0]).any():
        raise ValueError("ranges_deg must be pairs (a, b) with a < b")
    rng = np.random.default_rng(seed)
    widths = ranges[:, 1] - ranges[:, 0]
    which = rng.choice(len(ranges), size=n_images, p=widths / widths.sum())
    angles = ranges[which, 0] + rng.uniform(0.0, 1.0, n_images) * widths[which]
    angles = np.minimum(angles, np.nextafter(ranges[which, 1], ranges[which, 0]))  # half-open
    return PendulumImages(add_noise(render(angles), pixel_noise, rng), np.mod(angles, 360.0))


def movement(
    theta0: float, theta1: float, n_frames: int = 50,
    way: Literal["shorter", "ccw", "cw"] = "shorter",
) -> np.ndarray:
    """Angles of a rest-to-rest minimum-jerk movement from θ0 to θ1 (degrees): (n_frames,).

    ``way``: the shorter arc (ties go counter-clockwise), or counter-clockwise (θ increasing) /
    clockwise (θ decreasing). Returned angles are unwrapped (may leave [0, 360)).
    """
    delta = np.mod(theta1 - theta0, 360.0)  # ccw distance in [0, 360)
    if way == "cw" or (way == "shorter" and delta > 180.0):
        delta -= 360.0
    s = np.linspace(0.0, 1.0, n_frames)
    return theta0 + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)


def demonstrate(
    theta0: float,
    theta1: float,
    n_frames: int = 50,
    way: Literal["shorter", "ccw", "cw"] = "shorter",
    pixel_noise: float = 0.05,
    seed: int = 0,
) -> PendulumImages:
    """The oracle: images of a demonstrated movement between two angles, with the data set's
    noise (the stand-in for asking a person). Angles in the result are reduced to [0, 360)."""
    angles = movement(theta0, theta1, n_frames, way)
    rng = np.random.default_rng(seed)
    return PendulumImages(add_noise(render(angles), pixel_noise, rng), np.mod(angles, 360.0))


_TEMPLATE_STEP = 0.25
_TEMPLATES = render(np.arange(0.0, 360.0, _TEMPLATE_STEP))  # (1440, 256)


def recover_angle(images: np.ndarray) -> np.ndarray:
    """The angle whose clean rendering is nearest (L2) to each image, on a 0.25° grid:
    (N, 256) → (N,) degrees in [0, 360). Reads angles off decoded images."""
    x = np.asarray(images, dtype=np.float32).reshape(-1, SIZE * SIZE)
    d2 = (x**2).sum(1)[:, None] - 2 * x @ _TEMPLATES.T + (_TEMPLATES**2).sum(1)[None]  # (N, 1440)
    return d2.argmin(1) * _TEMPLATE_STEP


def angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed smallest difference a − b in degrees, in (−180, 180]."""
    d = np.mod(np.asarray(a) - np.asarray(b) + 180.0, 360.0) - 180.0
    return np.where(d == -180.0, 180.0, d)
