"""Inputs a pre-check can judge are judged before any run exists: a
config that is not UTF-8 text, and data too small to place the model's RBF centres."""

from __future__ import annotations

import numpy as np

from geoal import settings
from geoal.config_loader import load_config
from geoal.experiments import experiment
from tests.test_bad_input import _fails, _npz, _snapshot, store  # noqa: F401 — the fixture


def test_a_config_that_is_not_utf8_text(store, capsys):  # noqa: F811
    root, tracker = store
    bad = root / "latin1.yaml"
    bad.write_bytes("name: caf\xe9\n".encode("latin-1"))
    before = _snapshot(root, tracker)
    _fails(capsys, ["run", str(bad)], "latin1.yaml: not UTF-8 text (byte 9)")
    assert _snapshot(root, tracker) == before and not settings.OUTPUTS_DIR.exists()


def test_data_too_small_for_the_rbf_centres(store, capsys):  # noqa: F811
    """50 training rows cannot place toy-quick's 64 centres (K-means would fail inside the flow,
    with a Prefect traceback and the MLflow runs left RUNNING): refused; 70 rows pass the check."""
    root, tracker = store
    data = _npz(root)
    before = _snapshot(root, tracker)
    line = _fails(capsys, ["run", "configs/toy-quick.yaml", "--set", f"data.path={data}",
                           "--set", "acquisition.k=2"],
                  "model.n_centres: 64 RBF centres need at least as many training points, the data have 50")
    assert "--set model.n_centres=12" in line
    assert _snapshot(root, tracker) == before and not settings.OUTPUTS_DIR.exists()
    enough = _npz(root, train=np.random.default_rng(1).normal(size=(70, 2)).astype(np.float32))
    experiment(load_config("configs/toy-quick.yaml", [f"data.path={enough}", "acquisition.k=2"])).check()
