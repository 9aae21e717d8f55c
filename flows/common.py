"""Wiring shared by the flows: a task's entry (threads, logging), the run folder and MLflow runs
around a flow (new, or continued after a crash), figures to disk and MLflow, the lanes' task
runner, and the flows' typed results."""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pandas as pd
import torch
from prefect import task
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import TaskRunner, ThreadPoolTaskRunner

from geoal import machine, report, runs, settings, stop, tracking
from geoal.config import ExperimentConfig
from geoal.errors import GeoalError, RunError, ServerError
from geoal.experiments import experiment
from geoal.store import DATA, RunStore, contained, save_figures
from geoal.tracking import Tracker, check_store, experiment_url, run_url

log = logging.getLogger("geoal.flows")


class _Reported(logging.Filter):
    """Drops Prefect's tracebacks of a flow or task ended by a `GeoalError` (the user's to fix),
    a stop request (`geoal.stop.Interrupted`) or a Prefect API that stopped answering (httpx),
    and its state line of a stop: the command line reports each in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return not (isinstance(exc, GeoalError | stop.Interrupted | httpx.TransportError)
                    or stop.MESSAGE in record.getMessage())


for _name in ("prefect.task_runs", "prefect.flow_runs"):
    logging.getLogger(_name).addFilter(_Reported())

#: Set in a LocalCluster worker's environment (`lane_runner`): marks the process as one whose
#: scheduler lives in the geoal command that started it.
LOCAL_WORKER_ENV = "GEOAL_LOCAL_CLUSTER_WORKER"


class _ClusterClosing(logging.Filter):
    """Drops a LocalCluster worker's lines of its cluster closing under it: a heartbeat in
    flight when the scheduler stops (distributed logs it with a traceback) and its running
    task cancelled. That scheduler is the geoal command's own, so it stops only when the
    command closes the cluster, and the command reports why in one line. A worker of a
    ``runner.address`` cluster keeps all its lines."""

    MESSAGES = ("Failed to communicate with scheduler during heartbeat",
                "ended with CancelledError")

    def filter(self, record: logging.LogRecord) -> bool:
        return not (os.environ.get(LOCAL_WORKER_ENV)
                    and any(m in record.getMessage() for m in self.MESSAGES))


for _name in ("distributed.worker", "distributed.worker.state_machine"):
    logging.getLogger(_name).addFilter(_ClusterClosing())


def setup(cfg: ExperimentConfig) -> ExperimentConfig:
    """A task's entry point (also in a Dask worker process): torch's thread count set once and
    geoal's progress lines on. Returns ``cfg``."""
    settings.configure_logging()
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    return cfg


def flow_run_name() -> str:
    """A flow run's name in Prefect: the config's name and digest (``toy-quick-b4a6f0f22d94``)."""
    from prefect.runtime import flow_run

    cfg = flow_run.parameters["config"]
    cfg = cfg if isinstance(cfg, ExperimentConfig) else ExperimentConfig.model_validate(cfg)
    return f"{cfg.name}-{cfg.digest()}"


@dataclass(frozen=True)
class RunResult:
    """What a flow returns: where its run lives, and its summary table."""

    parent_run_id: str
    """The MLflow parent run."""
    experiment_id: str
    """The MLflow experiment (named after the config)."""
    out: str
    """The run's folder under outputs/."""
    resumed: bool
    """True when the flow continued an unfinished run."""
    tables: Mapping[str, list[dict]] = field(default_factory=dict)
    """The run's tables as records: ``comparison`` (pool); ``rounds``, ``trajectories`` (stream)."""
    summary: str = ""
    """Which table the command line prints."""
    columns: tuple[str, ...] = ()
    """Its columns, in order (those present)."""
    headline: str = ""
    """The run's result in one line (also the parent run's description and Prefect artifact)."""
    registered: str = ""
    """``NAME vN @alias`` when the run registered a model (``--register NAME``)."""
    skipped: bool = False
    """True when a scheduled run found its results already there and did nothing (`repeat_of`)."""

    def table(self, name: str | None = None) -> pd.DataFrame:
        """A table as a frame (default: the summary table, its columns)."""
        frame = pd.DataFrame(self.tables[name or self.summary])
        return frame if name else frame[[c for c in self.columns if c in frame]]


# ----------------------------------------------------------------------------- runs


