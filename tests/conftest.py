"""Shared fixtures: tiny configs, one small trained toy model per session, MLflow stores made
from one migrated template, and torch's thread count kept per test."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch

import geoal  # noqa: F401 — offline defaults first
from geoal.config import CalibrationConfig, ExperimentConfig, ModelConfig, TrainConfig
from geoal.data import make_toy

#: torch threads per test process: the cores shared among pytest-xdist's workers (at most 2)
THREADS = max(1, min(2, (os.cpu_count() or 1) // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", 1))))
torch.set_num_threads(THREADS)


#: The modules whose tests take longest (their module fixtures run flows), run first: pytest-xdist
#: hands a worker one module at a time in collection order (``--dist loadfile``), so the longest
#: first is the longest-processing-time order, which keeps one worker from starting the longest
#: module while the other has nothing left (`make test`: docs/speed.md).
LONGEST_FIRST = ("test_parallel", "test_resume", "test_panda", "test_flow", "test_stream",
                 "test_bad_input", "test_decision", "test_demo")


def pytest_collection_modifyitems(items):
    """Order the modules longest first (`LONGEST_FIRST`), each module's tests as collected."""
    def rank(item) -> int:
        name = item.path.stem
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: the order within a module is kept


@pytest.fixture(autouse=True)
def _torch_threads():
    """A flow's task sets torch's thread count for the whole process (`flows.common.setup`,
    ``torch_threads``); every test starts at the suite's count, whatever the last one ran."""
    if torch.get_num_threads() != THREADS:
        torch.set_num_threads(THREADS)
    yield


@pytest.fixture(scope="session")
def _migrated_store(tmp_path_factory) -> Path:
    """An empty MLflow sqlite store whose schema is created and migrated once per session
    (opening a new store migrates it: about a second each)."""
    from geoal.tracking import client

    db = tmp_path_factory.mktemp("template") / "mlflow.db"
    client(f"sqlite:///{db}").search_experiments()
    return db


@pytest.fixture(scope="session")
def sqlite_store(_migrated_store):
    """``sqlite_store(path) -> uri``: a new, empty MLflow store at ``path`` (a copy of the
    migrated template), as a tracking URI."""
    def make(path: Path) -> str:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(_migrated_store, path)
        return f"sqlite:///{path}"
    return make


def tiny_config(**train) -> ExperimentConfig:
    """The toy experiment shrunk to a few seconds of training."""
    model = ModelConfig(encoder_hidden=64, decoder_hidden=64, n_centres=24)
    t = {"warmup_steps": 150, "rbf_steps": 150, "centre_refresh_every": 50, "batch_size": 150}
    t.update(train)
    return ExperimentConfig(name="tiny", model=model, train=TrainConfig(**t))


@pytest.fixture(scope="session")
def toy_data():
    return make_toy(n_train=1200, n_test=600, n_pool=600, seed=0)


@pytest.fixture(scope="session")
def trained_toy(toy_data):
    """(result, x_train): a small model trained on the toy data (session-wide, ~5 s)."""
    from geoal.model import train_iwae

    x = torch.as_tensor(toy_data.train)
    cfg = tiny_config(warmup_steps=400, rbf_steps=300)
    return train_iwae(cfg, x), x


@pytest.fixture(scope="session")
def prefect_api():
    """Prefect's test harness (a real, temporary API) shared by every flow test."""
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        yield


@pytest.fixture(scope="session")
def calibration_config():
    return CalibrationConfig()
