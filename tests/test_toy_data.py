"""The toy data set and the loader for a user's own .npz."""

from __future__ import annotations

import numpy as np
import pytest

from geoal.data import DataError, load_npz, make_toy
from geoal.data.toy import MISSING, TRANSITION


def test_sizes_positivity_and_regions():
    ds = make_toy(seed=3)
    assert ds.train.shape == (3300, 2) and ds.test.shape == (2000, 2) and ds.pool.shape == (2000, 2)
    for a in (ds.train, ds.test, ds.pool):
        assert a.dtype == np.float32 and (a > 0).all()
    assert not (ds.train_region == MISSING).any()  # the training set misses the gap
    for region in (ds.test_region, ds.pool_region):
        assert 0.08 < (region == MISSING).mean() < 0.2  # 0.5 × 0.3 of the mixture
        assert 0.06 < (region == TRANSITION).mean() < 0.14
    assert (ds.train_region == TRANSITION).mean() < 0.03  # a tenth of the density


def test_deterministic_under_seed():
    a, b, c = make_toy(seed=1), make_toy(seed=1), make_toy(seed=2)
    assert np.array_equal(a.train, b.train) and np.array_equal(a.pool, b.pool)
    assert not np.array_equal(a.train, c.train)


def test_load_npz_round_trip(tmp_path):
    p = tmp_path / "d.npz"
    rng = np.random.default_rng(0)
    np.savez(p, train=rng.random((10, 3)), test=rng.random((4, 3)), pool=rng.random((5, 3)))
    ds = load_npz(p, x_dim=3)
    assert ds.train.shape == (10, 3) and ds.dim == 3 and ds.train.dtype == np.float32


@pytest.mark.parametrize(
    ("arrays", "x_dim", "needle"),
    [
        (None, None, "no such data file"),
        ({"train": np.ones((3, 2)), "test": np.ones((3, 2))}, None, "missing array 'pool'"),
        ({"train": np.ones((3, 2)), "test": np.ones((3, 2)), "pool": np.full((3, 2), np.nan)},
         None, "NaN or inf"),
        ({"train": np.ones((3, 2)), "test": np.ones((3, 3)), "pool": np.ones((3, 2))},
         None, "disagree on D"),
        ({"train": np.ones((3, 2)), "test": np.ones((3, 2)), "pool": np.ones((3, 2))},
         5, "model.x_dim = 5"),
        ({"train": np.ones(3), "test": np.ones((3, 2)), "pool": np.ones((3, 2))},
         None, "expected a non-empty numeric (N, D) array"),
    ],
)
def test_load_npz_rejects_bad_files(tmp_path, arrays, x_dim, needle):
    p = tmp_path / "d.npz"
    if arrays is not None:
        np.savez(p, **arrays)
    with pytest.raises(DataError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        load_npz(p, x_dim=x_dim)


def test_load_npz_rejects_unreadable(tmp_path):
    p = tmp_path / "d.npz"
    p.write_bytes(b"garbage")
    with pytest.raises(DataError, match="not a readable .npz"):
        load_npz(p)
