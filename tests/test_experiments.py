"""Experiments as plugins: a new stream experiment is one class in this file — a point moving on
a 1-D curve (an arc in the plane) with its own oracle — run through the real stream flow with a
real MLflow store and Prefect's test API, touching no file of geoal/ or flows/. Also the
registry's rules and the built-ins' pre-run checks."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

from geoal.config import DataSection, ExperimentConfig, ModelConfig, StreamConfig, TrainConfig
from geoal.config_loader import load_config
from geoal.errors import ConfigError
from geoal.experiments import EXPERIMENTS, StreamExperiment, experiment, get_experiment, register
from geoal.oracle import Demonstration, Oracle
from geoal.tracking import Tracker
from tests.conftest import THREADS

CENTRE, RADIUS = np.array([3.0, 1.0]), 1.5
"""The arc c(t) = CENTRE + RADIUS (cos πt, sin πt), t ∈ [0, 1] (all coordinates positive)."""


def arc(t: np.ndarray) -> np.ndarray:
    """(N,) → (N, 2) points on the arc."""
    t = np.asarray(t, dtype=np.float64)
    return CENTRE + RADIUS * np.stack([np.cos(np.pi * t), np.sin(np.pi * t)], -1)


class ArcOracle(Oracle):
    """Anchors at t = 0.15 and 0.85; a demonstration is the noisy movement between them along
    the arc; a decoded trajectory is judged by how far it strays from the arc."""

    def __init__(self, anchors=(0.15, 0.85), noise: float = 0.03):
        self.anchors, self.noise = np.asarray(anchors), noise

    def anchor_observations(self) -> np.ndarray:
        return arc(self.anchors).astype(np.float32)

    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        rng = np.random.default_rng(seed)
        t = np.linspace(self.anchors[i], self.anchors[j], n_frames)
        x = arc(t) + self.noise * rng.standard_normal((n_frames, 2))
        return Demonstration(x.astype(np.float32), t[:, None])

    def measure(self, frames: np.ndarray, shown=()) -> dict[str, float]:
        off = np.abs(np.linalg.norm(frames - CENTRE, axis=1) - RADIUS)
        return {"off_curve": float(off.max())}


@register
class ArcPoint(StreamExperiment):
    """Training data on the arc's two ends; the middle third is missing."""

    kind = "arc-point"
    x_dim = 2

    class Data(DataSection):
        kind: Literal["arc-point"] = "arc-point"
        """Selects the arc."""
        n: int = 600
        """Training points."""
        seed: int = 0
        """Seed of the data."""

    def initial_data(self) -> np.ndarray:
        rng = np.random.default_rng(self.cfg.data.seed)
        t = rng.uniform(0.0, 1.0, 3 * self.cfg.data.n)
        t = t[(t < 1 / 3) | (t > 2 / 3)][: self.cfg.data.n]
        return (arc(t) + 0.03 * rng.standard_normal((len(t), 2))).astype(np.float32)

    def make_oracle(self) -> ArcOracle:
        return ArcOracle()

    def round_metrics(self, record) -> dict[str, float]:
        return {"demo_frames_seen": float(sum(len(d.demo.observations) for d in record.trained_on))}

    def final_figures(self, store, last_round: int) -> dict:
        from geoal import plots

        rounds = store.table("rounds")
        return {"off_curve.png": plots.error_curves(
            rounds["round"].to_numpy(), {"off curve": {"geodesic": rounds[["off_curve_A1A2"]].to_numpy().T}},
            title="distance of the decoded trajectory from the arc")}


def arc_config(rounds: int = 1) -> ExperimentConfig:
    return ExperimentConfig(
        name="arc-point", torch_threads=THREADS, data=ArcPoint.Data(),
        model=ModelConfig(encoder_hidden=64, decoder_hidden=64, n_centres=24),
        train=TrainConfig(warmup_steps=200, rbf_steps=100, centre_refresh_every=50, max_retries=0),
        stream=StreamConfig(rounds=rounds, demo_frames=40, frames=16, geodesic_points=32,
                            geodesic_graph_latents=600, cyclic=False),
    )


@pytest.fixture(scope="module")
def arc_run(prefect_api, tmp_path_factory, sqlite_store):
    from flows.stream import stream_active_learning

    root = tmp_path_factory.mktemp("arc")
    cfg = arc_config()
    uri = sqlite_store(root / "store" / "mlflow.db")
    return cfg, Tracker(cfg.name, uri), stream_active_learning(cfg, uri=uri, outputs=str(root / "out"))


def test_a_plugin_experiment_runs_through_the_stream_flow(arc_run):
    """Round 0's geodesic crosses the missing third of the arc, so MF exceeds τ there and the
    oracle is asked; the demonstration joins round 1's data; every metric — the loop's, the
    oracle's per pair, the plugin's extra — is in MLflow at every round, with the figures."""
    cfg, tracker, result = arc_run
    rounds = result.tables["rounds"]
    assert tracker.client.get_run(result.parent_run_id).info.status == "FINISHED"
    assert rounds[0]["requested"] == "A1A2", "the gap did not raise MF above τ: no query"
    assert len(rounds) == 2 and rounds[1]["n_train"] == cfg.data.n + cfg.stream.demo_frames
    assert [r["demo_frames_seen"] for r in rounds] == [0.0, float(cfg.stream.demo_frames)]
    for key in ("max_mf_over_tau_A1A2", "off_curve_A1A2", "demo_frames_seen", "tau", "n_demonstrations"):
        hist = tracker.metric_history(result.parent_run_id, key)
        assert [s for s, _ in hist] == [0, 1], key
        assert [v for _, v in hist] == pytest.approx([r[key] for r in rounds]), key
    folder = tracker.artifact_dir(result.parent_run_id)
    for name in ("round-0/latent_mf.png", "round-1/latent_mf.png", "off_curve.png", "demos.npz"):
        assert (folder / name).stat().st_size > 1000, name
    table = result.table()  # what `geoal run` prints: the decision, every rule's, the oracle's
    assert list(table.columns) == ["round", "pair", "rule", "ratio", "exceeds", "max_mf_over_tau",
                                   "ratio_stretch", "ratio_mean_stretch", "ratio_lambda_max",
                                   "ratio_uncertainty",
                                   "ratio_roundtrip", "ratio_nearest_data", "off_curve"]


