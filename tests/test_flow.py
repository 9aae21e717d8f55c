"""The pool flow end to end on a tiny config: a real Prefect API (test harness) and a real
MLflow sqlite store in a temporary folder. The flow runs twice (determinism)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from geoal import cli, report
from geoal.config import AcquisitionConfig
from geoal.experiments import experiment
from geoal.experiments.npz import Npz
from geoal.experiments.toy import Toy
from geoal.tracking import Tracker
from tests.conftest import tiny_config

STRATEGIES = ("mf", "max_entropy", "random", "max_loss", "mf_diverse")
PNG = b"\x89PNG\r\n\x1a\n"
REGISTERED = "tiny-best"


@pytest.fixture(scope="session")
def flow_runs(prefect_api, tmp_path_factory, sqlite_store):
    """(cfg, tracker, first result, second result): the tiny config run twice on the same
    points — generated toy data first, then the same arrays as a user's .npz file."""
    from flows.pool import pool_active_learning

    root = tmp_path_factory.mktemp("flow")
    cfg = tiny_config(warmup_steps=100, rbf_steps=100, max_retries=0).model_copy(update={
        "data": Toy.Data(n_train=600, n_test=300, n_pool=300),
        "acquisition": AcquisitionConfig(strategies=STRATEGIES, seeds=(0,), k=4, rounds=2),
    })
    data = experiment(cfg).dataset()
    np.savez(root / "mine.npz", train=data.train, test=data.test, pool=data.pool)
    user = cfg.model_copy(update={"data": Npz.Data(path=str(root / "mine.npz"))})
    uri = sqlite_store(root / "store" / "mlflow.db")
    runs = [pool_active_learning(c, uri=uri, outputs=str(root / "out"), register_as=register)
            for c, register in ((cfg, REGISTERED), (user, None))]
    return cfg, Tracker(cfg.name, uri), *runs


def test_every_lane_logs_every_round(flow_runs):
    cfg, tracker, first, _ = flow_runs
    acq = cfg.acquisition
    children = tracker.children(first.parent_run_id)
    assert sorted(r.data.tags["strategy"] for r in children) == sorted(STRATEGIES)
    for run in children:
        assert run.info.status == "FINISHED"
        for key in ("test_recon_error", "train_neg_bound", "tau", "alpha", "n_train"):
            hist = tracker.metric_history(run.info.run_id, key)
            assert [s for s, _ in hist] == list(range(acq.rounds + 1)), key
        n_train = [v for _, v in tracker.metric_history(run.info.run_id, "n_train")]
        assert n_train == [cfg.data.n_train + acq.k * r for r in range(acq.rounds + 1)]
    # round 0 is one model per seed, shared by every strategy
    round0 = {tracker.metric_history(r.info.run_id, "test_recon_error")[0][1] for r in children}
    assert len(round0) == 1
    assert tracker.client.get_run(first.parent_run_id).info.status == "FINISHED"


def test_acquired_points_leave_the_pool_once_with_provenance(flow_runs):
    cfg, _, first, _ = flow_runs
    acq = cfg.acquisition
    data = experiment(cfg).dataset()
    for s in STRATEGIES:
        got = pd.read_csv(f"{first.out}/{s}-seed0/acquired.csv")
        assert len(got) == acq.k * acq.rounds and got["pool_index"].is_unique
        assert got.groupby("round").size().to_dict() == {r: acq.k for r in range(acq.rounds)}
        assert set(got["strategy"]) == {s} and set(got["seed"]) == {0}
        np.testing.assert_array_equal(got[["x_0", "x_1"]].to_numpy(np.float32),
                                      data.pool[got["pool_index"].to_numpy()])
        assert np.isfinite(got["score"]).all()


def test_parent_run_holds_the_comparison(flow_runs):
    cfg, tracker, first, _ = flow_runs
    folder = tracker.artifact_dir(first.parent_run_id)
    for name in ("error_curves.png", "acquired_points.png", "latent_mf.png"):
        data = (folder / name).read_bytes()
        assert data[:8] == PNG and len(data) > 10_000, name
    for name in ("rounds.csv", "lanes.csv", "comparison.csv", "pairwise.csv", "acquired.csv",
                 "pick_regions.csv"):
        assert len(pd.read_csv(folder / name)) > 0, name
    assert len(pd.read_csv(folder / "acquired.csv")) == len(STRATEGIES) * 4 * 2  # k · R per lane
    assert "| mf |" in (folder / "report.md").read_text()
    rounds = pd.read_csv(folder / "rounds.csv")
    assert len(rounds) == len(STRATEGIES) * (cfg.acquisition.rounds + 1)
    assert (folder / "config.yaml").read_text().startswith("name: tiny")
    metrics = tracker.client.get_run(first.parent_run_id).data.metrics
    assert metrics["auc_ratio_random_random"] == pytest.approx(1.0)
    for s in STRATEGIES:
        assert {f"final_error_{s}", f"auc_{s}", f"final_ratio_random_{s}"} <= set(metrics)
    table = pd.DataFrame(first.tables["comparison"]).set_index("strategy")
    assert table.loc["mf", "auc_mean"] == pytest.approx(metrics["auc_mf"])


