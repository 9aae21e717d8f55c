"""Stream-based active learning: the pairs, the pendulum oracle's demonstrations and smoothness
figures against the renderer, and the pendulum flow end to end on a tiny config (a real Prefect
API and a real MLflow sqlite store in a temporary folder)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoal.config import ExperimentConfig, ModelConfig, StreamConfig, TrainConfig
from geoal.data.pendulum import angle_difference, recover_angle, render
from geoal.experiments.pendulum import Pendulum, PendulumOracle
from geoal.store import RunStore
from geoal.stream import pairs
from geoal.tracking import Tracker
from tests.conftest import THREADS

PAIRS = ("A1A2", "A2A3", "A3A4", "A4A1")


def test_pairs_are_consecutive_and_close_the_cycle():
    assert [(p.i, p.j) for p in pairs(4, cyclic=True)] == [(0, 1), (1, 2), (2, 3), (3, 0)]
    assert [(p.i, p.j) for p in pairs(4, cyclic=False)] == [(0, 1), (1, 2), (2, 3)]
    assert [(p.i, p.j) for p in pairs(2, cyclic=True)] == [(0, 1)]  # A2→A1 would repeat A1→A2
    assert [p.name for p in pairs(4, True)] == list(PAIRS)


def test_oracle_demonstrates_the_shorter_way_within_the_interval():
    oracle = PendulumOracle((40.0, 120.0, 200.0, 280.0))
    demo = oracle.demonstrate(3, 0, n_frames=60, seed=1)  # A4 → A1: 280° → 40° through 0°
    angles = demo.states[:, 0]
    assert demo.observations.shape == (60, 256) and demo.states.shape == (60, 1)
    assert ((angles >= 280.0) | (angles <= 40.0)).all()
    assert angles[0] == pytest.approx(280.0) and angles[-1] == pytest.approx(40.0)
    # the observations are the states' images plus the data set's noise, nothing else
    residual = demo.observations - render(angles)
    assert 0.02 < residual.std() < 0.05 and np.abs(residual).max() <= 1.0


def test_smoothness_of_a_clean_rotation_and_of_a_jump():
    """Frames rendered 5° apart: the largest decoded-angle jump is 5° (to the 0.25° template
    grid) and the largest frame distance is the renderer's; a skipped stretch shows as a jump."""
    oracle = PendulumOracle((40.0, 120.0))
    smooth = render(np.arange(40.0, 121.0, 5.0))
    m = oracle.measure(smooth)
    assert m["max_angle_jump"] == pytest.approx(5.0, abs=0.5)
    assert m["max_frame_distance"] == pytest.approx(
        float(np.linalg.norm(np.diff(smooth, axis=0), axis=1).max()), rel=1e-6)
    jumpy = render(np.array([40.0, 45.0, 50.0, 110.0, 115.0, 120.0]))
    assert oracle.measure(jumpy)["max_angle_jump"] == pytest.approx(60.0, abs=0.5)
    # across 0°: 350° → 10° is a 20° step, not 340°
    assert oracle.measure(render(np.array([350.0, 10.0])))["max_angle_jump"] == pytest.approx(20.0, abs=0.5)
    assert np.abs(angle_difference(recover_angle(smooth), np.arange(40.0, 121.0, 5.0))).max() <= 0.25


def tiny_pendulum(rounds: int = 1) -> ExperimentConfig:
    """The pendulum flow shrunk to about a minute: 3000 images, a small model, 1 retraining."""
    return ExperimentConfig(
        name="tiny-pendulum", torch_threads=THREADS,
        data=Pendulum.Data(n_images=3000),
        model=ModelConfig(x_dim=256, encoder_hidden=128, decoder="residual", decoder_hidden=64,
                          decoder_layers=2, mean_activation="sigmoid", bandwidth="cluster_spread",
                          n_centres=64),
        train=TrainConfig(lr=1e-3, batch_size=64, warmup_std=0.4, warmup_steps=400,
                          rbf_phase="variance", rbf_steps=100, centre_refresh_every=100,
                          max_retries=0),
        stream=StreamConfig(rounds=rounds, demo_frames=30, frames=12, geodesic_points=32,
                            geodesic_graph_latents=1000),
    )


@pytest.fixture(scope="module")
def pendulum_run(prefect_api, tmp_path_factory, sqlite_store):
    from flows.stream import stream_active_learning

    root = tmp_path_factory.mktemp("pendulum")
    cfg = tiny_pendulum()
    uri = sqlite_store(root / "store" / "mlflow.db")
    result = stream_active_learning(cfg, uri=uri, outputs=str(root / "out"))
    return cfg, Tracker(cfg.name, uri), result


