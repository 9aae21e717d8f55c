"""Wiring shared by the flows: the config at a task's entry, and the parent run around a
stream experiment's task."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import torch

from geoal import settings
from geoal.config import ExperimentConfig, config_from_dict
from geoal.tracking import Tracker

log = logging.getLogger("geoal.flows")


def setup(config: dict) -> ExperimentConfig:
    """The validated config, with torch's thread count set once (the task's entry point)."""
    cfg = config_from_dict(config)
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    return cfg


def stream_parent_run(cfg: ExperimentConfig, config: dict, flow_name: str, stream_task,
                      uri: str | None, outputs: str | None,
                      check: Callable[[ExperimentConfig], None]) -> dict:
    """Check the config, open a parent run, run ``stream_task(config, seed, folder, uri,
    run_id)`` and close the run (FAILED if it raised).

    Returns:
        parent_run_id, experiment_id, out (the output folder), and the records of rounds.csv and
        trajectories.csv.
    """
    check(cfg)
    tracker = Tracker(cfg.name, uri)
    parent = tracker.start_parent(f"{cfg.name}-{cfg.digest()}", config,
                                  tags={"config_digest": cfg.digest(), "flow": flow_name})
    out = Path(outputs or settings.OUTPUTS_DIR) / cfg.name / parent
    log.info("parent run %s: up to %d retrainings → %s", parent, cfg.stream.rounds, out)
    ok = False
    try:
        folder = Path(stream_task.submit(config, cfg.seed, str(out), tracker.uri, parent).result())
        tables = {name: pd.read_csv(folder / f"{name}.csv").to_dict(orient="records")
                  for name in ("rounds", "trajectories")}
        ok = True
    finally:
        tracker.end(parent, ok)
    return {"parent_run_id": parent, "experiment_id": tracker.experiment_id, "out": str(out), **tables}
