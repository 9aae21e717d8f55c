"""The pool-based active-learning flow (paper Section toy_experiment): strategies × seeds.

    data (generated once, kept as data.npz, logged as the runs' datasets)
         → per seed: round 0 (train → calibrate α → τ → test error), shared by its strategies
         → per lane (strategy × seed): acquire → retrain → … for rounds 1..R (`geoal.pool`)
         → comparison: tables, figures and metrics on the MLflow parent run.

Lanes are independent tasks; the task runner (`flows.common.lane_runner`, ``runner`` in the
config) decides how many run at once. Files: ``outputs/<name>/<parent run id>/`` holds run.json
(`geoal.runs`), ``seed-<s>/round-0/``, a folder per lane (`geoal.pool`) and the comparison's
tables and figures. A rerun after a crash continues them.
"""

# No `from __future__ import annotations` here: Prefect builds the flow's parameter model from
# these annotations, and a deployment loads this file by path, where string annotations do not
# resolve (measured: "ExperimentConfig is not fully defined", every scheduled run failed).

import logging
from pathlib import Path

import pandas as pd
from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

from flows import common
from flows.common import RunResult
from geoal import report
from geoal.acquisition import get_strategy
from geoal.config import ExperimentConfig
from geoal.data import Dataset
from geoal.experiments import experiment
from geoal.model import load_model
from geoal.pool import Lane, fit_round, lanes, run_lane, training_set
from geoal.runs import OtherVersion
from geoal.store import ACQUIRED, ROUNDS, RunStore, contained, round_name, write_csv, write_text
from geoal.tracking import Tracker

log = logging.getLogger("geoal.flows.pool")

FINAL_MODEL = "final_model"
"""The name of a lane's final model in MLflow (``models:/…`` via the lane run's logged models)."""


def run_data(folder: str | Path) -> Dataset:
    """The data set the run's data task wrote."""
    return Dataset.from_arrays(RunStore(folder).arrays(common.DATA))


@task(cache_policy=NO_CACHE, task_run_name="round0-seed{seed}")
def round_zero(config: ExperimentConfig, seed: int, folder: str, data: str, uri: str,
               run_id: str) -> str:
    """Train, calibrate and evaluate a seed's round-0 model for its lanes (kept from an earlier,
    interrupted flow run if it finished there); the model is logged on the parent run."""
    cfg = common.setup(config)
    store, dataset = RunStore(folder), run_data(data)
    fit, earlier = store.fit_or_load(0, training_set(dataset, []),
                                     lambda: fit_round(cfg, dataset, [], seed))
    if earlier:
        log.info("seed %d round 0: done in an earlier flow run", seed)
    else:
        log.info("seed %d round 0: test error %.4g, α %.3g, τ %.3g (%.0f s)", seed,
                 fit.metrics["test_recon_error"], fit.alpha, fit.tau,
                 fit.metrics["train_seconds"])
    Tracker(cfg.name, uri).log_model(run_id, fit.model, f"round0-seed{seed}", dataset.test[:5])
    return folder


@task(cache_policy=NO_CACHE, task_run_name="{lane.name}")
def lane_task(config: ExperimentConfig, lane: Lane, round0: str, folder: str, data: str,
              uri: str, run_id: str) -> str:
    """Rounds 0..R of one lane, each round logged to the lane's child run as it finishes;
    rounds an interrupted flow run finished are kept (and logged if their write was lost). The
    final model is logged on the lane's run (``final_model``)."""
    cfg = common.setup(config)
    dataset = run_data(data)
    tracker = Tracker(cfg.name, uri)
    logged = tracker.steps(run_id, "n_train")
    strategy = get_strategy(cfg.acquisition.spec(lane.strategy))

    def on_round(r: int, metrics: dict) -> None:
        tracker.log_metrics(run_id, metrics, step=r)
        logged.add(r)

    try:
        zero = RunStore(round0).load_fit(0, training_set(dataset, []))
        rounds = run_lane(cfg, dataset, strategy, lane, zero, RunStore(folder), on_round)
        common.backfill(tracker, run_id, rounds, logged)
        tracker.log_curves(run_id, rounds, report.ERROR)  # for `geoal compare`, one query
        for name in ("acquired.csv", "rounds.csv"):
            tracker.log_file(run_id, Path(folder) / name)
        last = int(rounds["round"].max())  # R, or the round a stopping rule ended the lane at
        final, _ = load_model(Path(folder if last else round0) / round_name(last) / "model.pt")
        tracker.log_model(run_id, final, FINAL_MODEL, dataset.test[:5], step=last)
    except BaseException as exc:
        tracker.end(run_id, common.end_status(exc))
        raise
    tracker.end(run_id)
    return folder


@task(cache_policy=NO_CACHE, task_run_name="comparison")
def comparison(config: ExperimentConfig, folder: str, uri: str, parent: str,
               lane_folders: list[str], data: str) -> list[dict]:
    """Tables, figures and metrics of the comparison on the parent run; the comparison's
    records. A task, not flow code: torch work in the flow's main thread would slow every later
    task thread's training 3–4× (two OpenMP teams on the same cores; measured)."""
    cfg, out, tracker = common.setup(config), Path(folder), Tracker(config.name, uri)
    stores = [RunStore(f) for f in lane_folders]
    rounds = pd.concat([s.table(ROUNDS) for s in stores], ignore_index=True)
    acquired = pd.concat([s.table(ACQUIRED) for s in stores], ignore_index=True)
    table = report.comparison(rounds)
    tables = {"rounds.csv": rounds, "lanes.csv": report.lane_summary(rounds),
              "comparison.csv": table, "pairwise.csv": report.pairwise(rounds),
              "acquired.csv": acquired, "pick_regions.csv": report.pick_regions(acquired)}
    tracker.log_file(parent, write_text(out / "report.md", report.render_report(rounds, acquired)))
    for name, frame in tables.items():
        if not frame.empty:
            tracker.log_file(parent, write_csv(out / name, frame))
    tracker.log_metrics(parent, report.comparison_metrics(table))
    exp = experiment(cfg)
    dataset = run_data(data)
    zero = RunStore(out / f"seed-{cfg.acquisition.seeds[0]}").load_fit(0, training_set(dataset, []))
    common.publish(tracker, parent, exp.figures(dataset, rounds, acquired, zero), out)
    return table.to_dict(orient="records")


