"""The stream-based active-learning flow (paper Sections pendulum_experiment, robot_experiment),
for every stream experiment (pendulum, Panda, or a plugin's).

    initial data → round 0: train → α → τ → geodesics between the anchors, MF along them
    → a demonstration of every pair whose MF exceeds τ → retrain → … (`geoal.stream`)

One MLflow parent run per flow run; its metrics are logged at step = round (`geoal.stream`'s
rounds.csv columns: the fit's, the rules' thresholds, ratio_<pair> (the deciding rule's),
max_mf_over_tau_<pair> and ratio_<rule>_<pair> (every rule's), the oracle's figures per pair,
n_demonstrations, n_exceeding, the experiment's extras); each round's figures under
``round-<r>/``, the run's figures and files at the end. Files: ``outputs/<name>/<parent run id>/``.
"""

# No `from __future__ import annotations` here: Prefect builds the flow's parameter model from
# these annotations, and a deployment loads this file by path, where string annotations do not
# resolve (measured: "ExperimentConfig is not fully defined", every scheduled run failed).

import functools
import logging

from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ThreadPoolTaskRunner

from flows import common, human
from flows.common import RunResult
from geoal import report
from geoal.config import ExperimentConfig
from geoal.experiments import experiment
from geoal.oracle import HumanOracle, Oracle
from geoal.runs import OtherVersion
from geoal.store import DEMOS, ROUNDS, TRAJECTORIES, RunStore, round_name
from geoal.stream import StreamRound, run_stream
from geoal.tracking import Tracker

log = logging.getLogger("geoal.flows.stream")

COLUMNS = ("round", "pair", "rule", "ratio", "exceeds", "max_mf_over_tau")
"""The trajectories' columns the command line prints first (the other rules' ratios and the
oracle's figures follow)."""
_INTERNAL = ("max_mf", "length", "mf_spacing", "geodesic_seconds")
def model_name(r: int) -> str:
    """The MLflow model of round r's fit on the parent run."""
    return round_name(r)


def oracle_of(cfg: ExperimentConfig, world: Oracle) -> Oracle:
    """The run's demonstrator: the experiment's simulator, or a person (`flows.human`)."""
    if cfg.stream.oracle == "human":
        ask = functools.partial(human.ask, timeout_hours=cfg.stream.human_timeout_hours)
        return HumanOracle(world, ask, cfg.model.x_dim)
    return world


@task(cache_policy=NO_CACHE, task_run_name="stream-seed{config.seed}")
def stream_task(config: ExperimentConfig, folder: str, uri: str, run_id: str, data: str) -> str:
    """The stream loop, each round logged to the parent run as it finishes (metrics, figures,
    its model); then the run's figures, files and demonstrations."""
    cfg = common.setup(config)
    exp, store, tracker = experiment(cfg), RunStore(folder), Tracker(config.name, uri)
    x0 = RunStore(data).arrays(common.DATA)["initial"]
    logged = tracker.steps(run_id, "n_demonstrations")

    def on_round(record: StreamRound) -> None:
        tracker.log_metrics(run_id, record.metrics(), step=record.round)
        logged.add(record.round)
        common.publish(tracker, run_id, exp.round_figures(record),
                       store.round_dir(record.round), round_name(record.round))
        tracker.log_model(run_id, record.fit.model, model_name(record.round), x0[:5],
                          step=record.round)

    run_stream(cfg, x0, oracle_of(cfg, exp.oracle), store, cfg.seed, on_round, exp.round_metrics)
    rounds = store.table(ROUNDS)
    common.backfill(tracker, run_id, rounds, logged)
    for name in ("rounds.csv", "trajectories.csv", "demos.npz"):
        if (store.folder / name).exists():
            tracker.log_file(run_id, store.folder / name)
    if (demos := store.arrays(DEMOS)) is not None:
        tracker.log_datasets(run_id, {"demonstrations": demos["observations"]},
                             (store.folder / "demos.npz").absolute().as_uri(),
                             {"demonstrations": "training"})
    common.publish(tracker, run_id, exp.final_figures(store, int(rounds["round"].max())),
                   store.folder)
    return folder


@flow(name="stream-active-learning", flow_run_name=common.flow_run_name,
      task_runner=ThreadPoolTaskRunner(max_workers=1))
def stream_active_learning(config: ExperimentConfig, uri: str | None = None,
                           outputs: str | None = None, fresh: bool = False,
                           other_version: OtherVersion = "refuse",
                           register_as: str | None = None, skip_repeats: bool = False) -> RunResult:
    """Stream-based active learning on a stream experiment.

    Args:
        config: the experiment config (a stream experiment: pendulum, panda, or a plugin's).
        uri: MLflow tracking URI; None uses the project's store (or ``MLFLOW_TRACKING_URI``).
        outputs: root of the output folders; None uses the project's ``outputs/``.
        fresh: start a new run even if an unfinished run of this config exists (otherwise it
            is continued).
        other_version: an unfinished run made by other code is refused (one line), continued
            ("continue": ``--resume-other-version``) or left for a new run ("new": schedules).
        register_as: register the last round's model in the MLflow model registry under this
            name, alias ``best`` (``--register``).
        skip_repeats: return the finished run this one would repeat bit for bit, doing nothing
            (`flows.common.repeat_of`; scheduled runs).
    """
    cfg = common.setup(config)
    experiment(cfg).check()
    if skip_repeats and not fresh and (done := common.repeat_of(cfg, uri, outputs)) is not None:
        return done
    tracker, run = common.open_run(cfg, "stream", uri, outputs, fresh, other_version)
    log.info("parent run %s: up to %d retrainings → %s", run.parent_run_id, cfg.stream.rounds,
             run.path)
    with common.running(tracker, run):
        data = common.data_task.submit(cfg, str(run.path), tracker.uri, [run.parent_run_id])
        folder = RunStore(stream_task.submit(cfg, str(run.path), tracker.uri,
                                             run.parent_run_id, data).result())
        rounds, trajectories = folder.table(ROUNDS), folder.table(TRAJECTORIES)
        headline = report.stream_headline(rounds, cfg.stream.rounds)
        common.summarize(tracker, run, cfg, headline, report.stream_table(rounds, trajectories))
        registered = ""
        if register_as:
            last = int(rounds["round"].max())
            model = tracker.logged_model(run.parent_run_id, model_name(last))
            registered = common.register(tracker, model, register_as)
    tables = {ROUNDS: rounds.to_dict(orient="records"),
              TRAJECTORIES: trajectories.to_dict(orient="records")}
    extra = [c for c in (tables[TRAJECTORIES][0] if tables[TRAJECTORIES] else {})
             if c not in (*COLUMNS, *_INTERNAL)]
    log.info("%s: %s", cfg.name, headline)
    return RunResult(run.parent_run_id, tracker.experiment_id, str(run.path), run.resumed,
                     tables, TRAJECTORIES, (*COLUMNS, *extra), headline, registered)