def test_the_deciding_rule_makes_the_requests_and_every_rule_is_recorded(pendulum_run):
    """trajectories.csv: the deciding rule (the config's, mf) is named on every row, its ratio
    is max MF / τ, a pair exceeds iff its ratio is above 1, a round requests exactly its
    exceeding pairs (the last round none); every built-in rule's ratio is there and positive."""
    import pandas as pd

    from geoal.decision import BUILTIN

    cfg, _, result = pendulum_run
    rows = pd.read_csv(Path(result.out) / "trajectories.csv")
    assert set(rows["rule"]) == {"mf"}
    assert (rows["ratio"] == rows["max_mf_over_tau"]).all()
    assert (rows["exceeds"] == (rows["ratio"] > 1)).all()
    for rule in BUILTIN[1:]:
        assert (rows[f"ratio_{rule}"] > 0).all(), rule
    for r in result.tables["rounds"]:
        asked = r["requested"].split() if isinstance(r["requested"], str) else []
        flagged = rows[(rows["round"] == r["round"]) & rows["exceeds"]]["pair"].tolist()
        assert asked == (flagged if r["round"] < cfg.stream.rounds else []), r["round"]


def test_flow_queries_retrains_and_logs_every_round(pendulum_run):
    """Round 0 must find a pair above τ (the 30° gaps of R1 ∪ R2 are crossed by A2→A3 and
    A4→A1); its demonstrations join round 1's data, and every metric is logged per round."""
    cfg, tracker, result = pendulum_run
    rounds = result.tables["rounds"]
    run = tracker.client.get_run(result.parent_run_id)
    assert run.info.status == "FINISHED"
    first = rounds[0]
    assert first["n_exceeding"] >= 1, "no trajectory exceeded τ at round 0: nothing to query"
    assert len(rounds) == 2  # one query-and-retrain cycle (rounds = 1)
    n_requested = len(first["requested"].split())
    assert first["n_demonstrations"] == n_requested == first["n_exceeding"]
    assert rounds[1]["n_train"] == cfg.data.n_images + n_requested * cfg.stream.demo_frames
    keys = ["n_demonstrations", "tau", "alpha"] + [
        f"{m}_{p}" for p in PAIRS for m in ("max_mf_over_tau", "max_angle_jump", "max_frame_distance")]
    for key in keys:
        hist = tracker.metric_history(result.parent_run_id, key)
        assert [s for s, _ in hist] == [0, 1], key
        assert [v for _, v in hist] == pytest.approx([r[key] for r in rounds]), key
    # the exceed decision is exactly max MF / τ > 1
    for row in result.tables["trajectories"]:
        assert row["exceeds"] == (row["max_mf_over_tau"] > 1.0)


def test_flow_keeps_every_demonstration_with_its_provenance(pendulum_run):
    cfg, _, result = pendulum_run
    demos = RunStore(result.out).arrays("demos")
    requested = result.tables["rounds"][0]["requested"].split()
    assert len(demos["observations"]) == len(requested) * cfg.stream.demo_frames
    assert set(demos["round"].tolist()) == {0}
    anchors = np.asarray(cfg.data.anchors)
    for k in np.unique(demos["pair"]):
        pair = pairs(len(anchors), cfg.stream.cyclic)[k]
        assert pair.name in requested
        angles = demos["states"][demos["pair"] == k, 0]
        assert angles[0] == pytest.approx(anchors[pair.i]) and angles[-1] == pytest.approx(anchors[pair.j])
    # each stored image is its stored angle's rendering plus noise
    residual = demos["observations"] - render(demos["states"][:, 0])
    assert residual.std() < 0.05


def test_flow_logs_the_three_figures_per_round(pendulum_run):
    _, tracker, result = pendulum_run
    folder = tracker.artifact_dir(result.parent_run_id)
    for r in range(len(result.tables["rounds"])):
        for name in ("latent_mf.png", "strips.png", "mf_profiles.png"):
            data = (folder / f"round-{r}" / name).read_bytes()
            assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 5000, name
    for name in ("rounds.csv", "trajectories.csv", "demos.npz"):
        assert (folder / name).stat().st_size > 0


