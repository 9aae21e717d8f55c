"""The pendulum renderer, data set and oracle."""

from __future__ import annotations

import numpy as np
import pytest

from geoal.data.pendulum import (
    ROD_LENGTH,
    SIZE,
    angle_difference,
    demonstrate,
    make_pendulum,
    movement,
    recover_angle,
    render,
)


def _centroid(img: np.ndarray) -> np.ndarray:
    """Intensity centroid relative to the image centre, (x right, y up)."""
    w = img.reshape(SIZE, SIZE)
    i, j = np.mgrid[0:SIZE, 0:SIZE]
    x = (w * (j + 0.5 - SIZE / 2)).sum() / w.sum()
    y = (w * (SIZE / 2 - (i + 0.5))).sum() / w.sum()
    return np.array([x, y])


def test_render_is_deterministic_in_range_and_periodic():
    angles = np.array([0.0, 40.0, 123.4, 200.0, 359.9])
    a, b = render(angles), render(angles)
    assert a.shape == (5, 256) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0.0 and a.max() <= 1.0
    np.testing.assert_array_equal(render(angles + 360.0), a)
    np.testing.assert_array_equal(render(angles - 720.0), a)


@pytest.mark.parametrize("theta", [0.0, 40.0, 90.0, 120.0, 180.0, 200.0, 280.0, 333.0])
def test_rod_centroid_turns_with_the_angle(theta):
    c = _centroid(render(theta)[0])
    t = np.deg2rad(theta)
    direction = np.array([np.sin(t), -np.cos(t)])  # θ from the downward vertical, ccw
    assert np.linalg.norm(c) == pytest.approx(ROD_LENGTH / 2, rel=0.12)  # the rod's midpoint
    cos = c @ direction / np.linalg.norm(c)
    assert cos > 0.995  # within ≈ 5.7°


def test_centroid_angle_is_monotone_over_a_full_turn():
    angles = np.arange(0.0, 360.0, 5.0)
    c = np.stack([_centroid(im) for im in render(angles)])
    seen = np.rad2deg(np.arctan2(c[:, 0], -c[:, 1])) % 360.0  # back to the convention
    assert np.abs(angle_difference(seen, angles)).max() < 3.0


def test_dataset_angles_lie_in_the_ranges_and_noise_is_clipped():
    data = make_pendulum(n_images=3000, seed=1)
    a = data.angles
    in_r1 = (a >= 0.0) & (a < 150.0)
    in_r2 = (a >= 180.0) & (a < 330.0)
    assert (in_r1 | in_r2).all() and 0.4 < in_r1.mean() < 0.6
    assert data.images.min() >= 0.0 and data.images.max() <= 1.0
    residual = data.images - render(a)
    assert 0.02 < residual[render(a) > 0.99].std() < 0.05  # noise, clipped at the top
    np.testing.assert_array_equal(make_pendulum(n_images=3000, seed=1).images, data.images)


@pytest.mark.parametrize(("t0", "t1", "way", "lo", "hi"), [
    (120.0, 200.0, "shorter", 120.0, 200.0),
    (280.0, 40.0, "shorter", 280.0, 400.0),  # through 0°: the shorter way is ccw, 120°
    (40.0, 280.0, "shorter", -80.0, 40.0),
    (40.0, 280.0, "ccw", 40.0, 280.0),
])
def test_oracle_stays_inside_the_requested_interval(t0, t1, way, lo, hi):
    raw = movement(t0, t1, 60, way)
    assert raw[0] == pytest.approx(t0) and np.mod(raw[-1], 360) == pytest.approx(np.mod(t1, 360))
    assert raw.min() >= lo - 1e-9 and raw.max() <= hi + 1e-9
    assert np.all(np.diff(raw) * np.sign(raw[-1] - raw[0]) >= 0)  # monotone
    demo = demonstrate(t0, t1, 60, way, pixel_noise=0.0)
    seen = recover_angle(demo.images)  # the images show the requested angles
    assert np.abs(angle_difference(seen, demo.angles)).max() <= 0.5
    noisy = demonstrate(t0, t1, 60, way, seed=3)
    assert np.abs(angle_difference(recover_angle(noisy.images), noisy.angles)).max() <= 3.0


def test_recover_angle_inverts_render():
    angles = np.random.default_rng(0).uniform(0, 360, 200)
    assert np.abs(angle_difference(recover_angle(render(angles)), angles)).max() <= 0.25


def test_fold_share_sees_overlapping_arcs_and_not_a_ring():
    from geoal.experiments.pendulum import fold_share

    angles = np.random.default_rng(0).uniform(0.0, 330.0, 3000)
    rad = np.deg2rad(angles)
    ring = np.stack([np.cos(rad), np.sin(rad)], 1)  # nearby codes are nearby angles
    assert fold_share(ring, angles, chunk=700) == 0.0
    # 0–165° and 165–330° laid on the same half circle: every code's neighbours are half the
    # other arc's, 165° away
    folded = np.stack([np.cos(np.deg2rad(angles % 165.0)), np.sin(np.deg2rad(angles % 165.0))], 1)
    assert 0.35 < fold_share(folded, angles, chunk=700) < 0.65
