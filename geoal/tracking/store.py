"""The MLflow store: where it is, whether it answers, how its runs are addressed and read by id,
the tag and filter names geoal writes, and the retry every call goes through.

SQLite under several writers raises "database is locked" now and then: every write retries
(`_retry`).
"""

from __future__ import annotations

import fcntl
import functools
import logging
import tempfile
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar
from urllib.parse import urlparse

import yaml
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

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