def test_the_same_seed_acquires_the_same_points(flow_runs):
    """Also: a user's .npz holding the toy arrays gives the toy run's results."""
    _, tracker, first, second = flow_runs
    assert first.parent_run_id != second.parent_run_id
    for s in STRATEGIES:
        a = pd.read_csv(f"{first.out}/{s}-seed0/acquired.csv")
        b = pd.read_csv(f"{second.out}/{s}-seed0/acquired.csv")
        assert a["pool_index"].tolist() == b["pool_index"].tolist(), s
    ra = pd.read_csv(f"{first.out}/rounds.csv")["test_recon_error"]
    rb = pd.read_csv(f"{second.out}/rounds.csv")["test_recon_error"]
    assert ra.tolist() == rb.tolist()


def _refused(capsys, monkeypatch, tmp_path, argv: list[str]) -> str:
    """``geoal ARGV`` in this process against a store that does not exist yet: exit status 2,
    one line, no traceback, and no store created (nothing left behind). Returns the line."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert not (tmp_path / "mlflow.db").exists()  # no store, no run left behind
    last = err.strip().splitlines()[-1]
    assert last.startswith("geoal: error: ")
    return last


def test_run_rejects_an_impossible_budget_before_any_run(tmp_path, capsys, monkeypatch):
    last = _refused(capsys, monkeypatch, tmp_path,
                    ["run", "configs/toy-quick.yaml", "--set", "acquisition.k=1000"])
    assert last.startswith("geoal: error: acquisition: 3 rounds")


@pytest.mark.parametrize(("override", "needle"), [
    ("model.x_dim=3", "model.x_dim: the pendulum images have D = 256, got 3"),
    ("model.z_dim=3", "model.z_dim: the pendulum flow draws a 2-D latent map"),
    ("data.path=x.npz", "x.npz: no such data file"),  # the npz experiment, pool-based
])
def test_pendulum_run_rejects_a_model_that_does_not_fit_before_any_run(tmp_path, capsys,
                                                                       monkeypatch, override,
                                                                       needle):
    assert needle in _refused(capsys, monkeypatch, tmp_path,
                              ["run", "configs/pendulum-quick.yaml", "--set", override])


def test_the_curves_tag_equals_the_metric_histories(flow_runs):
    """`geoal compare` reads each lane's curves from one tag (one search for all lanes); with
    the tag gone it reads the metric histories: the same table, the same numbers."""
    from geoal.tracking import CURVES

    _, tracker, first, _ = flow_runs
    fast = tracker.child_histories(report.ERROR, ("strategy", "seed"))
    lanes = tracker.children(first.parent_run_id)
    assert lanes and all(CURVES in run.data.tags for run in lanes)
    for run in lanes:
        tracker.client.delete_tag(run.info.run_id, CURVES)
    try:
        slow = tracker.child_histories(report.ERROR, ("strategy", "seed"))
    finally:
        for run in lanes:
            tracker.client.set_tag(run.info.run_id, CURVES, run.data.tags[CURVES])
    assert len(fast) > 0 and list(fast.columns) == list(slow.columns)
    key = ["parent_run_id", "strategy", "seed", "step"]
    pd.testing.assert_frame_equal(fast.sort_values(key, ignore_index=True),
                                  slow.sort_values(key, ignore_index=True), check_dtype=False)


def test_compare_reads_every_finished_run_back_from_mlflow(flow_runs, capsys, monkeypatch):
    """The two flow runs (toy data; the same arrays as a user's .npz — two configs) as one
    table: lanes read back from the child runs equal each run's own comparison."""
    from geoal import cli

    cfg, tracker, first, second = flow_runs
    rounds = report.lane_rounds(tracker.child_histories(report.ERROR, ("strategy", "seed")))
    assert set(rounds["parent_run_id"]) == {first.parent_run_id, second.parent_run_id}
    assert len(rounds) == 2 * len(STRATEGIES) * (cfg.acquisition.rounds + 1)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracker.uri)
    assert cli.main(["compare", cfg.name]) == 0  # two configs (toy, npz): a table each
    out = capsys.readouterr().out
    assert "2 distinct configs, one table each" in out
    assert out.count("1 finished runs") == 2 and "data.kind=toy" in out
    assert sum(line.startswith("| mf |") for line in out.splitlines()) == 2
    assert cli.main(["compare", cfg.name, "--all"]) == 0  # pooled only when asked
    out = capsys.readouterr().out
    assert "2 finished runs, 2 configs pooled (--all)" in out
    row = next(line for line in out.splitlines() if line.startswith("| mf |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    own = pd.DataFrame(first.tables["comparison"]).set_index("strategy").loc["mf"]
    assert cells[1:3] == ["2", "2"]  # runs, lanes
    assert float(cells[3]) == pytest.approx(own["final_mean"], rel=1e-3)  # identical lanes


def _reconstruct(model, x: np.ndarray) -> np.ndarray:
    import torch

    with torch.no_grad():
        return model(torch.as_tensor(x)).numpy()


def test_lane_and_round_zero_models_load_from_mlflow_as_their_checkpoints(flow_runs):
    """Each lane's final model and the seed's round-0 model are MLflow models (signature,
    input example) that `mlflow.pytorch.load_model` returns as the IWAE of the checkpoint."""
    import mlflow
    import mlflow.pytorch
    from mlflow.models import get_model_info

    from flows.pool import FINAL_MODEL
    from geoal.model import load_model

    cfg, tracker, first, _ = flow_runs
    mlflow.set_tracking_uri(tracker.uri)
    x = experiment(cfg).dataset().test[:50]
    for run in tracker.children(first.parent_run_id):
        uri = tracker.logged_model(run.info.run_id, FINAL_MODEL)
        info = get_model_info(uri)
        assert tuple(info.signature.inputs.to_dict()[0]["tensor-spec"]["shape"]) == (-1, 2)
        loaded = mlflow.pytorch.load_model(uri)
        ckpt, _ = load_model(f"{first.out}/{run.info.run_name}/round-{cfg.acquisition.rounds}/model.pt")
        np.testing.assert_array_equal(_reconstruct(loaded, x), _reconstruct(ckpt, x))
        assert loaded.variance == "rbf" and float(loaded.rbf.alpha) == float(ckpt.rbf.alpha)
    zero = mlflow.pytorch.load_model(tracker.logged_model(first.parent_run_id, "round0-seed0"))
    ckpt, _ = load_model(f"{first.out}/seed-0/round-0/model.pt")
    np.testing.assert_array_equal(_reconstruct(zero, x), _reconstruct(ckpt, x))


def test_register_points_the_alias_at_the_best_lanes_final_model(flow_runs):
    import mlflow.pytorch

    from flows.pool import best_lane
    from geoal.model import load_model

    cfg, tracker, first, second = flow_runs
    assert first.registered == f"{REGISTERED} v1 @best" and second.registered == ""
    rounds = pd.read_csv(f"{first.out}/rounds.csv")
    last = rounds[rounds["round"] == cfg.acquisition.rounds]
    lane = best_lane(rounds)
    assert lane == "{}-seed0".format(last.loc[last["test_recon_error"].idxmin(), "strategy"])
    version = tracker.client.get_model_version_by_alias(REGISTERED, "best")
    assert tracker.client.get_run(version.run_id).info.run_name == lane
    x = experiment(cfg).dataset().test[:50]
    ckpt, _ = load_model(f"{first.out}/{lane}/round-{cfg.acquisition.rounds}/model.pt")
    np.testing.assert_array_equal(
        _reconstruct(mlflow.pytorch.load_model(f"models:/{REGISTERED}@best"), x), _reconstruct(ckpt, x))


def test_runs_carry_their_datasets_and_the_parent_its_description(flow_runs):
    """train/test/pool on the parent and every lane with the digest of the run's data.npz; the
    experiment is tagged as model training; the parent's description is the comparison."""
    import mlflow.data

    from geoal.tracking import DESCRIPTION, EXPERIMENT_KIND

    cfg, tracker, first, _ = flow_runs
    data = experiment(cfg).dataset()
    want = {k: mlflow.data.from_numpy(getattr(data, k), name=k).digest for k in ("train", "test", "pool")}
    for run in [tracker.client.get_run(first.parent_run_id), *tracker.children(first.parent_run_id)]:
        got = {d.dataset.name: d.dataset.digest for d in run.inputs.dataset_inputs}
        assert got == want, run.info.run_name
    assert tracker.client.get_experiment(tracker.experiment_id).tags[EXPERIMENT_KIND[0]] == EXPERIMENT_KIND[1]
    text = tracker.client.get_run(first.parent_run_id).data.tags[DESCRIPTION]
    assert text.startswith(f"**{cfg.name}**: {first.headline}")
    assert "| strategy | seeds |" in text and "| mf |" in text
    best = pd.DataFrame(first.tables["comparison"]).sort_values("auc_mean").iloc[0]["strategy"]
    assert first.headline.startswith(f"{best} has the lowest error AUC")


def test_every_run_records_what_ran(flow_runs):
    """The resolved precision and device, versions, CPU and threads: tags on the parent and
    every lane; the precision and device also in run.json, where a resume compares them."""
    import json

    import torch

    from geoal import machine

    cfg, tracker, first, _ = flow_runs
    want = machine.runtime_tags(cfg)
    assert want["runtime.precision"] in ("32-true", "bf16-mixed")
    for run in [tracker.client.get_run(first.parent_run_id), *tracker.children(first.parent_run_id)]:
        got = {k: v for k, v in run.data.tags.items() if k.startswith("runtime.")}
        assert got == want, run.info.run_name
    assert want["runtime.torch"] == torch.__version__
    record = json.loads((Path(first.out) / "run.json").read_text())
    assert record["runtime"] == machine.resolved(cfg) == {
        "precision": want["runtime.precision"], "device": want["runtime.device"]}


def test_the_prefect_flow_run_is_named_logs_progress_and_publishes_artifacts(flow_runs):
    """In the Prefect API: the flow run is named after the config and its digest, its task runs
    include the data task, geoal's progress lines are in its logs, and it published the
    comparison (markdown) and a link to the MLflow parent run."""
    from uuid import UUID

    from prefect import get_client
    from prefect.client.schemas.filters import (
        ArtifactFilter,
        ArtifactFilterFlowRunId,
        LogFilter,
        LogFilterFlowRunId,
    )
    from prefect.logging.handlers import APILogHandler

    from geoal.tracking import run_url

    cfg, tracker, first, _ = flow_runs
    APILogHandler().flush()  # the log worker sends in batches
    flow_run_id = UUID(tracker.client.get_run(first.parent_run_id).data.tags["prefect.flow_run_id"])
    with get_client(sync_client=True) as client:
        assert client.read_flow_run(flow_run_id).name == f"{cfg.name}-{cfg.digest()}"
        logs = [entry.message for entry in client.read_logs(
            log_filter=LogFilter(flow_run_id=LogFilterFlowRunId(any_=[flow_run_id])))]
        artifacts = client.read_artifacts(artifact_filter=ArtifactFilter(
            flow_run_id=ArtifactFilterFlowRunId(any_=[flow_run_id])))
        tasks = {t.name for t in client.read_task_runs() if t.flow_run_id == flow_run_id}
    assert {"data", "round0-seed0", "mf-seed0", "comparison"} <= tasks
    assert any(m.startswith("lane mf-seed0 done") for m in logs)  # from the flow
    assert any("round 1/2" in m for m in logs)  # from a lane's task
    keyed = {a.key: a.data for a in artifacts}
    assert "| mf |" in keyed["tiny"] and first.headline in keyed["tiny"]
    assert run_url(tracker.uri, tracker.experiment_id, first.parent_run_id) in keyed["tiny-mlflow"]


def test_scheduled_runs_advance_their_seeds_and_skip_a_repeat(prefect_api, tmp_path, capsys, monkeypatch,
                                                            sqlite_store):
    """`geoal serve --seeds-per-run 1`: each run takes the next seed no finished run of the
    config has run, and `geoal compare` pools them into one table (one config); a scheduled
    run that would repeat a finished one bit for bit is skipped, writing nothing."""
    from flows.pool import pool_active_learning
    from geoal import cli

    cfg = tiny_config(warmup_steps=60, rbf_steps=60, max_retries=0).model_copy(update={
        "name": "nightly", "data": Toy.Data(n_train=400, n_test=200, n_pool=200),
        "acquisition": AcquisitionConfig(strategies=("mf", "random"), seeds=(0,), k=4, rounds=1)})
    uri, out = sqlite_store(tmp_path / "mlflow.db"), str(tmp_path / "out")
    nights = [pool_active_learning(cfg, uri=uri, outputs=out, seeds_per_run=1, skip_repeats=True)
              for _ in range(2)]
    tracker = Tracker(cfg.name, uri)
    seeds = [tracker.client.get_run(r.parent_run_id).data.tags["seeds"] for r in nights]
    assert seeds == ["0", "1"] and not any(r.skipped for r in nights)
    folders = sorted((tmp_path / "out" / cfg.name).iterdir())
    again = pool_active_learning(cfg, uri=uri, outputs=out, skip_repeats=True)  # seed 0 again
    assert again.skipped and again.parent_run_id == nights[0].parent_run_id
    assert sorted((tmp_path / "out" / cfg.name).iterdir()) == folders  # nothing new written
    assert len(tracker._search("tags.`geoal.role` = 'parent'")) == 2
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    assert cli.main(["compare", cfg.name]) == 0
    out_text = capsys.readouterr().out
    assert "2 finished runs, the newest config" in out_text and "distinct configs" not in out_text
    row = next(line for line in out_text.splitlines() if line.startswith("| mf |"))
    assert [c.strip() for c in row.strip("|").split("|")][1:3] == ["2", "2"]  # runs, lanes
