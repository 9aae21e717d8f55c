"""`Tracker`: one experiment of an MLflow store, written through explicit run ids."""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException

from geoal import settings
from geoal.tracking.queries import Queries
from geoal.tracking.store import (
    CURVES,
    DESCRIPTION,
    EXPERIMENT_KIND,
    MAX_TAG_VAL_LENGTH,
    PARENT_RUN,
    ROLE,
    _retry,
    _unreachable,
    artifact_root,
    client,
)


class Tracker(Queries):
    """An MLflow store and one experiment, written through explicit run ids.

    Args:
        experiment: experiment name (the config's ``name``).
        uri: tracking URI; None uses `geoal.settings.mlflow_tracking_uri` (the project's store).
    """

    def __init__(self, experiment: str, uri: str | None = None):
        self.uri = uri or settings.mlflow_tracking_uri()
        self.client = client(self.uri)
        self.experiment_id = self._experiment(experiment)

    @_retry
    def _experiment(self, name: str) -> str:
        """The experiment's id (created if new), tagged with its kind (`EXPERIMENT_KIND`)."""
        found = self.client.get_experiment_by_name(name)
        if found is None:
            try:
                eid = self.client.create_experiment(name, artifact_location=artifact_root(self.uri),
                                                    tags=dict([EXPERIMENT_KIND]))
                return eid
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
                                     tags={ROLE: "parent", **dict(tags)})
        run_id = run.info.run_id
        params = [Param(k, str(v)[:6000]) for k, v in flatten(config).items()]
        for i in range(0, len(params), 100):  # log_batch takes at most 100 params per call
            self.client.log_batch(run_id, params=params[i : i + 100])
        self.client.log_text(run_id, yaml.safe_dump(json.loads(json.dumps(config)), sort_keys=False),
                             "config.yaml")
        return run_id

    @_retry
    def start_child(self, parent_id: str, name: str, tags: Mapping[str, str] = (),
                    role: str = "lane") -> str:
        """A child run of ``parent_id`` named ``name``, tagged ``geoal.role`` = ``role``."""
        run = self.client.create_run(
            self.experiment_id, run_name=name,
            tags={PARENT_RUN: parent_id, ROLE: role,
                  **{k: str(v) for k, v in dict(tags).items()}},
        )
        return run.info.run_id

    @_retry
    def end(self, run_id: str, status: str = "FINISHED") -> None:
        """End a run: ``FINISHED``, ``FAILED`` or ``KILLED`` (interrupted)."""
        self.client.set_terminated(run_id, status=status)

    @_retry
    def reopen(self, run_id: str) -> None:
        """Mark a run RUNNING again (a resumed flow run continues it)."""
        self.client.update_run(run_id, status="RUNNING")

    @_retry
    def exists(self, run_id: str) -> bool:
        """Whether the store holds a live (not deleted) run with this id."""
        try:
            return self.client.get_run(run_id).info.lifecycle_stage == "active"
        except MlflowException as err:
            if _unreachable(err):
                raise
            return False

    @_retry
    def status(self, run_id: str) -> str:
        """A run's status: RUNNING, FINISHED, FAILED or KILLED."""
        return self.client.get_run(run_id).info.status

    # ------------------------------------------------------------------ values

    @_retry
    def log_metrics(self, run_id: str, metrics: Mapping[str, float], step: int = 0) -> None:
        """Finite metrics at one step, in one batch."""
        now = int(time.time() * 1000)
        batch = [Metric(k, float(v), now, step) for k, v in metrics.items() if _finite(v)]
        self.client.log_batch(run_id, metrics=batch)

    @_retry
    def log_file(self, run_id: str, path: str | Path, folder: str | None = None) -> None:
        """A local file as an artifact (under ``folder``)."""
        self.client.log_artifact(run_id, str(path), folder)

    @_retry
    def tags(self, run_id: str) -> dict[str, str]:
        """A run's tags."""
        return dict(self.client.get_run(run_id).data.tags)

    @_retry
    def set_tags(self, run_id: str, tags: Mapping[str, str]) -> None:
        """Tags of a run, in one batch."""
        from mlflow.entities import RunTag

        self.client.log_batch(run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    @_retry
    def set_description(self, run_id: str, markdown: str) -> None:
        """The run's description on its UI page (rendered markdown; `DESCRIPTION`)."""
        self.client.set_tag(run_id, DESCRIPTION, markdown)

    @_retry
    def log_datasets(self, run_id: str, arrays: Mapping[str, np.ndarray], source: str,
                     contexts: Mapping[str, str]) -> None:
        """Arrays as the run's input datasets (the UI's Datasets column), each with MLflow's
        digest of its values.

        Args:
            arrays: dataset name → (N, D) array.
            source: where the arrays live (a file URI or path: the run's ``data.npz``).
            contexts: dataset name → its role (``training``, ``test``, ``pool``, …).
        """
        import mlflow.data
        from mlflow.entities import DatasetInput, InputTag

        inputs_ = self.client.get_run(run_id).inputs.dataset_inputs
        logged = {(d.dataset.name, d.dataset.digest) for d in inputs_}
        inputs = []
        for name, array in arrays.items():
            with warnings.catch_warnings():  # a file URI fits two of MLflow's source classes alike
                warnings.filterwarnings("ignore", message=".*interpreted in multiple ways.*")
                dataset = mlflow.data.from_numpy(np.asarray(array), source=source, name=name)
            entity = dataset._to_mlflow_entity()
            if (entity.name, entity.digest) not in logged:  # a resumed run logs them once
                inputs.append(DatasetInput(entity, [InputTag("mlflow.data.context", contexts[name])]))
        if inputs:
            self.client.log_inputs(run_id, datasets=inputs)

    @_retry
    def logged_model(self, run_id: str, name: str) -> str | None:
        """The URI (``models:/<id>``) of the model named ``name`` logged by the run, if any."""
        found = self.client.search_logged_models(
            [self.experiment_id], filter_string=f"source_run_id = '{run_id}' AND name = '{name}'",
            max_results=1)
        return f"models:/{found[0].model_id}" if found else None

    @_retry
    def log_model(self, run_id: str, model, name: str, example: np.ndarray, step: int = 0) -> str:
        """A torch model as an MLflow model of the run (mlflow.pytorch, pickled: loading gives
        the module with all its methods), with its signature and an input example; logged once
        (a resumed run finds it). Returns its URI, for `mlflow.pytorch.load_model`.

        Args:
            model: a module whose ``forward`` maps (B, D) float32 to its prediction.
            example: (B, D) float32 rows of the data it takes.
        """
        if (uri := self.logged_model(run_id, name)) is not None:
            return uri
        import mlflow
        import mlflow.pytorch
        import torch
        from mlflow.models import infer_signature

        mlflow.set_tracking_uri(self.uri)  # Model.log resolves the store through the fluent API
        example = np.asarray(example, dtype=np.float32)
        with torch.no_grad():
            out = model(torch.as_tensor(example)).numpy()
        # created here: left to Model.log, the model lands in the fluent API's current
        # experiment ("Default"), not the run's (measured)
        entity = self.client.create_logged_model(self.experiment_id, name=name, source_run_id=run_id)
        info = mlflow.pytorch.log_model(
            model, name=name, run_id=run_id, model_id=entity.model_id, step=step,
            signature=infer_signature(example, out), input_example=example,
            serialization_format="pickle",  # loads as the IWAE itself, every method with it
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}"])  # no inference run
        return info.model_uri

    @_retry
    def register(self, model_uri: str, name: str, alias: str) -> str:
        """Register a logged model as a new version of ``name`` and point ``alias`` at it
        (registry aliases: MLflow's stages are deprecated). Returns the version."""
        try:
            self.client.create_registered_model(name)
        except MlflowException as err:
            if "already exists" not in str(err).lower():
                raise
        run_id = self.client.get_logged_model(model_uri.removeprefix("models:/")).source_run_id
        version = self.client.create_model_version(name, model_uri, run_id=run_id).version
        self.client.set_registered_model_alias(name, alias, version)
        return str(version)

    @_retry
    def log_curves(self, run_id: str, rounds: pd.DataFrame, prefix: str) -> None:
        """The columns of ``rounds`` (one row per round) that start with ``prefix``, as one JSON
        tag `CURVES` (``{"step": [...], key: [...]}``) beside their metric histories: what
        `child_histories` reads in one query instead of a history call per run and key. Left
        out when longer than MLflow's tag limit (the histories are read instead)."""
        keys = [c for c in rounds.columns if c.startswith(prefix)]
        curves = {"step": rounds["round"].astype(int).tolist(),
                  **{k: rounds[k].astype(float).tolist() for k in keys}}
        text = json.dumps(curves, allow_nan=False) if all(
            _finite(v) for k in keys for v in curves[k]) else None
        if text is not None and len(text) <= MAX_TAG_VAL_LENGTH:
            self.client.set_tag(run_id, CURVES, text)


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