@flow(name="pool-active-learning", flow_run_name=common.flow_run_name,
      task_runner=ThreadPoolTaskRunner(max_workers=1))
def pool_active_learning(config: ExperimentConfig, uri: str | None = None,
                         outputs: str | None = None, fresh: bool = False,
                         other_version: OtherVersion = "refuse",
                         register_as: str | None = None, seeds_per_run: int | None = None,
                         skip_repeats: bool = False) -> RunResult:
    """Compare acquisition strategies on a pool experiment's pool (the ``acquisition`` section).

    Rerunning after a crash continues the unfinished run of the same config
    (`flows.common.open_run`): finished rounds are read back, not recomputed.

    Args:
        config: the experiment config (a pool experiment: toy, npz, or a plugin's).
        uri: MLflow tracking URI; None uses the project's store (or ``MLFLOW_TRACKING_URI``).
        outputs: root of the output folders; None uses the project's ``outputs/``.
        fresh: start a new run even if an unfinished run of this config exists.
        other_version: an unfinished run made by other code is refused (one line), continued
            ("continue": ``--resume-other-version``) or left for a new run ("new": schedules).
        register_as: register the final model of the lane with the lowest final test error
            in the MLflow model registry under this name, alias ``best`` (``--register``).
        seeds_per_run: run the next N seeds no finished run of this config has run
            (`flows.common.next_seeds`; ``geoal serve --seeds-per-run``) instead of the config's.
        skip_repeats: return the finished run this one would repeat bit for bit, doing nothing
            (`flows.common.repeat_of`; scheduled runs).
    """
    cfg = common.setup(config)
    experiment(cfg).check()  # bad data, strategies or budget fail here, before any run exists
    if seeds_per_run:
        cfg = common.next_seeds(cfg, uri, seeds_per_run)
    if skip_repeats and not fresh and (done := common.repeat_of(cfg, uri, outputs)) is not None:
        return done
    acq, keys = cfg.acquisition, lanes(cfg)
    tracker, run = common.open_run(cfg, "pool", uri, outputs, fresh, other_version, children={
        lane.name: {"strategy": lane.strategy, "seed": lane.seed} for lane in keys})
    out = run.path
    log.info("parent run %s: %d strategies × %d seeds × %d rounds → %s", run.parent_run_id,
             len(acq.strategies), len(acq.seeds), acq.rounds, out)
    with common.running(tracker, run):
        _run_lanes(cfg, tracker.uri, run, keys)
        records = comparison.submit(cfg, str(out), tracker.uri, run.parent_run_id,
                                    [str(out / lane.name) for lane in keys], str(out)).result()
        table = pd.DataFrame(records)
        headline = report.headline(table)
        shown = table[[c for c in report.SUMMARY if c in table]]
        common.summarize(tracker, run, cfg, headline, shown)
        registered = ""
        if register_as:
            best = best_lane(RunStore(out).table(ROUNDS))  # every lane's, the comparison's
            model = tracker.logged_model(run.children[best], FINAL_MODEL)
            registered = common.register(tracker, model, register_as)
    log.info("%s: %s", cfg.name, headline)
    return RunResult(run.parent_run_id, tracker.experiment_id, str(out), run.resumed,
                     {"comparison": records}, "comparison", report.SUMMARY, headline, registered)


def _run_lanes(cfg: ExperimentConfig, uri: str, run, keys: list[Lane]) -> None:
    """The data task, each seed's round 0 and every lane, on the config's task runner (lanes
    in parallel on Dask), logging the lanes as they finish."""
    out = run.path
    with common.lane_runner(cfg) as (runner, task_cfg):
        data = runner.submit(common.data_task, {
            "config": task_cfg, "folder": str(out), "uri": uri,
            "run_ids": [run.parent_run_id, *run.children.values()]})
        zero = {seed: runner.submit(round_zero, {
            "config": task_cfg, "seed": seed, "folder": str(contained(out, f"seed-{seed}")),
            "data": data, "uri": uri, "run_id": run.parent_run_id})
            for seed in cfg.acquisition.seeds}
        futures = [runner.submit(lane_task, {
            "config": task_cfg, "lane": lane, "round0": zero[lane.seed],
            "folder": str(contained(out, lane.name)), "data": data,
            "uri": uri, "run_id": run.children[lane.name]}) for lane in keys]
        lane_of = {id(f): lane for f, lane in zip(futures, keys, strict=True)}
        for done, f in enumerate(as_completed(futures), 1):  # progress over the lanes
            f.result()
            log.info("lane %s done: %d/%d lanes", lane_of[id(f)].name, done, len(futures))


def best_lane(rounds: pd.DataFrame) -> str:
    """The lane (``<strategy>-seed<s>``) with the lowest final test error (a lane a stopping
    rule ended: its last round's); ties: first listed."""
    last = (rounds.sort_values("round", kind="stable")
            .groupby(["strategy", "seed"], sort=False).tail(1).reset_index(drop=True))
    row = last.loc[last[report.ERROR].idxmin()]
    return Lane(row["strategy"], int(row["seed"])).name
