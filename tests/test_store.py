"""The run's files: a failed write leaves the file as it was, tables append in order, arrays
and fits round-trip, unreadable files are named with the fix."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from geoal.errors import CheckpointError
from geoal.fit import Fit
from geoal.store import RunStore, atomic_write, write_text


def test_a_write_that_fails_midway_leaves_the_old_file(tmp_path):
    path = write_text(tmp_path / "a.txt", "old")

    def half(fh):
        fh.write(b"new, but")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, half)
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_tables_append_and_arrays_round_trip(tmp_path):
    store = RunStore(tmp_path / "run")
    assert store.table("rounds").empty and store.arrays("demos") is None
    store.append("rounds", [{"round": 0, "x": 1.5}])
    store.append("rounds", pd.DataFrame([{"round": 1, "x": 2.5}]))
    pd.testing.assert_frame_equal(store.table("rounds"), pd.DataFrame({"round": [0, 1], "x": [1.5, 2.5]}))
    arrays = {"a": np.arange(6.0).reshape(2, 3), "b": np.array([1, 2], dtype=np.int64)}
    store.save_arrays("demos", arrays)
    got = store.arrays("demos")
    assert set(got) == {"a", "b"} and all(np.array_equal(got[k], v) for k, v in arrays.items())
    (store.folder / "demos.npz").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="demos.npz: unreadable"):
        store.arrays("demos")
    (store.folder / "rounds.csv").write_bytes(b"\x00\xff\xfe")
    with pytest.raises(CheckpointError, match="rounds.csv: unreadable"):
        store.table("rounds")


def test_a_fit_round_trips_with_its_latents(trained_toy, tmp_path):
    result, x = trained_toy
    model = result.model
    fit = Fit(model, model.encoder_means(x), 1.5, float(model.rbf.alpha), {"n_train": 3.0})
    store = RunStore(tmp_path)
    assert not store.has_fit(2) and store.fitted_rounds() == []
    store.save_fit(2, fit)
    store.save_fit(10, fit)
    (store.round_dir(5) / "metrics.json").write_text("{}")  # no model.pt: not a complete fit
    assert store.has_fit(2) and store.fitted_rounds() == [2, 10]  # numeric order, complete only
    back = store.load_fit(2, x)
    assert back.record() == fit.record() and back.tau == 1.5 and back.alpha == fit.alpha
    torch.testing.assert_close(back.latents, fit.latents, rtol=0, atol=0)
    z = torch.randn(20, 2, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        torch.testing.assert_close(back.model.embedding(z), model.embedding(z), rtol=0, atol=0)
    (tmp_path / "round-2" / "metrics.json").write_text("{")
    with pytest.raises(CheckpointError, match="unreadable round metrics"):
        store.load_fit(2, x)


def test_a_full_disk_is_one_clear_error_and_leaves_the_old_file(tmp_path, monkeypatch):
    """ENOSPC while a file is written: `DiskError` naming the file and the fix; the previous
    version of the file stays whole and no temporary file is left (the real tmpfs case is in
    tests/test_faults.py)."""
    import errno

    from geoal.errors import DiskError

    path = write_text(tmp_path / "rounds.csv", "round\n0\n")

    def full(handle):
        handle.write(b"round\n0\n1")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(DiskError, match=r"rounds\.csv: cannot be written \(No space left on "
                                        r"device\); free space"):
        atomic_write(path, full)
    assert path.read_text() == "round\n0\n"
    assert [p.name for p in tmp_path.iterdir()] == ["rounds.csv"]
