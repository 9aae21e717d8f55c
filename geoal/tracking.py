"""MLflow: the one module of geoal that imports it.

Every call names its run explicitly (`MlflowClient` with a run id): MLflow's active run is
thread-local and does not reach Prefect's task threads (docs/ARCHITECTURE.md, stack facts).

Layout in the store: an experiment per config name; a parent run per flow run (the resolved
config as params and as ``config.yaml``; figures, tables and metrics); child runs under it
(a pool flow's lanes, tagged ``strategy`` and ``seed``) with the round metrics at step = round,
so the UI's compare view overlays the error curves by strategy.

SQLite under several writers raises "database is locked" now and then: every write retries.
"""

from __future__ import annotations

import fcntl
import functools
import json
import logging
import tempfile
import time
import urllib.request
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TypeVar
from urllib.parse import urlparse

import numpy as np
import pandas as pd
import yaml
from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from geoal import settings
from geoal.errors import ConfigError, TrackingError

log = logging.getLogger(__name__)
T = TypeVar("T")

_RETRIES = 8
CURVES = "geoal.curves"
"""The tag holding a lane's error curves as JSON (`Tracker.log_curves`)."""
ROLE = "geoal.role"
"""The run tag telling a flow's parent run (``parent``) from its children (``lane``, …)."""
PARENT_RUN = "mlflow.parentRunId"
"""The tag MLflow nests a child run under its parent by."""
CONFIG_DIGEST = "config_digest"
"""The parent run's `geoal.config.ExperimentConfig.digest`."""
COMPARE_DIGEST = "compare_digest"
"""The parent run's `geoal.config.ExperimentConfig.compare_digest` (`geoal compare` pools by it)."""
RUN_KEY = "run_key"
"""The parent run's key (`geoal.runs`): config digest, data and version."""
SEEDS = "seeds"
"""The seeds a parent run ran, space-separated."""
FLOW_RUN = "prefect.flow_run_id"
"""The Prefect flow run a parent run belongs to."""
PREFECT_API = "prefect.api_url"
"""The Prefect API that flow run was made on (empty: the command's own)."""
SEARCH_PAGE = 5000
"""Runs per search page (MLflow allows up to 50 000)."""
MAX_TAG_VAL_LENGTH = 8000
"""MLflow's limit on a tag value (mlflow.utils.validation, MLflow 3)."""
EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")
"""The experiment tag MLflow 3's UI and clients read to tell model training from GenAI work
(without it the UI opens an experiment in its GenAI view, "Send your first trace")."""
DESCRIPTION = "mlflow.note.content"
"""The run tag the UI renders as the run's description (markdown)."""
UI_PORT = 5000
"""Port of `geoal ui` (the MLflow UI on the project's store)."""


def _finished(role: str) -> str:
    """The search filter of the finished runs of one role (``parent``, ``lane``, …)."""
    return f"tags.`{ROLE}` = '{role}' and attributes.status = 'FINISHED'"


class _Chosen(logging.Filter):
    """Drops mlflow.pytorch's warning about the pickle format on every model logged: geoal
    chooses it (the logged model loads as the IWAE itself) and says so once, here."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Pickle or CloudPickle" not in record.getMessage()


logging.getLogger("mlflow.pytorch").addFilter(_Chosen())


def _unreachable(err: MlflowException) -> bool:
    """Whether an MLflow error says its tracking server did not answer (after the client's own
    retries, ``MLFLOW_HTTP_REQUEST_MAX_RETRIES``) or answered with a server error."""
    text = str(err)
    return text.startswith("API request to") and (
        "failed with exception" in text or "failed with error code 5" in text)


def _retry(fn: Callable[..., T]) -> Callable[..., T]:
    """Retry an MLflow call on "database is locked" (sqlite with concurrent writers); a tracking
    server that stopped answering becomes a `TrackingError` saying how to continue."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        for attempt in range(_RETRIES):
            try:
                return fn(*args, **kwargs)
            except MlflowException as err:
                if _unreachable(err):
                    uri = getattr(args[0], "uri", "the tracking server") if args else "?"
                    raise TrackingError(
                        f"MLflow tracking server {uri} stopped answering ({str(err)[:160]}…); "
                        "the run's files are kept: once the server is back, rerun the same "
                        "command — the run continues and its lost writes are filled in from "
                        "its files") from None
                if "locked" not in str(err).lower() or attempt == _RETRIES - 1:
                    raise
                time.sleep(0.05 * 2**attempt)
        raise AssertionError("unreachable")

    return wrapped