def test_flow_logs_each_rounds_model_its_data_and_a_description(pendulum_run):
    """Each round's model is an MLflow model that reconstructs as that round's checkpoint; the
    initial images, the anchors and the demonstrations are the run's datasets; the parent
    run's description is the rounds' table with the headline."""
    import mlflow
    import mlflow.data
    import mlflow.pytorch
    import torch

    from geoal.model import load_model
    from geoal.tracking import DESCRIPTION

    cfg, tracker, result = pendulum_run
    mlflow.set_tracking_uri(tracker.uri)
    x = torch.as_tensor(render(np.array([40.0, 135.0, 250.0])), dtype=torch.float32)
    for r in range(len(result.tables["rounds"])):
        loaded = mlflow.pytorch.load_model(tracker.logged_model(result.parent_run_id, f"round-{r}"))
        ckpt, _ = load_model(f"{result.out}/round-{r}/model.pt")
        with torch.no_grad():
            np.testing.assert_array_equal(loaded(x).numpy(), ckpt(x).numpy())
    run = tracker.client.get_run(result.parent_run_id)
    digests = {d.dataset.name: d.dataset.digest for d in run.inputs.dataset_inputs}
    demos = RunStore(result.out).arrays("demos")["observations"]
    assert digests["demonstrations"] == mlflow.data.from_numpy(demos).digest
    assert set(digests) == {"initial", "anchors", "demonstrations"}
    text = run.data.tags[DESCRIPTION]
    assert text.startswith(f"**{cfg.name}**: {result.headline}") and "A2A3 MF/τ" in text
    last = result.tables["rounds"][-1]
    assert result.headline.endswith(f"({int(last['n_demonstrations'])} demonstrations)")