def test_a_warm_started_round_starts_from_the_last_rounds_model(tmp_path):
    """``stream.warm_start``: round 1 is round 0's model trained further on round 1's data (the
    RBF phase only) — bit for bit what `geoal.fit.fit` makes from it, not the model trained
    from scratch — and a rerun of round 1 after an interruption, round 0 read back from its
    files, trains the same model again."""
    import shutil

    import torch

    from geoal.fit import fit
    from geoal.store import RunStore
    from geoal.stream import recorded, round_fit, run_stream

    cfg = arc_config(rounds=1)
    cfg = cfg.model_copy(update={"stream": cfg.stream.model_copy(update={"warm_start": True})})
    exp = experiment(cfg)
    x0, store = exp.initial_data(), RunStore(tmp_path)
    rounds = run_stream(cfg, x0, exp.make_oracle(), store)
    assert [r.round for r in rounds] == [0, 1] and rounds[0].requested, "round 0 asked for nothing"
    demos = [d.demo.observations for d in recorded(store.arrays("demos"))]
    x1 = torch.as_tensor(np.concatenate([x0, *demos]), dtype=torch.float32)
    one = round_fit(x0, store, 1).model.state_dict()

    def same(a: dict, b: dict) -> bool:
        return all(torch.equal(a[k], b[k]) for k in a)

    zero = round_fit(x0, store, 0).model
    assert same(one, fit(cfg, x1, cfg.seed, init=zero, n_initial=len(x0)).model.state_dict())
    assert not same(one, fit(cfg, x1, cfg.seed, n_initial=len(x0)).model.state_dict())
    # interrupted while training round 1: its files gone, round 0's row kept
    shutil.rmtree(tmp_path / "round-1")
    store.write("rounds", store.table("rounds").iloc[:1])
    assert [r.round for r in run_stream(cfg, x0, exp.make_oracle(), store)] == [1]
    assert same(one, round_fit(x0, store, 1).model.state_dict())


def test_references_through_the_observations_give_the_loop_and_decide_the_same_ratios(tmp_path):
    """``stream.reference.max_observation_edge``: the loop calibrates on its training data's
    observations (all of them: ``data: all``), and `decide_in_run` on the saved run reads the
    same data back (round 1's includes the demonstration), so both give every rule the same
    ratio in every round."""
    from geoal.store import DATA, RunStore
    from geoal.stream import decide_in_run, run_stream

    cfg = arc_config(rounds=1)
    ref = cfg.stream.reference.model_copy(update={"max_observation_edge": 3.0, "data": "all"})
    cfg = cfg.model_copy(update={"stream": cfg.stream.model_copy(
        update={"decision": "stretch", "reference": ref})})
    exp = experiment(cfg)
    store = RunStore(tmp_path)
    store.save_arrays(DATA, exp.run_arrays())  # as the flow does
    rounds = run_stream(cfg, exp.initial_data(), exp.make_oracle(), store)
    assert [r.round for r in rounds] == [0, 1]
    for r in rounds:
        (t,) = r.trajectories
        again = decide_in_run(store, cfg.stream, cfg.seed, r.round, "A1A2")
        assert again.ratios == pytest.approx(t.ratios, rel=1e-6), r.round


def test_a_plugin_is_named_by_module_in_yaml(tmp_path):
    """``kind: module:ClassName`` imports a user's module; the config then holds the plugin's
    own section, validated by its own rules."""
    path = tmp_path / "arc.yaml"
    path.write_text(f"name: arc\nmodel: {{x_dim: 2}}\ndata: {{kind: '{__name__}:ArcPoint', n: 50}}\n")
    cfg = load_config(path)
    assert isinstance(cfg.data, ArcPoint.Data) and cfg.data.n == 50 and cfg.data.kind == "arc-point"
    assert cfg.model_dump(mode="json")["data"] == {"kind": "arc-point", "n": 50, "seed": 0}
    path.write_text("name: arc\ndata: {kind: arc-point, n: fifty}\n")
    with pytest.raises(ConfigError, match="data.n: Input should be a valid integer"):
        load_config(path)
    with pytest.raises(ConfigError, match="cannot import 'tests.nope:X'"):
        get_experiment("tests.nope:X")


def test_the_registry_refuses_a_section_that_does_not_name_its_experiment():
    class Nameless(ArcPoint):
        kind = "other"

    with pytest.raises(TypeError, match="whose kind field defaults to it"):
        register(Nameless)
    assert "other" not in EXPERIMENTS


@pytest.mark.parametrize(("config", "override", "needle"), [
    ("pendulum-quick", "model.x_dim=3", "model.x_dim: the pendulum images have D = 256, got 3"),
    ("panda-quick", "model.z_dim=3", "model.z_dim: the panda flow draws a 2-D latent map"),
    ("panda-quick", "runner.kind=dask", "runner.kind: the panda flow is one loop"),
    ("toy-quick", "model.x_dim=3", "model.x_dim: the toy data have D = 2, got 3"),
])
def test_builtin_experiments_check_the_model_before_a_run(config, override, needle):
    with pytest.raises(ConfigError, match=needle):
        experiment(load_config(f"configs/{config}.yaml", [override])).check()
