"""Parallel runs: the pool flow on a real dask.distributed LocalCluster (prefect-dask) gives the
sequential run's results lane for lane, and MLflow's sqlite store under concurrent writer
processes loses no metric point."""

from __future__ import annotations

import multiprocessing

import pandas as pd
import pytest

from geoal.config import AcquisitionConfig, RunnerConfig, ToyDataConfig
from geoal.tracking import Tracker
from tests.conftest import tiny_config

METRICS = ["test_recon_error", "train_neg_bound", "tau", "alpha", "n_train"]


@pytest.fixture(scope="module")
def both_runners(prefect_api, tmp_path_factory):
    from flows.pool import pool_active_learning

    root = tmp_path_factory.mktemp("parallel")
    cfg = tiny_config(warmup_steps=100, rbf_steps=100, max_retries=0).model_copy(update={
        "name": "parallel", "torch_threads": 1,
        "data": ToyDataConfig(n_train=600, n_test=300, n_pool=300),
        "acquisition": AcquisitionConfig(strategies=("mf", "max_entropy", "random"), seeds=(0, 1),
                                         k=4, rounds=2),
    })
    uri = f"sqlite:///{root / 'mlflow.db'}"
    out = {}
    for kind in ("sequential", "dask"):
        c = cfg.model_copy(update={"runner": RunnerConfig(kind=kind, workers=2)})
        out[kind] = pool_active_learning(c.model_dump(mode="json"), uri=uri,
                                         outputs=str(root / kind), fresh=True)
    return cfg, Tracker(cfg.name, uri), out


def test_dask_and_sequential_runs_give_identical_metrics_per_lane(both_runners):
    cfg, _, out = both_runners
    seq, par = (pd.read_csv(f"{out[k]['out']}/rounds.csv") for k in ("sequential", "dask"))
    key = ["strategy", "seed", "round"]
    seq, par = (f.sort_values(key).reset_index(drop=True)[key + METRICS] for f in (seq, par))
    assert len(seq) == 3 * 2 * (cfg.acquisition.rounds + 1)
    pd.testing.assert_frame_equal(seq, par, check_exact=True)
    for lane in ("mf-seed0", "max_entropy-seed1", "random-seed1"):
        a, b = (pd.read_csv(f"{out[k]['out']}/{lane}/acquired.csv") for k in ("sequential", "dask"))
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_every_child_run_of_the_dask_run_is_complete(both_runners):
    cfg, tracker, out = both_runners
    children = tracker.children(out["dask"]["parent_run_id"])
    assert len(children) == 6
    for run in children:
        assert run.info.status == "FINISHED"
        for key in METRICS:
            steps = [s for s, _ in tracker.metric_history(run.info.run_id, key)]
            assert steps == list(range(cfg.acquisition.rounds + 1)), key
    parent = tracker.client.get_run(out["dask"]["parent_run_id"])
    assert parent.info.status == "FINISHED" and "auc_mf" in parent.data.metrics


def _writer(uri: str, run_id: str, n: int) -> None:
    """One writer process: n metric batches (3 keys each) at steps 0..n−1."""
    tracker = Tracker("writers", uri)
    for step in range(n):
        tracker.log_metrics(run_id, {"a": step, "b": 2.0 * step, "c": -step}, step=step)


def test_concurrent_writers_lose_no_metric_point(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = Tracker("writers", uri)  # the database and experiment exist before the fan-out
    parent = tracker.start_parent("writers", {"n": 1})
    runs = [tracker.start_child(parent, f"w{i}", i) for i in range(6)]
    n = 60
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(uri, run_id, n)) for run_id in runs]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=300)
    assert [p.exitcode for p in procs] == [0] * len(procs)
    for run_id in runs:
        for key, scale in (("a", 1.0), ("b", 2.0), ("c", -1.0)):
            hist = tracker.metric_history(run_id, key)
            assert hist == [(s, scale * s) for s in range(n)], key