def test_decide_repeats_the_runs_own_decisions_and_refuses_bad_input(pendulum_run, monkeypatch,
                                                                      tmp_path, capsys):
    """`geoal decide RUN_ID --pair P` on the run's last round gives the verdict and every
    rule's ratio the loop logged for that pair (the same round graph, solver and reference
    curves); two observations from a file decide too (an anchor pair given as observations: the
    same answer); bad input is one line and exit 2."""
    import numpy as np
    import pandas as pd

    from geoal import cli, settings

    cfg, tracker, result = pendulum_run
    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracker.uri)
    monkeypatch.setattr(settings, "OUTPUTS_DIR", Path(result.out).parents[1])
    rows = pd.read_csv(Path(result.out) / "trajectories.csv")
    last = rows[rows["round"] == rows["round"].max()].set_index("pair")

    def printed(out: str, pair: str) -> None:
        for rule in ("mf", "stretch", "lambda_max", "uncertainty"):
            logged = last.loc[pair, "max_mf_over_tau" if rule == "mf" else f"ratio_{rule}"]
            line = next(ln for ln in out.splitlines() if ln.split()[:1] == [rule])
            assert f"{logged:.3g}" == line.split()[1], (line, logged)
        assert ("ask for a demonstration" in out) == bool(last.loc[pair, "exceeds"])

    for pair in ("A1A2", "A2A3"):
        assert cli.main(["decide", result.parent_run_id, "--pair", pair]) == 0
        printed(capsys.readouterr().out, pair)
    anchors = np.load(Path(result.out) / "data.npz")["anchors"]
    np.savez(tmp_path / "two.npz", observations=anchors[[1, 2]])
    assert cli.main(["decide", result.parent_run_id, "--file", str(tmp_path / "two.npz")]) == 0
    printed(capsys.readouterr().out, "A2A3")
    np.savez(tmp_path / "three.npz", observations=anchors[:3])
    for argv, message in [
        (["--pair", "A1A9"], "the run's pairs are A1A2, A2A3, A3A4, A4A1"),
        (["--file", str(tmp_path / "three.npz")], "must be (2, 256)"),
        (["--pair", "A1A2", "--round", "7"], "has no trained round 7"),
        ([], "give --pair"),
    ]:
        assert cli.main(["decide", result.parent_run_id, *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert cli.main(["decide", "0" * 32, "--pair", "A1A2"]) == 2
    assert "no stream run" in capsys.readouterr().err


def test_geodesic_references_are_the_rounds_own_decisions(pendulum_run):
    """``stream.reference.curve: geodesic`` on the run's last round: every reference curve is
    the decision `geoal.stream.decide` makes between its k-NN path's ends under the round's
    graph (the same points, resampled to the path's count), and the thresholds come from them
    — the graph paths' thresholds are other numbers."""
    import torch

    from geoal.config import ReferenceConfig
    from geoal.decision import reference_curves
    from geoal.experiments import experiment
    from geoal.geometry import curve_length, resample
    from geoal.seeding import derive_seed
    from geoal.store import DATA
    from geoal.stream import (
        anchor_latents,
        decide,
        round_data,
        round_decisions,
        round_fit,
        round_graph,
    )

    cfg, _, result = pendulum_run
    store = RunStore(result.out)
    x0, r = store.arrays(DATA)["initial"], store.fitted_rounds()[-1]
    x = round_data(x0, store, r)
    fit_ = round_fit(x0, store, r, x)
    scfg = cfg.stream.model_copy(update={"reference": ReferenceConfig(curves=20, curve="geodesic")})
    graph = round_graph(fit_, anchor_latents(fit_, experiment(cfg).oracle), scfg)
    geo = round_decisions(fit_, scfg, cfg.seed, r, len(x0), x, graph)
    paths = reference_curves(fit_.latents[: len(x0)], scfg.reference,
                             torch.Generator().manual_seed(derive_seed(cfg.seed, "reference", r)))
    lengths = [curve_length(lambda z: z, resample(decide(fit_, p[0], p[-1], scfg, graph).points,
                                                  len(p)))
               for p in paths[:5]]  # latent lengths of five of the twenty, solved again
    assert geo.thresholds["stretch"].lengths[:5] == pytest.approx(lengths, rel=1e-5)
    plain = scfg.model_copy(update={"reference": ReferenceConfig(curves=20)})
    graph_paths = round_decisions(fit_, plain, cfg.seed, r, len(x0), x, graph)
    assert graph_paths.thresholds["stretch"].lengths != geo.thresholds["stretch"].lengths


@pytest.fixture(scope="module")
def pendulum_quick_round_zero():
    """configs/pendulum-quick.yaml, seed 0, round 0 (≈ 1½ min): the fit, the trajectories of
    its four pairs by name, the fold share of its latents, and the precision it trained in."""
    import torch

    from geoal.config_loader import load_config
    from geoal.experiments import experiment
    from geoal.experiments.pendulum import fold_share
    from geoal.fit import fit
    from geoal.machine import resolve_precision
    from geoal.stream import round_decisions, trajectories

    cfg = load_config(Path(__file__).parents[1] / "configs" / "pendulum-quick.yaml")
    exp = experiment(cfg)
    x = torch.as_tensor(exp.initial_data(), dtype=torch.float32)
    result = fit(cfg, x, cfg.seed)
    decisions = round_decisions(result, cfg.stream, cfg.seed, 0, len(x), x)
    trajs = {t.name: t for t in trajectories(result, exp.oracle, cfg.stream, decisions)}
    return trajs, fold_share(result.latents.numpy(), exp.images.angles), resolve_precision(cfg)


@pytest.mark.slow
@pytest.mark.xdist_group("pendulum-quick")  # one worker trains the shared fixture
def test_pendulum_quick_round_zero_asks_where_the_model_is_wrong(pendulum_quick_round_zero):
    """The method's claim at round 0: no folds; both gap-crossing pairs (A2→A3, A4→A1) are
    flagged by the config's rule and decode as jumps, not rotations; and the rule agrees with
    the oracle's measure on every pair — a pair whose decoded movement jumps by more than 20°
    is flagged, a pair not flagged decodes smoothly (≤ 10° per frame)."""
    trajs, folds, _ = pendulum_quick_round_zero
    assert folds < 0.01
    for name in ("A2A3", "A4A1"):
        assert trajs[name].exceeds and trajs[name].metrics["max_angle_jump"] > 20.0, name
    for name, t in trajs.items():
        jump = t.metrics["max_angle_jump"]
        assert t.exceeds or jump <= 10.0, (name, jump)
        assert jump <= 20.0 or t.exceeds, (name, jump)


@pytest.mark.slow
@pytest.mark.xdist_group("pendulum-quick")
def test_pendulum_quick_round_zero_is_the_papers_before(pendulum_quick_round_zero):
    """The paper's Figs. pendulum_*_before_active on configs/pendulum-quick.yaml seed 0: only
    the gap-crossing pairs are flagged, and the pairs inside a range (A1→A2, A3→A4) decode as
    smooth movements (docs/reports/decisions.md: 5 of 5 seeds in float32 under the config's
    rule and warm-up)."""
    trajs, _, _ = pendulum_quick_round_zero
    assert {n for n, t in trajs.items() if t.exceeds} == {"A2A3", "A4A1"}
    for name in ("A1A2", "A3A4"):
        assert trajs[name].metrics["max_angle_jump"] <= 10.0


def test_the_loop_stops_after_a_round_that_requested_nothing(tmp_path):
    """`StreamState.read`: a round whose ``requested`` cell is empty (read back as NaN) ended the
    loop; one that requested pairs did not; the round limit ends it too."""
    import pandas as pd

    from geoal.stream import StreamState, requested_pairs

    store, cfg = RunStore(tmp_path), StreamConfig(rounds=3)
    assert StreamState.read(store, cfg) == StreamState(0, (), False)
    store.write("rounds", pd.DataFrame({"round": [0], "requested": ["A1A2 A4A1"]}))
    assert requested_pairs(store.table("rounds")) == [["A1A2", "A4A1"]]
    assert not StreamState.read(store, cfg).stopped
    store.write("rounds", pd.DataFrame({"round": [0, 1], "requested": ["A1A2", ""]}))
    assert requested_pairs(store.table("rounds")) == [["A1A2"], []]
    assert StreamState.read(store, cfg) == StreamState(2, (), True)
    store.write("rounds", pd.DataFrame({"round": [0, 1, 2, 3], "requested": ["A1A2"] * 4}))
    assert StreamState.read(store, cfg).stopped  # past the round limit
