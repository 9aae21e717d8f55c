"""The pool-based active-learning flow (paper Section toy_experiment): strategies × seeds.

    data → per seed: round 0 (train → calibrate α → τ → test error), shared by its strategies
         → per (strategy, seed) lane: acquire → retrain → … for rounds 1..R (`geoal.pool.run_lane`)
         → comparison: tables, figures and metrics on the MLflow parent run.

Tasks take small, hashable inputs (the resolved config as a dict, a seed, a strategy name,
folder paths, run ids) and call into geoal. Lanes are independent tasks: the flow's task runner
decides how many run at once (`flows.common.lane_runner`, ``runner`` in the config): one at a
time by default — training seeds torch's global RNG, so lanes sharing a process must not overlap;
``runner.kind: dask`` runs them in parallel, one worker process each.

Files: ``outputs/<name>/<parent run id>/`` holds run.json (`geoal.runs`), ``seed-<s>/round-0/``
(model.pt, metrics.json) and ``<strategy>-seed<s>/`` (acquired.csv, rounds.csv, round-<r>/) for
each lane, and the comparison tables. A rerun after a crash continues them.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

from flows.common import backfill, close_run, lane_runner, open_run, setup
from geoal import plots, report
from geoal.acquisition import get_strategy
from geoal.config import ExperimentConfig
from geoal.data import load_dataset
from geoal.demo import latent_grid
from geoal.geometry import log_magnification_factor
from geoal.pool import check_run, fit_round, has_fit, load_fit, read_acquired, run_lane, save_fit
from geoal.tracking import Tracker

log = logging.getLogger("geoal.flows.pool")


@task(cache_policy=NO_CACHE, task_run_name="round0-seed{seed}")
def round_zero(config: dict, seed: int, folder: str) -> str:
    """Train, calibrate and evaluate a seed's round-0 model; persist it for its lanes (kept from
    an earlier, interrupted flow run if it finished there)."""
    cfg = setup(config)
    if has_fit(Path(folder)):
        log.info("seed %d round 0: done in an earlier flow run", seed)
        return folder
    t0 = time.perf_counter()
    fit = fit_round(cfg, load_dataset(cfg), [], seed)
    fit.metrics["round_seconds"] = time.perf_counter() - t0
    save_fit(fit, Path(folder))
    log.info("seed %d round 0: test error %.4g, α %.3g, τ %.3g (%.0f s)", seed,
             fit.metrics["test_recon_error"], fit.metrics["alpha"], fit.metrics["tau"],
             fit.metrics["train_seconds"])
    return folder


@task(cache_policy=NO_CACHE, task_run_name="{strategy}-seed{seed}")
def lane(config: dict, strategy: str, seed: int, round0: str, folder: str,
         uri: str, run_id: str) -> str:
    """Rounds 0..R of one (strategy, seed) lane, each round logged to the lane's child run;
    rounds an interrupted flow run finished are kept (and logged if their write was lost)."""
    cfg = setup(config)
    tracker = Tracker(cfg.name, uri)
    logged = tracker.steps(run_id, "n_train")

    def on_round(r: int, metrics: dict) -> None:
        tracker.log_metrics(run_id, metrics, step=r)
        logged.add(r)

    ok = False
    try:
        rounds = run_lane(cfg, load_dataset(cfg), get_strategy(strategy, cfg.acquisition), seed,
                          load_fit(Path(round0)), Path(folder), on_round=on_round)
        backfill(tracker, run_id, rounds, logged)
        for name in ("acquired.csv", "rounds.csv"):
            tracker.log_file(run_id, Path(folder) / name)
        ok = True
    finally:
        tracker.end(run_id, ok)
    return folder


@flow(name="pool-active-learning", task_runner=ThreadPoolTaskRunner(max_workers=1))
def pool_active_learning(config: dict, uri: str | None = None, outputs: str | None = None,
                         fresh: bool = False) -> dict:
    """Compare acquisition strategies on a pool (the config's ``acquisition`` section).

    Rerunning after a crash continues the unfinished run of the same config (`flows.common.open_run`):
    finished rounds are read back, not recomputed.

    Args:
        config: the resolved experiment config (``ExperimentConfig.model_dump(mode="json")``).
        uri: MLflow tracking URI; None uses the project's store (or ``MLFLOW_TRACKING_URI``).
        outputs: root of the output folders; None uses the project's ``outputs/``.
        fresh: start a new run even if an unfinished run of this config exists.

    Returns:
        parent_run_id, experiment_id, out (the output folder), resumed, and the comparison
        table's records.
    """
    cfg = setup(config)
    acq = cfg.acquisition
    dataset = load_dataset(cfg)  # bad data or config fail here, before any run exists
    check_run(cfg, dataset)
    keys = [(s, seed) for seed in acq.seeds for s in acq.strategies]
    tracker, run = open_run(cfg, config, "pool", uri, outputs, lanes=keys, fresh=fresh)
    out, parent = run.path, run.parent_run_id
    log.info("parent run %s: %d strategies × %d seeds × %d rounds → %s", parent,
             len(acq.strategies), len(acq.seeds), acq.rounds, out)
    ok = False
    try:
        with lane_runner(cfg, config) as (runner, task_config):
            zero = {seed: runner.submit(round_zero, {
                "config": task_config, "seed": seed, "folder": str(out / f"seed-{seed}" / "round-0")})
                for seed in acq.seeds}
            futures = {(s, seed): runner.submit(lane, {
                "config": task_config, "strategy": s, "seed": seed, "round0": zero[seed],
                "folder": str(out / f"{s}-seed{seed}"), "uri": tracker.uri,
                "run_id": run.children[f"{s}-seed{seed}"]}) for s, seed in keys}
            folders = {}
            lane_of = {id(f): key for key, f in futures.items()}
            for f in as_completed(list(futures.values())):  # progress over the lanes
                key = lane_of[id(f)]
                folders[key] = Path(f.result())
                log.info("lane %s-seed%d done: %d/%d lanes", *key, len(folders), len(futures))
        records = comparison.submit(config, str(out), tracker.uri, parent,
                                    {f"{k[0]}-seed{k[1]}": str(f) for k, f in folders.items()}).result()
        ok = True
    finally:
        close_run(tracker, run, ok)
    return {"parent_run_id": parent, "experiment_id": tracker.experiment_id, "out": str(out),
            "resumed": run.resumed, "comparison": records}


@task(cache_policy=NO_CACHE, task_run_name="comparison")
def comparison(config: dict, folder: str, uri: str, parent: str, lanes: dict[str, str]) -> list[dict]:
    """Tables, figures and metrics of the comparison, on the parent run; the comparison table's
    records. A task, not flow code: torch work in the flow's main thread would slow every later
    task thread's training 3–4× (two OpenMP teams on the same cores; measured)."""
    cfg = setup(config)
    folders = {(key.rsplit("-seed", 1)[0], int(key.rsplit("-seed", 1)[1])): Path(f)
               for key, f in lanes.items()}
    table = _compare(cfg, load_dataset(cfg), Tracker(cfg.name, uri), parent, Path(folder), folders)
    return table.to_dict(orient="records")


def _compare(cfg: ExperimentConfig, dataset, tracker: Tracker, parent: str, out: Path,
             folders: dict[tuple[str, int], Path]) -> pd.DataFrame:
    """Tables, figures and metrics of the comparison, on the parent run."""
    rounds = pd.concat([pd.read_csv(f / "rounds.csv") for f in folders.values()], ignore_index=True)
    acquired = pd.concat([read_acquired(f) for f in folders.values()], ignore_index=True)
    table = report.comparison(rounds)
    tables = {"rounds.csv": rounds, "lanes.csv": report.lane_summary(rounds),
              "comparison.csv": table, "pairwise.csv": report.pairwise(rounds),
              "acquired.csv": acquired, "pick_regions.csv": report.pick_regions(acquired)}
    (out / "report.md").write_text(report.render_report(rounds, acquired))
    tracker.log_file(parent, out / "report.md")
    for name, frame in tables.items():
        if frame.empty:
            continue
        frame.to_csv(out / name, index=False)
        tracker.log_frame(parent, frame, name)
    for _, row in table.iterrows():
        s = row["strategy"]
        metrics = {f"final_error_{s}": row["final_mean"], f"auc_{s}": row["auc_mean"]}
        if "auc_ratio_random" in row:
            metrics |= {f"auc_ratio_random_{s}": row["auc_ratio_random"],
                        f"final_ratio_random_{s}": row["final_ratio_random"]}
        tracker.log_metrics(parent, metrics)
    for name, fig in _figures(cfg, dataset, rounds, out, folders).items():
        fig.savefig(out / name, dpi=120)
        tracker.log_figure(parent, fig, name)
        plots.plt.close(fig)
    return table


def _figures(cfg, dataset, rounds: pd.DataFrame, out: Path, folders) -> dict:
    acq = cfg.acquisition
    steps = np.arange(acq.rounds + 1)
    panels = {}
    for col in report.error_columns(rounds):
        name = "overall" if col == report.ERROR else col.removeprefix(report.ERROR + "_")
        panels[name] = {
            s: np.stack([g.sort_values("round")[col].to_numpy() for _, g in lane.groupby("seed")])
            for s, lane in rounds.groupby("strategy", sort=False)
        }
    seed = acq.seeds[0]
    picks = {s: read_acquired(folders[(s, seed)]) for s in acq.strategies}
    xcols = [f"x_{d}" for d in range(dataset.dim)]
    figs = {"error_curves.png": plots.error_curves(
        steps, panels, title=f"{cfg.name}: test reconstruction error, mean ± std over seeds")}
    if dataset.dim >= 2:  # drawn in the first two coordinates
        figs["acquired_points.png"] = plots.acquired_points(
            dataset.train, {s: p[xcols].to_numpy() for s, p in picks.items()},
            {s: p["round"].to_numpy() for s, p in picks.items()}, pool=dataset.pool,
            title=f"{cfg.name}: points acquired in rounds 0..{acq.rounds - 1} (seed {seed})")
    if cfg.model.z_dim == 2:
        fit = load_fit(out / f"seed-{seed}" / "round-0")
        model = fit.model
        z = model.encoder_means(torch.as_tensor(dataset.train))
        xs, ys, grid = latent_grid(z)
        with torch.no_grad():
            lmf = log_magnification_factor(model.embedding, grid).view(len(ys), len(xs))
        first = {s: model.encoder_means(torch.as_tensor(p[p["round"] == 0][xcols].to_numpy(),
                                                        dtype=torch.float32)).numpy()
                 for s, p in picks.items()}
        figs["latent_mf.png"] = plots.latent_mf_map(
            xs.numpy(), ys.numpy(), lmf.numpy(), z.numpy(), marks=first,
            title=f"{cfg.name}: log MF of the round-0 model (seed {seed}), first picks")
    return figs
