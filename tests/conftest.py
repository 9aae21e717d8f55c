"""Shared fixtures: tiny configs and one small trained toy model per session."""

from __future__ import annotations

import os

import pytest
import torch

import geoal  # noqa: F401 — offline defaults first
from geoal.config import CalibrationConfig, ExperimentConfig, ModelConfig, TrainConfig
from geoal.data import make_toy

torch.set_num_threads(min(2, os.cpu_count() or 1))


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
