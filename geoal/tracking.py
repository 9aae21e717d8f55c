"""MLflow: the one module of geoal that imports it.

Every call names its run explicitly (`MlflowClient` with a run id): MLflow's active run is
thread-local and does not reach Prefect's task threads (see DESIGN.md, stack facts).

Layout in the store: an experiment per config name; a parent run per flow run (the resolved
config as params and as ``config.yaml``; the comparison's figures, tables and metrics); a child
run per (strategy, seed), tagged ``strategy`` and ``seed``, with the round metrics at
step = round, so the UI's compare view overlays the error curves by strategy.

SQLite under several writers raises "database is locked" now and then: every write retries.
"""

from __future__ import annotations

import functools
import json
import logging
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TypeVar
from urllib.parse import urlparse

import pandas as pd
import yaml
from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from geoal import settings

log = logging.getLogger(__name__)
T = TypeVar("T")

_RETRIES = 8


def _retry(fn: Callable[..., T]) -> Callable[..., T]:
    """Retry an MLflow write on "database is locked" (sqlite with concurrent writers)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        for attempt in range(_RETRIES):
            try:
                return fn(*args, **kwargs)
            except MlflowException as err:
                if "locked" not in str(err).lower() or attempt == _RETRIES - 1:
                    raise
                time.sleep(0.05 * 2**attempt)
        raise AssertionError("unreachable")

    return wrapped


def artifact_root(uri: str) -> str | None:
    """Artifact root for new experiments: beside a sqlite store (``<db folder>/artifacts``);
    None (the server's choice) for other stores."""
    parsed = urlparse(uri)
    if parsed.scheme != "sqlite":
        return None
    db = Path(uri.removeprefix("sqlite:///"))
    if not db.is_absolute():
        db = Path.cwd() / db
    return (db.parent / "artifacts").as_uri()


class Tracker:
    """An MLflow store and one experiment, written through explicit run ids.

    Args:
        experiment: experiment name (the config's ``name``).
        uri: tracking URI; None uses `geoal.settings.mlflow_tracking_uri` (the project's store).
    """

    def __init__(self, experiment: str, uri: str | None = None):
        self.uri = uri or settings.mlflow_tracking_uri()
        if self.uri.startswith("sqlite:///"):
            Path(self.uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        self.client = MlflowClient(tracking_uri=self.uri)
        self.experiment_id = self._experiment(experiment)

    @_retry
    def _experiment(self, name: str) -> str:
        found = self.client.get_experiment_by_name(name)
        if found is not None:
            return found.experiment_id
        try:
            return self.client.create_experiment(name, artifact_location=artifact_root(self.uri))
        except MlflowException:  # created meanwhile by another writer
            found = self.client.get_experiment_by_name(name)
            if found is None:
                raise
            return found.experiment_id

    # ------------------------------------------------------------------ runs

    @_retry
    def start_parent(self, run_name: str, config: Mapping, tags: Mapping[str, str] = ()) -> str:
        """A parent run holding the resolved config as params and as ``config.yaml``."""
        run = self.client.create_run(self.experiment_id, run_name=run_name,
                                     tags={"geoal.role": "parent", **dict(tags)})
        run_id = run.info.run_id
        params = [Param(k, str(v)[:6000]) for k, v in flatten(config).items()]
        for i in range(0, len(params), 100):  # log_batch takes at most 100 params per call
            self.client.log_batch(run_id, params=params[i : i + 100])
        self.client.log_text(run_id, yaml.safe_dump(json.loads(json.dumps(config)), sort_keys=False),
                             "config.yaml")
        return run_id

    @_retry
    def start_child(self, parent_id: str, strategy: str, seed: int) -> str:
        """A child run of ``parent_id`` for one (strategy, seed) lane."""
        run = self.client.create_run(
            self.experiment_id, run_name=f"{strategy}-seed{seed}",
            tags={"mlflow.parentRunId": parent_id, "geoal.role": "lane",
                  "strategy": strategy, "seed": str(seed)},
        )
        return run.info.run_id

    @_retry
    def end(self, run_id: str, ok: bool = True) -> None:
        """Mark a run FINISHED (or FAILED)."""
        self.client.set_terminated(run_id, status="FINISHED" if ok else "FAILED")

    # ------------------------------------------------------------------ values

    @_retry
    def log_metrics(self, run_id: str, metrics: Mapping[str, float], step: int = 0) -> None:
        """Finite metrics at one step, in one batch."""
        now = int(time.time() * 1000)
        batch = [Metric(k, float(v), now, step) for k, v in metrics.items() if _finite(v)]
        self.client.log_batch(run_id, metrics=batch)

    @_retry
    def log_figure(self, run_id: str, figure, name: str) -> None:
        """A matplotlib figure as a PNG artifact."""
        self.client.log_figure(run_id, figure, name, save_kwargs={"dpi": 120})

    @_retry
    def log_frame(self, run_id: str, frame: pd.DataFrame, name: str) -> None:
        """A table as a CSV artifact."""
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            frame.to_csv(path, index=False)
            self.client.log_artifact(run_id, str(path))

    @_retry
    def log_file(self, run_id: str, path: str | Path, folder: str | None = None) -> None:
        """A local file as an artifact (under ``folder``)."""
        self.client.log_artifact(run_id, str(path), folder)

    # ------------------------------------------------------------------ reading

    def metric_history(self, run_id: str, key: str) -> list[tuple[int, float]]:
        """(step, value) pairs of a metric, by step."""
        return sorted((m.step, m.value) for m in self.client.get_metric_history(run_id, key))

    def children(self, parent_id: str) -> list:
        """The child runs of a parent run."""
        flt = f"tags.mlflow.parentRunId = '{parent_id}'"
        return list(self.client.search_runs([self.experiment_id], filter_string=flt))

    def artifact_dir(self, run_id: str) -> Path | None:
        """The local folder of a run's artifacts (None for a remote store)."""
        uri = self.client.get_run(run_id).info.artifact_uri
        return Path(urlparse(uri).path) if uri.startswith("file:") else None


def flatten(tree: Mapping, prefix: str = "") -> dict[str, object]:
    """{"a": {"b": 1}} → {"a.b": 1} (lists and tuples kept as values)."""
    out: dict[str, object] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def _finite(value: float) -> bool:
    try:
        return value == value and abs(float(value)) != float("inf")
    except (TypeError, ValueError):
        return False