def check_store(uri: str, timeout: float = 5.0) -> None:
    """Fail before any run exists when the store cannot take one: an HTTP(S) tracking server
    must answer ``/health``; a sqlite store's folder must be writable (or creatable). Other
    schemes are left to MLflow.

    Raises:
        TrackingError: one line naming the URI, the cause and the fix.
    """
    parsed = urlparse(uri)
    if parsed.scheme in ("http", "https"):
        try:
            with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout):
                pass
        except (OSError, ValueError) as err:  # URLError, HTTPError, timeouts are OSErrors
            reason = getattr(err, "reason", err)
            raise TrackingError(
                f"MLflow tracking URI {uri}: no tracking server answers ({reason}); start it "
                "(mlflow server --host 0.0.0.0 --port 5000 ...) or unset MLFLOW_TRACKING_URI to "
                "use the project's sqlite store") from None
    elif parsed.scheme == "sqlite":
        folder = Path(uri.removeprefix("sqlite:///")).absolute().parent
        existing = next(p for p in (folder, *folder.parents) if p.exists())
        try:  # a probe file in the nearest existing folder (os.access lies for root)
            with tempfile.TemporaryFile(dir=existing):
                pass
        except OSError as err:
            raise TrackingError(
                f"MLflow tracking URI {uri}: cannot write under {existing} ({err.strerror}); "
                "point MLFLOW_TRACKING_URI at a writable sqlite:///…/mlflow.db") from None


def check_model_name(name: str) -> None:
    """A registered-model name MLflow takes (non-empty, no '/' or ':', no '..' path parts),
    checked before a run trains what it would register.

    Raises:
        ConfigError: one line naming the name and the fix.
    """
    from mlflow.exceptions import MlflowException
    from mlflow.utils.validation import _validate_model_name

    try:
        _validate_model_name(name)
    except MlflowException as err:
        raise ConfigError(f"--register {name!r}: not a registered-model name MLflow takes "
                          f"({err.message}); give a name such as --register toy-best") from None


def client(uri: str) -> MlflowClient:
    """An `MlflowClient` of ``uri``. A sqlite store is opened under an exclusive ``flock`` on
    ``<db>.lock``: opening a store creates or migrates its schema, and two processes doing that
    at once on a new file both fail (measured: two `geoal run` started together on a fresh
    machine crashed in alembic with "table _alembic_tmp_tags already exists")."""
    if not uri.startswith("sqlite:///"):
        return MlflowClient(tracking_uri=uri)
    db = Path(uri.removeprefix("sqlite:///"))
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # released when the file is closed
        return MlflowClient(tracking_uri=uri)  # opens (creates, migrates) the store now


def experiments(uri: str) -> dict[str, str]:
    """The experiments of a store, name → id (MLflow's empty "Default" left out), without
    creating any."""
    return {e.name: e.experiment_id for e in client(uri).search_experiments() if e.name != "Default"}


def run_tags(uri: str, run_id: str) -> dict[str, str] | None:
    """The tags of a run in any experiment of the store; None if the store has no such run."""
    try:
        return dict(client(uri).get_run(run_id).data.tags)
    except MlflowException as err:
        if _unreachable(err):
            raise
        return None


def run_config(uri: str, run_id: str) -> dict | None:
    """The config a parent run logged (``config.yaml``); None if the store has no such run or
    the run has no config."""
    if run_tags(uri, run_id) is None:
        return None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = client(uri).download_artifacts(run_id, "config.yaml", tmp)
            return yaml.safe_load(Path(path).read_text())
    except (MlflowException, OSError):
        return None


def run_seconds(uri: str, run_id: str) -> float | None:
    """Wall time of a finished run (end − start), None while it runs or if there is none."""
    try:
        info = client(uri).get_run(run_id).info
    except MlflowException as err:
        if _unreachable(err):
            raise
        return None
    return None if info.end_time is None else (info.end_time - info.start_time) / 1000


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


def ui_base(uri: str, port: int = UI_PORT) -> str:
    """Where the MLflow UI of a store answers: a tracking server serves its own; a local store's
    is `geoal ui` on ``port``."""
    if urlparse(uri).scheme in ("http", "https"):
        return uri.rstrip("/")
    return f"http://127.0.0.1:{port}"


def experiment_url(uri: str, experiment_id: str, port: int = UI_PORT) -> str:
    """The UI page of an experiment's runs, in the model-training view (MLflow 3's UI honours
    ``workflowType`` on the experiment's route); ``port``: a local store's `geoal ui`."""
    return (f"{ui_base(uri, port)}/#/experiments/{experiment_id}/runs"
            "?workflowType=machine_learning")


