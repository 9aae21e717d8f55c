"""The illustrative experiment's 2-D data (paper Section toy_experiment, Fig. toy_data).

Shape of the data (all coordinates positive, since the toy decoder mean is a softplus):

* an **arc** — half a circle of radius 2.4 about (4.0, 2.4), angle φ ∈ [0, π], Gaussian noise
  ``noise`` across it. The training set **misses** φ ∈ [0.35π, 0.65π] (the top 30 % of the
  arc); test and pool cover it.
* two **clusters** — isotropic Gaussian blobs (std 0.2) at (2.0, 1.0) and (6.0, 1.0);
* a **transition** — a noisy segment between the two clusters, y = 1.0, x ∈ [2.5, 5.5]: test
  and pool cover it as densely as the rest; the training set holds it at a tenth of that
  density, so that in latent space the clusters lie close (low variance) while the decoder mean
  has to change abruptly between them (the paper's situation where MF is high and entropy low).

Mixture weights of the test/pool distribution: arc 0.5, each cluster 0.2, transition 0.1.
The training distribution is the same with the missing arc removed and the transition at
weight 0.01. Points with a non-positive coordinate are redrawn (a truncated distribution).

Every point carries a region label: `REST`, `MISSING` (the arc's gap) or `TRANSITION`.
Sizes as in the paper: 3.3·10³ training, 2·10³ test, 2·10³ pool points.
"""

from __future__ import annotations

import numpy as np

from geoal.data.dataset import Dataset

REST, MISSING, TRANSITION = 0, 1, 2
REGION_NAMES = {REST: "rest", MISSING: "missing", TRANSITION: "transition"}

_ARC_CENTRE = np.array([4.0, 2.4])
_ARC_RADIUS = 2.4
_GAP = (0.35 * np.pi, 0.65 * np.pi)
CLUSTERS = np.array([[2.0, 1.0], [6.0, 1.0]])
_CLUSTER_STD = 0.2
_TRANSITION_X = (2.5, 5.5)


def _sample(n: int, weights: np.ndarray, noise: float, with_gap: bool, rng: np.random.Generator):
    """n points of the mixture (arc, cluster A, cluster B, transition): (n, 2), (n,) labels."""
    out = np.empty((0, 2))
    labels = np.empty(0, dtype=np.int64)
    while len(out) < n:
        m = 2 * (n - len(out)) + 16
        comp = rng.choice(4, size=m, p=weights / weights.sum())
        pts = np.empty((m, 2))
        lab = np.full(m, REST)
        arc = comp == 0
        phi = rng.uniform(0.0, np.pi, size=arc.sum())
        radial = _ARC_RADIUS + noise * rng.standard_normal(arc.sum())
        pts[arc] = _ARC_CENTRE + radial[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)
        in_gap = (phi >= _GAP[0]) & (phi <= _GAP[1])
        lab[np.flatnonzero(arc)[in_gap]] = MISSING
        for c in (1, 2):
            sel = comp == c
            pts[sel] = CLUSTERS[c - 1] + _CLUSTER_STD * rng.standard_normal((sel.sum(), 2))
        tr = comp == 3
        x = rng.uniform(*_TRANSITION_X, size=tr.sum())
        pts[tr] = np.stack([x, CLUSTERS[0, 1] + noise * rng.standard_normal(tr.sum())], 1)
        lab[tr] = TRANSITION
        keep = (pts > 0).all(1)
        if with_gap:
            keep &= lab != MISSING
        out = np.concatenate([out, pts[keep]])
        labels = np.concatenate([labels, lab[keep]])
    return out[:n].astype(np.float32), labels[:n]


def make_toy(
    n_train: int = 3300, n_test: int = 2000, n_pool: int = 2000, noise: float = 0.08, seed: int = 0
) -> Dataset:
    """Generate the toy data set (see the module docstring), deterministic under ``seed``."""
    rng = np.random.default_rng(seed)
    full = np.array([0.5, 0.2, 0.2, 0.1])
    train_w = np.array([0.5 * 0.7, 0.2, 0.2, 0.01])  # the arc's gap removed; sparse transition
    train, train_r = _sample(n_train, train_w, noise, with_gap=True, rng=rng)
    test, test_r = _sample(n_test, full, noise, with_gap=False, rng=rng)
    pool, pool_r = _sample(n_pool, full, noise, with_gap=False, rng=rng)
    return Dataset(train, test, pool, train_r, test_r, pool_r, region_names=REGION_NAMES)
