"""Configs: every shipped file validates; each kind of bad config names its field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoal.config import ConfigError
from geoal.config_loader import config_from_dict, load_config

CONFIGS = sorted(Path(__file__).resolve().parent.parent.glob("configs/*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_configs_validate(path):
    cfg = load_config(path)
    assert cfg.name


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_configs_survive_the_json_round_trip(path):
    """Flows receive the config as JSON (lists, not tuples); it must come back equal."""
    cfg = load_config(path)
    assert config_from_dict(cfg.model_dump(mode="json")) == cfg


def test_paper_tables_are_carried():
    toy, pend, panda = (load_config(f"configs/{n}.yaml") for n in ("toy", "pendulum", "panda"))
    assert (toy.train.lr, toy.train.n_importance, toy.train.batch_size) == (2e-3, 5, 150)
    # the pendulum's lr and batch deviate from the paper's, which its notes state
    assert (pend.train.lr, pend.train.n_importance, pend.train.batch_size) == (5e-4, 5, 64)
    notes = Path("configs/pendulum.yaml").read_text()
    assert "lr 1e-4, K = 5, batch 32" in notes and "--set train.lr=1e-4" in notes
    assert pend.stream.initial_restarts == 3 and "--set stream.initial_restarts=1" in notes
    assert (panda.train.lr, panda.train.n_importance, panda.train.batch_size) == (5e-4, 15, 150)
    assert (pend.model.decoder, pend.model.decoder_layers, pend.model.decoder_hidden) == (
        "residual", 10, 128)
    assert (panda.model.decoder_layers, panda.model.decoder_hidden, panda.model.x_dim) == (10, 64, 7)
    assert pend.model.mean_activation == "sigmoid" and panda.model.mean_activation == "softplus"


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "overrides", "needle"),
    [
        ("name: x\ntrain: {lrate: 0.1}\n", [], "train.lrate: Extra inputs are not permitted"),
        ("name: x\ntrain: {lr: fast}\n", [], "train.lr: Input should be a valid number"),
        ("name: x\ntrain: {lr: -1.0}\n", [], "train.lr: Input should be greater than 0"),
        ("name: x\n", ["train.n_importance=0"], "train.n_importance: Input should be greater than 0"),
        ("name: x\n", ["model.decoder=cnn"], "model.decoder: Input should be 'mlp' or 'residual'"),
        ("name: x\n", ["train.batch_size=2.5"], "train.batch_size: Input should be a valid integer"),
        ("name: x\n", ["calibration.alpha_min=10.0", "calibration.alpha_max=1.0"],
         "alpha_min must be smaller than alpha_max"),
        ("train: {}\n", [], "name: Field required"),
        ("name: x\n", ["trainlr"], "expected KEY=VALUE"),
        ("name: x\n", ["acquisition.strategies=[mf, mf]"], "strategies must not repeat"),
        ("name: x\n", ["acquisition.k=0"], "acquisition.k: Input should be greater than 0"),
        ("name: x\n", ["acquisition.seeds=[]"], "acquisition.seeds: Tuple should have at least 1"),
        ("name: x\n", ["data.kind=robot"], "c.yaml: data.kind: unknown experiment 'robot'; known: "),
        ("name: x\nflow: pool\n", [], "flow is no longer a config key"),
        ("name: x\nstream: {anchors: [1, 2]}\n", [], "write them as data.anchors"),
        ("name: x\n", ["acquisition.diverse_radius=0.2"], "[{name: mf_diverse, radius: 0.1}]"),
        ("name: x\n", ["acquisition.strategies=[{radius: 0.2}]"], "needs a 'name'"),
    ],
)
def test_bad_config_names_the_field(tmp_path, text, overrides, needle):
    with pytest.raises(ConfigError) as info:
        load_config(_write(tmp_path, text), overrides)
    message = str(info.value)
    assert needle in message and "\n" not in message


def test_overrides_are_typed(tmp_path):
    cfg = load_config(_write(tmp_path, "name: x\n"), ["train.lr=1e-3", "model.n_centres=10"])
    assert cfg.train.lr == 1e-3 and cfg.model.n_centres == 10


def test_data_path_override_switches_to_a_users_npz(tmp_path):
    cfg = load_config("configs/toy.yaml", ["data.path=mine.npz", "acquisition.k=5"])
    assert cfg.data.kind == "npz" and cfg.data.path == "mine.npz" and cfg.acquisition.k == 5
    assert cfg.acquisition.strategies == ("mf", "max_entropy", "random", "max_loss", "mf_diverse",
                                         "mf_loss", "mf_kcentre")


def test_model_x_dim_defaults_to_the_datas_columns(tmp_path):
    """model.x_dim is the experiment's D: a user's file's columns, the pendulum's pixels; an
    explicit value is kept (a disagreeing one is the data loader's one-line error)."""
    path = tmp_path / "d.npz"
    np.savez(path, train=np.zeros((9, 64)), test=np.zeros((3, 64)), pool=np.zeros((4, 64)))
    assert load_config("configs/toy-quick.yaml", [f"data.path={path}"]).model.x_dim == 64
    assert load_config("configs/toy-quick.yaml", [f"data.path={path}", "model.x_dim=3"]).model.x_dim == 3
    assert load_config("configs/pendulum-quick.yaml").model.x_dim == 256
    assert load_config("configs/panda-quick.yaml").model.x_dim == 7
    assert load_config("configs/toy-quick.yaml").model.x_dim == 2


@pytest.mark.parametrize("name", ["toy-quick", "pendulum-quick", "panda-quick"])
def test_a_deployment_accepts_the_shipped_configs(name):
    """The JSON schema a Prefect deployment enforces on its parameters (`geoal serve`) admits
    the experiment's own data fields; the server refused the deployment when it did not."""
    from prefect.utilities.callables import parameter_schema
    from prefect.utilities.schema_tools import validate

    from flows.pool import pool_active_learning
    from flows.stream import stream_active_learning

    cfg = load_config(f"configs/{name}.yaml")
    flow = pool_active_learning if cfg.data.kind == "toy" else stream_active_learning
    schema = parameter_schema(flow.fn).model_dump_for_openapi()
    assert validate({"config": cfg.model_dump(mode="json")}, schema) == []
    assert validate({"config": {**cfg.model_dump(mode="json"), "nope": 1}}, schema)  # still strict