def run_url(uri: str, experiment_id: str, run_id: str) -> str:
    """The UI page of one run, in the model-training view (without the parameter a new browser
    shows it in the GenAI view's side bar)."""
    return (f"{ui_base(uri)}/#/experiments/{experiment_id}/runs/{run_id}"
            "?workflowType=machine_learning")


class Tracker:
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

    # ------------------------------------------------------------------ reading

    @_retry
    def metric_history(self, run_id: str, key: str) -> list[tuple[int, float]]:
        """(step, value) pairs of a metric, by step."""
        return sorted((m.step, m.value) for m in self.client.get_metric_history(run_id, key))

    @_retry
    def steps(self, run_id: str, key: str) -> set[int]:
        """The steps at which a metric was logged."""
        return {m.step for m in self.client.get_metric_history(run_id, key)}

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

    def _curves(self, run, prefix: str) -> dict[str, list]:
        """A child run's curves as columns (``step`` and each key starting with ``prefix``):
        its `CURVES` tag if present, else its metric histories."""
        text = run.data.tags.get(CURVES)
        if text is not None:
            return {k: v for k, v in json.loads(text).items()
                    if k == "step" or k.startswith(prefix)}
        keys = [k for k in run.data.metrics if k.startswith(prefix)]
        frame = (pd.DataFrame({k: dict(self.metric_history(run.info.run_id, k)) for k in keys})
                 .rename_axis("step").reset_index())
        return {k: frame[k].tolist() for k in frame.columns}

    @_retry
    def _search(self, filter_string: str) -> list:
        """Every run of the experiment matching ``filter_string`` (all pages)."""
        out, token = [], None
        while True:
            page = self.client.search_runs([self.experiment_id], filter_string=filter_string,
                                           max_results=SEARCH_PAGE, page_token=token)
            out += list(page)
            token = page.token
            if not token:
                return out

    def child_histories(self, prefix: str, tags: tuple[str, ...] = (), role: str = "lane"
                        ) -> pd.DataFrame:
        """The metric histories of every finished child run (``geoal.role`` = ``role``) of every
        finished parent run of the experiment, as one table: a row per (parent run, child run,
        step) with parent_run_id, config_digest, compare_digest and start_time of the parent, the child's
        ``tags`` (as strings), ``step`` and every metric whose key starts with ``prefix``.
        Empty when there is none. Two searches (parents, children) when the children carry
        their `CURVES` tag (`log_curves`)."""
        parents = {p.info.run_id: p for p in self._search(
            _finished("parent"))}
        records = []  # one per (lane, round); a key a lane lacks becomes NaN
        for child in self._search(_finished(role)):
            parent = parents.get(child.data.tags.get(PARENT_RUN, ""))
            if parent is None:
                continue
            digest = parent.data.tags.get(CONFIG_DIGEST, "")
            head = {"parent_run_id": parent.info.run_id, CONFIG_DIGEST: digest,
                    COMPARE_DIGEST: parent.data.tags.get(COMPARE_DIGEST, digest),
                    "start_time": parent.info.start_time,
                    **{t: child.data.tags.get(t, "") for t in tags}}
            curves = self._curves(child, prefix)
            records += [{**head, **{k: v[i] for k, v in curves.items()}}
                        for i in range(len(curves["step"]))]
        if not records:
            return pd.DataFrame()
        out = pd.DataFrame.from_records(records)
        order = {rid: i for i, rid in enumerate(parents)}  # newest parent first, as searched
        return out.sort_values("parent_run_id", key=lambda c: c.map(order), kind="stable",
                               ignore_index=True)

    def seeds_used(self, compare_digest: str) -> set[int]:
        """The seeds of every finished parent run tagged with this ``compare_digest``."""
        runs = self._search(f"{_finished('parent')} and tags.{COMPARE_DIGEST} = '{compare_digest}'")
        return {int(s) for r in runs for s in r.data.tags.get(SEEDS, "").split()}

    def parent_params(self) -> dict[str, dict[str, str]]:
        """Every finished parent run's params (the flattened config): run id → {key: value}."""
        return {p.info.run_id: dict(p.data.params) for p in self._search(
            _finished("parent"))}

    def children(self, parent_id: str) -> list:
        """The child runs of a parent run."""
        flt = f"tags.{PARENT_RUN} = '{parent_id}'"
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
