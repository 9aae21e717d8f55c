"""Wiring shared by the flows: the config at a task's entry, the run folder and MLflow runs
around a flow (new or continued after a crash), and the task runner of the lanes."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pandas as pd
import torch
from prefect.task_runners import TaskRunner, ThreadPoolTaskRunner

from geoal import runs, settings
from geoal.config import ExperimentConfig, config_from_dict
from geoal.tracking import Tracker, check_store

log = logging.getLogger("geoal.flows")


def setup(config: dict) -> ExperimentConfig:
    """The validated config, with torch's thread count set once and geoal's progress lines on
    (the task's entry point, also in a Dask worker process)."""
    settings.configure_logging()
    cfg = config_from_dict(config)
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    return cfg


# ----------------------------------------------------------------------------- runs


def open_run(cfg: ExperimentConfig, config: dict, flow_name: str, uri: str | None,
             outputs: str | None, lanes: Sequence[tuple[str, int]] = (),
             fresh: bool = False) -> tuple[Tracker, runs.RunFolder]:
    """The flow run's folder and MLflow runs: the newest unfinished run of the same config
    (`geoal.runs.run_key`) and store, continued, or else a new parent run with one child run
    per (strategy, seed) lane, all created before any task starts.

    Args:
        fresh: start a new run even if an unfinished one exists.

    Raises:
        RunError: the unfinished run's MLflow runs are gone from the store.
        CheckpointError: a model file of the unfinished run does not load (nothing is changed).
    """
    check_store(uri or settings.mlflow_tracking_uri())
    tracker = Tracker(cfg.name, uri)
    root = Path(outputs or settings.OUTPUTS_DIR) / cfg.name
    key = runs.run_key(cfg)
    run = None if fresh else runs.claim(root, key, tracker.uri)
    if run is not None:
        ids = [run.parent_run_id, *run.children.values()]
        lost = [i for i in ids if not tracker.exists(i)]
        try:
            runs.check_checkpoints(run.path)
        except Exception:
            run.release()
            raise
        if lost:
            run.release()
            raise runs.RunError(
                f"{run.path}: the unfinished run to continue has no MLflow run {lost[0]} in "
                f"{tracker.uri}; rerun with --fresh to start a new run (the folder is kept)")
        for run_id in ids:
            tracker.reopen(run_id)
        log.info("continuing the unfinished parent run %s in %s", run.parent_run_id, run.path)
        return tracker, run
    parent = tracker.start_parent(f"{cfg.name}-{cfg.digest()}", config,
                                  tags={"config_digest": cfg.digest(), "run_key": key,
                                        "flow": flow_name})
    children = {f"{s}-seed{seed}": tracker.start_child(parent, s, seed) for s, seed in lanes}
    return tracker, runs.create(root, key, tracker.uri, parent, children)


def close_run(tracker: Tracker, run: runs.RunFolder, ok: bool) -> None:
    """End the parent run (FINISHED, or FAILED with every child still running); mark the folder
    finished when ok — an unfinished folder is what the next identical command continues."""
    if not ok:
        for run_id in run.children.values():
            if tracker.client.get_run(run_id).info.status == "RUNNING":
                tracker.end(run_id, ok=False)
    tracker.end(run.parent_run_id, ok)
    if ok:
        run.finish()
    else:
        run.release()


def backfill(tracker: Tracker, run_id: str, rows: pd.DataFrame, logged: set[int],
             skip: Sequence[str] = ("round", "strategy", "seed")) -> None:
    """Log the rounds of ``rows`` (one per round) whose step is not in ``logged``: a crash
    between a round's files and its MLflow write must not leave a hole in the curves."""
    for row in rows.to_dict(orient="records"):
        if int(row["round"]) not in logged:
            tracker.log_metrics(run_id, {k: v for k, v in row.items() if k not in skip
                                         and isinstance(v, int | float)}, step=int(row["round"]))


def finish_stream(tracker: Tracker, run_id: str, out: Path, logged: set[int]) -> pd.DataFrame:
    """After the stream loop: log any round whose MLflow write was lost (`backfill`) and the
    run's files (rounds.csv, trajectories.csv, demos.npz) on the parent run.

    Returns:
        rounds.csv as a frame.
    """
    rounds = pd.read_csv(out / "rounds.csv")
    backfill(tracker, run_id, rounds, logged, skip=("round", "requested"))
    for name in ("rounds.csv", "trajectories.csv", "demos.npz"):
        if (out / name).exists():
            tracker.log_file(run_id, out / name)
    return rounds


def stream_parent_run(cfg: ExperimentConfig, config: dict, flow_name: str, stream_task,
                      uri: str | None, outputs: str | None,
                      check: Callable[[ExperimentConfig], None], fresh: bool = False) -> dict:
    """Check the config, open (or continue) the parent run, run ``stream_task(config, seed,
    folder, uri, run_id)`` and close the run (FAILED if it raised).

    Returns:
        parent_run_id, experiment_id, out (the output folder), resumed, and the records of
        rounds.csv and trajectories.csv.
    """
    check(cfg)
    tracker, run = open_run(cfg, config, flow_name, uri, outputs, fresh=fresh)
    log.info("parent run %s: up to %d retrainings → %s", run.parent_run_id, cfg.stream.rounds,
             run.path)
    ok = False
    try:
        folder = Path(stream_task.submit(config, cfg.seed, str(run.path), tracker.uri,
                                         run.parent_run_id).result())
        tables = {name: pd.read_csv(folder / f"{name}.csv").to_dict(orient="records")
                  for name in ("rounds", "trajectories")}
        ok = True
    finally:
        close_run(tracker, run, ok)
    return {"parent_run_id": run.parent_run_id, "experiment_id": tracker.experiment_id,
            "out": str(run.path), "resumed": run.resumed, **tables}


# ----------------------------------------------------------------------------- task runners


def dask_layout(cfg: ExperimentConfig, cores: int | None = None) -> tuple[int, int]:
    """(worker processes, torch threads per worker) of a LocalCluster: ``runner.workers`` and
    ``torch_threads`` when given, else filled in so that workers × threads = the CPU cores."""
    cores = cores or len(os.sched_getaffinity(0))
    threads = cfg.torch_threads
    workers = cfg.runner.workers or max(1, cores // (threads or 1))
    threads = threads or max(1, cores // workers)
    if workers * threads > cores:
        log.warning("runner: %d workers × %d torch threads oversubscribe %d cores (slower, not "
                    "wrong); lower runner.workers or torch_threads", workers, threads, cores)
    return workers, threads


@contextlib.contextmanager
def lane_runner(cfg: ExperimentConfig, config: dict) -> Iterator[tuple[TaskRunner, dict]]:
    """A started task runner for the lanes and the config dict their tasks get.

    ``sequential``: one lane at a time in this process. ``dask``: prefect-dask on a LocalCluster
    (one lane per worker process at a time — training seeds torch's global RNG; the workers' torch
    threads go into the tasks' config) or on the cluster at ``runner.address``. A LocalCluster's
    workers report to this flow's Prefect API (also the temporary one).
    """
    if cfg.runner.kind == "sequential":
        with ThreadPoolTaskRunner(max_workers=1) as runner:
            yield runner, config
        return
    from prefect import get_client
    from prefect_dask import DaskTaskRunner

    if cfg.runner.address:
        with DaskTaskRunner(address=cfg.runner.address) as runner:
            yield runner, config
        return
    workers, threads = dask_layout(cfg)
    with get_client(sync_client=True) as client:
        api = str(client.api_url)
    saved = os.environ.get("PREFECT_API_URL")
    os.environ["PREFECT_API_URL"] = api  # inherited by the worker processes
    try:
        kwargs = {"n_workers": workers, "threads_per_worker": 1, "processes": True,
                  "dashboard_address": ":0", "silence_logs": logging.WARNING}
        log.info("dask LocalCluster: %d workers × %d torch threads", workers, threads)
        with DaskTaskRunner(cluster_kwargs=kwargs) as runner:
            yield runner, {**config, "torch_threads": threads,
                           "train": {**config["train"], "progress_bar": False}}
    finally:
        if saved is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = saved