def open_run(cfg: ExperimentConfig, flow_name: str, uri: str | None, outputs: str | None,
             fresh: bool = False, other_version: runs.OtherVersion = "refuse",
             children: Mapping[str, Mapping[str, object]] | None = None,
             ) -> tuple[Tracker, runs.RunFolder]:
    """The flow run's folder and MLflow runs: the newest unfinished run of the same config
    (`geoal.runs.run_key`) and store, continued, or else a new parent run with one child run
    per entry of ``children`` (name → tags), all created before any task starts.

    Args:
        fresh: start a new run even if an unfinished one exists.
        other_version: what to do with an unfinished run other code made (`runs.OtherVersion`).

    Raises:
        RunError: the unfinished run's MLflow runs are gone from the store, or other code made
            it and ``other_version`` is "refuse".
        CheckpointError: a model file of the unfinished run does not load (nothing is changed).
    """
    check_store(uri or settings.mlflow_tracking_uri())
    stop.clear()  # a new flow run (a long-lived process may have stopped an earlier one)
    tracker = Tracker(cfg.name, uri)
    root = contained(outputs or settings.OUTPUTS_DIR, cfg.name)
    key = runs.run_key(cfg)
    runtime = machine.resolved(cfg)
    ran = machine.runtime_tags(cfg, runtime)  # what ran: on the parent and every child, new or resumed
    with runs.claiming(root, key):
        run = None if fresh else runs.claim(root, key, tracker.uri, other_version, runtime)
        if run is None:
            config = cfg.model_dump(mode="json")
            parent = tracker.start_parent(f"{cfg.name}-{cfg.digest()}", config,
                                          tags={tracking.CONFIG_DIGEST: cfg.digest(),
                                                tracking.RUN_KEY: key,
                                                tracking.COMPARE_DIGEST: cfg.compare_digest(),
                                                tracking.SEEDS: " ".join(map(str, cfg.acquisition.seeds)),
                                                "flow": flow_name, "experiment": cfg.data.kind,
                                                **ran})
            ids = {name: tracker.start_child(parent, name, {**tags, **ran})
                   for name, tags in (children or {}).items()}
            _tag_flow_run(tracker, parent)
            return tracker, runs.create(root, key, tracker.uri, parent, ids, runtime)
    ids = [run.parent_run_id, *run.children.values()]
    lost = [i for i in ids if not tracker.exists(i)]
    try:
        runs.check_checkpoints(run.path)
    except Exception:
        run.release()
        raise
    if lost:
        run.release()
        raise RunError(
            f"{run.path}: the unfinished run to continue has no MLflow run {lost[0]} in "
            f"{tracker.uri}; rerun with --fresh to start a new run (the folder is kept)")
    for run_id in ids:
        tracker.reopen(run_id)
        tracker.set_tags(run_id, ran)
    log.info("continuing the unfinished parent run %s in %s", run.parent_run_id, run.path)
    _tag_flow_run(tracker, run.parent_run_id)
    return tracker, run


def _tag_flow_run(tracker: Tracker, parent_id: str) -> None:
    """The Prefect flow run (and its API) working on the parent run, as tags: `geoal
    demonstrate RUN_ID` finds the flow waiting for a person there."""
    from prefect.runtime import flow_run

    if not flow_run.id:
        return
    earlier = tracker.tags(parent_id).get(tracking.FLOW_RUN)
    if earlier and earlier != flow_run.id:  # a flow run killed while it waited for a person
        from flows.human import retire

        retire(earlier, flow_run.id)
    tracker.set_tags(parent_id, {tracking.FLOW_RUN: flow_run.id,
                                 tracking.PREFECT_API: os.environ.get("PREFECT_API_URL", "")})


def repeat_of(cfg: ExperimentConfig, uri: str | None, outputs: str | None) -> RunResult | None:
    """The finished run a new run of ``cfg`` would repeat bit for bit (same config, data and
    code: `geoal.runs.repeated`), as the result to return instead of running; None if there is
    none. A scheduled run (`geoal serve`) asks, and skips with one log line."""
    tracker_uri = uri or settings.mlflow_tracking_uri()
    root = contained(outputs or settings.OUTPUTS_DIR, cfg.name)
    found = runs.repeated(root, runs.run_key(cfg), tracker_uri, machine.resolved(cfg))
    if found is None:
        return None
    folder, record = found
    log.info("skipped: run %s (%s) already holds this config's results (same config, data and "
             "code); a schedule adds evidence with --seeds-per-run N", record["parent_run_id"], folder)
    return RunResult(record["parent_run_id"], "", str(folder), False, skipped=True)


