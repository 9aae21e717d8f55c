"""Parallel runs: the pool flow on a real dask.distributed LocalCluster (prefect-dask), started by
the flow or already running (``runner.address``), gives the sequential run's results lane for
lane, and MLflow's sqlite store under concurrent writer processes loses no metric point."""

from __future__ import annotations

import multiprocessing
import os

import pandas as pd
import pytest

from geoal.config import AcquisitionConfig, RunnerConfig
from geoal.experiments.toy import Toy
from geoal.tracking import Tracker
from tests.conftest import tiny_config

METRICS = ["test_recon_error", "train_neg_bound", "tau", "alpha", "n_train"]


@pytest.fixture(scope="module")
def both_runners(prefect_api, tmp_path_factory, sqlite_store):
    from flows.pool import pool_active_learning

    root = tmp_path_factory.mktemp("parallel")
    # the runners must agree bit for bit however long a training is: 60 + 60 steps suffice
    cfg = tiny_config(warmup_steps=60, rbf_steps=60, max_retries=0).model_copy(update={
        "name": "parallel", "torch_threads": 1,
        "data": Toy.Data(n_train=600, n_test=300, n_pool=300),
        "acquisition": AcquisitionConfig(strategies=("mf", "max_entropy", "random"), seeds=(0, 1),
                                         k=4, rounds=2),
    })
    uri = sqlite_store(root / "mlflow.db")
    runners = {"sequential": RunnerConfig(kind="sequential"),
               "dask": RunnerConfig(kind="dask", workers=2)}
    out = {kind: pool_active_learning(cfg.model_copy(update={"runner": r}),
                                      uri=uri, outputs=str(root / kind), fresh=True)
           for kind, r in runners.items()}
    # an existing cluster (--dask-address): its workers get the Prefect API from their
    # environment; forked from the fork server the dask run started (its modules imported)
    import dask
    from distributed import LocalCluster
    from prefect.settings import PREFECT_API_URL

    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}), \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                         env={"PREFECT_API_URL": PREFECT_API_URL.value()}) as cluster:
        c = cfg.model_copy(update={"runner": RunnerConfig(kind="dask",
                                                          address=cluster.scheduler_address)})
        out["address"] = pool_active_learning(c, uri=uri, outputs=str(root / "address"), fresh=True)
    return cfg, Tracker(cfg.name, uri), out


def test_dask_and_sequential_runs_give_identical_metrics_per_lane(both_runners):
    cfg, _, out = both_runners
    key = ["strategy", "seed", "round"]
    seq, par, addr = (pd.read_csv(f"{out[k].out}/rounds.csv").sort_values(key)
                      .reset_index(drop=True)[key + METRICS] for k in ("sequential", "dask", "address"))
    assert len(seq) == 3 * 2 * (cfg.acquisition.rounds + 1)
    pd.testing.assert_frame_equal(seq, par, check_exact=True)
    pd.testing.assert_frame_equal(seq, addr, check_exact=True)
    for lane in ("mf-seed0", "max_entropy-seed1", "random-seed1"):
        a, b, c = (pd.read_csv(f"{out[k].out}/{lane}/acquired.csv")
                   for k in ("sequential", "dask", "address"))
        pd.testing.assert_frame_equal(a, b, check_exact=True)
        pd.testing.assert_frame_equal(a, c, check_exact=True)


@pytest.mark.parametrize("kind", ["dask", "address"])
def test_every_child_run_of_the_dask_runs_is_complete(both_runners, kind):
    cfg, tracker, out = both_runners
    children = tracker.children(out[kind].parent_run_id)
    assert len(children) == 6
    for run in children:
        assert run.info.status == "FINISHED"
        for key in METRICS:
            steps = [s for s, _ in tracker.metric_history(run.info.run_id, key)]
            assert steps == list(range(cfg.acquisition.rounds + 1)), key
    parent = tracker.client.get_run(out[kind].parent_run_id)
    assert parent.info.status == "FINISHED" and "auc_mf" in parent.data.metrics


def _writer(uri: str, run_id: str, n: int) -> None:
    """One writer process: n metric batches (3 keys each) at steps 0..n−1."""
    tracker = Tracker("writers", uri)
    for step in range(n):
        tracker.log_metrics(run_id, {"a": step, "b": 2.0 * step, "c": -step}, step=step)


def test_concurrent_writers_lose_no_metric_point(tmp_path, sqlite_store):
    uri = sqlite_store(tmp_path / "mlflow.db")
    tracker = Tracker("writers", uri)  # the database and experiment exist before the fan-out
    parent = tracker.start_parent("writers", {"n": 1})
    runs = [tracker.start_child(parent, f"w{i}", {"seed": i}) for i in range(4)]
    n = 60
    # separate processes, each with its own connections to the store; forked from one server that
    # imported geoal.tracking (MLflow) once, never from this process, whose store is open
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["geoal.tracking"])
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


@pytest.mark.parametrize(("workers", "threads", "cores", "expected"), [
    (None, None, 8, (8, 1)),  # one lane per core
    (2, None, 8, (2, 4)),     # fewer workers: the cores go to torch threads
    (None, 2, 8, (4, 2)),     # torch_threads given: as many workers as fit
    (3, None, 2, (3, 1)),     # more workers than cores: one thread each (oversubscribed, warned)
])
def test_a_local_cluster_does_not_oversubscribe_the_cores(workers, threads, cores, expected):
    from flows.common import dask_layout

    cfg = tiny_config().model_copy(update={"torch_threads": threads,
                                           "runner": RunnerConfig(kind="dask", workers=workers)})
    assert dask_layout(cfg, cores=cores) == expected


def _closing_lines() -> list[str]:
    """The lines a Dask worker's loggers let through of a cluster closing under it (the
    heartbeat's traceback, the cancelled task) and of a memory warning, in this process."""
    import logging

    from distributed.comm.core import CommClosedError

    seen: list[str] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: seen.append(record.getMessage())
    worker = logging.getLogger("distributed.worker")
    machine = logging.getLogger("distributed.worker.state_machine")
    top = logging.getLogger("distributed")  # where both loggers' lines go
    top.addHandler(handler)
    try:
        try:
            raise CommClosedError("in <TCP (closed) ConnectionPool.heartbeat_worker>")
        except OSError:
            worker.exception("Failed to communicate with scheduler during heartbeat.")
        machine.warning("Async instruction for <Task cancelled name=\"execute('lane_task-1')\"> "
                        "ended with CancelledError")
        worker.warning("Worker is at 85% memory usage.")
    finally:
        top.removeHandler(handler)
    return seen


@pytest.mark.slow  # beside the Dask fault tests whose output it keeps clean
def test_a_local_cluster_s_workers_drop_the_lines_of_its_closing_and_no_others(prefect_api):
    """A worker of the LocalCluster a run starts (its scheduler the command's own) drops the
    heartbeat traceback and the cancelled-task line of the cluster closing under it, and keeps
    every other line; a process outside such a cluster (a user's worker) keeps them all."""
    import flows.common as common

    cfg = tiny_config().model_copy(update={"torch_threads": 1,
                                           "runner": RunnerConfig(kind="dask", workers=1)})
    with common.lane_runner(cfg) as (runner, _):
        (local,) = runner.client.run(_closing_lines).values()
    assert local == ["Worker is at 85% memory usage."]
    assert os.environ.get(common.LOCAL_WORKER_ENV) is None
    assert len(_closing_lines()) == 3