def next_seeds(cfg: ExperimentConfig, uri: str | None, n: int) -> ExperimentConfig:
    """``cfg`` with the next ``n`` seeds no finished run of its config (`compare_digest`) has
    run, counting up from its first seed: each scheduled run adds new lanes for `geoal compare`
    (``geoal serve --seeds-per-run N``)."""
    used = Tracker(cfg.name, uri).seeds_used(cfg.compare_digest())
    seeds, s = [], cfg.acquisition.seeds[0]
    while len(seeds) < n:
        if s not in used:
            seeds.append(s)
        s += 1
    log.info("seeds %s (seeds run before under this config: %d)", seeds, len(used))
    return cfg.model_copy(update={"acquisition": cfg.acquisition.model_copy(update={"seeds": tuple(seeds)})})


def end_status(exc: BaseException | None) -> str:
    """The MLflow status of a run that ended with ``exc``: FINISHED (None), KILLED (the command
    was interrupted: `geoal.stop.interrupted`) or FAILED."""
    if exc is None:
        return "FINISHED"
    return "KILLED" if stop.interrupted(exc) else "FAILED"


def close_run(tracker: Tracker, run: runs.RunFolder, exc: BaseException | None) -> None:
    """End the parent run — FINISHED, or with every child still running KILLED or FAILED
    (`end_status`) — and mark the folder finished when nothing went wrong; an unfinished folder
    is what the next identical command continues. The lock is released either way."""
    status = end_status(exc)
    try:
        if exc is not None:
            for run_id in run.children.values():
                if tracker.status(run_id) == "RUNNING":
                    tracker.end(run_id, status)
        tracker.end(run.parent_run_id, status)
    finally:
        if exc is None:
            run.finish()
        else:
            run.release()


@contextlib.contextmanager
def running(tracker: Tracker, run: runs.RunFolder) -> Iterator[None]:
    """The flow's work on an open run: on leaving, `close_run` with how it ended; an
    interruption first asks the task threads to stop (`geoal.stop`)."""
    try:
        with stop.on_interrupt():
            yield
    except BaseException as exc:
        close_run(tracker, run, exc)
        raise
    close_run(tracker, run, None)


def backfill(tracker: Tracker, run_id: str, rows: pd.DataFrame, logged: set[int],
             skip: Sequence[str] = ("round", "strategy", "seed", "requested")) -> None:
    """Log the rounds of ``rows`` (one per round) whose step is not in ``logged``: a crash
    between a round's files and its MLflow write must not leave a hole in the curves."""
    for row in rows.to_dict(orient="records"):
        if int(row["round"]) not in logged:
            tracker.log_metrics(run_id, {k: v for k, v in row.items() if k not in skip
                                         and isinstance(v, int | float)}, step=int(row["round"]))


def publish(tracker: Tracker, run_id: str, figures: Mapping[str, object], folder: Path,
            artifact_path: str | None = None) -> None:
    """The one way figures leave a flow: saved as PNGs in ``folder`` (the run's files), then
    logged to the MLflow run under ``artifact_path``."""
    for path in save_figures(folder, figures):
        tracker.log_file(run_id, path, artifact_path)


def summarize(tracker: Tracker, run: runs.RunFolder, cfg: ExperimentConfig, headline: str,
              table: pd.DataFrame) -> None:
    """The run's result where its users look: the MLflow parent run's description (markdown:
    headline and table) and, in Prefect, a markdown artifact of the same and a link artifact
    to the MLflow parent run. Called in the flow (Prefect artifacts belong to a flow run)."""
    from prefect.artifacts import create_link_artifact, create_markdown_artifact

    url = run_url(tracker.uri, tracker.experiment_id, run.parent_run_id)
    text = (f"**{cfg.name}**: {headline}\n\n{report.markdown(table)}\n\n"
            f"config digest `{cfg.digest()}` · files `{run.path}`")
    tracker.set_description(run.parent_run_id, text)
    key = artifact_key(cfg.name)
    create_markdown_artifact(markdown=f"{text}\n\n[MLflow parent run]({url})", key=key,
                             description=headline)
    create_link_artifact(link=url, link_text=f"MLflow parent run {run.parent_run_id}",
                         key=f"{key}-mlflow", description=f"{cfg.name} in the MLflow UI")
    log.info("open the comparison: %s", experiment_url(tracker.uri, tracker.experiment_id))


def artifact_key(name: str) -> str:
    """A Prefect artifact key from a config name (lowercase letters, digits and dashes)."""
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-") or "geoal"


def register(tracker: Tracker, model_uri: str, name: str, alias: str = "best") -> str:
    """Register a logged model under ``name`` with ``alias``; ``NAME vN @alias``."""
    version = tracker.register(model_uri, name, alias)
    log.info("registered %s as %s version %s, alias @%s", model_uri, name, version, alias)
    return f"{name} v{version} @{alias}"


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
def lane_runner(cfg: ExperimentConfig) -> Iterator[tuple[TaskRunner, ExperimentConfig]]:
    """A started task runner for the lanes and the config their tasks get.

    ``sequential``: one lane at a time in this process. ``dask``: prefect-dask on a LocalCluster
    (one lane per worker process at a time — training seeds torch's global RNG; the workers'
    torch threads go into the tasks' config, their progress bars off) or on the cluster at
    ``runner.address``. A LocalCluster's workers report to this flow's Prefect API (also the
    temporary one).
    """
    if cfg.runner.kind == "sequential":
        with ThreadPoolTaskRunner(max_workers=1) as runner, stop.on_interrupt():
            yield runner, cfg  # an interruption stops the running lane before the runner waits
        return
    from prefect import get_client
    from prefect_dask import DaskTaskRunner

    if cfg.runner.address:
        from distributed.client import FutureCancelledError

        # a lost scheduler is said once, below: the client's reconnection tracebacks stay off
        client_log = logging.getLogger("distributed.client")
        level = client_log.level
        client_log.setLevel(logging.CRITICAL)
        try:
            with DaskTaskRunner(address=cfg.runner.address) as runner:
                yield runner, cfg
        except FutureCancelledError as err:  # the client cancels every future it waits for
            if err.reason != "scheduler-connection-lost":
                raise
            raise ServerError(
                f"the Dask scheduler at {cfg.runner.address} stopped answering during the run; "
                "its files are kept and its MLflow runs marked FAILED: start the scheduler and "
                "its workers again (dask scheduler, dask worker) and rerun the same command to "
                "continue it (finished rounds are kept)") from None
        finally:
            client_log.setLevel(level)
        return
    workers, threads = dask_layout(cfg)
    with get_client(sync_client=True) as client:
        api = str(client.api_url)
    # the workers' environment is this process's, with this flow's Prefect API (also the
    # temporary one): a forked worker would otherwise have the fork server's, as it was when
    # the server started
    kwargs = {"n_workers": workers, "threads_per_worker": 1, "processes": True,
              "dashboard_address": ":0", "silence_logs": logging.WARNING,
              "env": {**os.environ, "PREFECT_API_URL": api, LOCAL_WORKER_ENV: "1"}}
    log.info("dask LocalCluster: %d workers × %d torch threads", workers, threads)
    task_cfg = cfg.model_copy(update={
        "torch_threads": threads, "train": cfg.train.model_copy(update={"progress_bar": False})})
    with _forked_workers(), DaskTaskRunner(cluster_kwargs=kwargs) as runner:
        yield runner, task_cfg


#: What a LocalCluster's fork server imports once for all its workers: the tasks' modules.
WORKER_PRELOAD = ("distributed", "flows.common", "geoal.model.training")


@contextlib.contextmanager
def _forked_workers() -> Iterator[None]:
    """A LocalCluster's worker processes forked from one fork server that has imported
    `WORKER_PRELOAD`, instead of spawned (Dask's default).

    A spawned worker imports torch, Lightning, MLflow and Prefect itself (two at once on two
    cores: ≈ 10 s before the first task runs) and finalises its interpreter on exit (the
    nanny's "still alive after 4.0 seconds, killing"); a forked one has them imported and
    leaves with ``os._exit`` (docs/speed.md). The fork server has started no torch threads, so
    forking it is safe. Held while the cluster runs: a worker the nanny restarts is forked too.
    """
    import dask
    from distributed.utils import get_mp_context

    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        get_mp_context()  # Dask's own preload list, set once per process, then extended here
        multiprocessing.get_context("forkserver").set_forkserver_preload(list(WORKER_PRELOAD))
        yield


@task(cache_policy=NO_CACHE, task_run_name="data")
def data_task(config: ExperimentConfig, folder: str, uri: str, run_ids: list[str]) -> str:
    """The experiment's data, made once and kept in the run's folder (an interrupted flow run's
    copy is kept), logged as the datasets of every run in ``run_ids``; returns the folder."""
    cfg, store = setup(config), RunStore(folder)
    exp = experiment(cfg)
    arrays = store.arrays(DATA)
    if arrays is None:
        arrays = exp.run_arrays()
        store.save_arrays(DATA, arrays)
    source = (Path(folder) / f"{DATA}.npz").absolute().as_uri()
    tracker = Tracker(cfg.name, uri)
    for run_id in run_ids:
        tracker.log_datasets(run_id, {k: arrays[k] for k in exp.DATASETS}, source, exp.DATASETS)
    log.info("data: %s → %s", ", ".join(f"{k} {tuple(arrays[k].shape)}" for k in exp.DATASETS),
             source)
    return folder
