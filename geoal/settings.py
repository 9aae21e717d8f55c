"""Offline, tidy process defaults — the one place they are set.

`apply_defaults()` runs when `geoal` is imported, before Prefect or MLflow are imported by
anything in geoal, so that:

* telemetry is off (``DO_NOT_TRACK``, ``MLFLOW_DISABLE_TELEMETRY``,
  ``PREFECT_SERVER_ANALYTICS_ENABLED``; the string ``true``/``false`` as those tools expect);
* Prefect keeps its state under the project (``PREFECT_HOME=<project>/.prefect``);
* dask.distributed and MLflow log warnings only (``DASK_LOGGING__DISTRIBUTED``,
  ``MLFLOW_LOGGING_LEVEL``);
* geoal's log lines reach the Prefect flow and task run logs (``PREFECT_LOGGING_EXTRA_LOGGERS``);
* MLflow writes to ``sqlite:///<project>/mlruns/mlflow.db`` with artifacts under ``mlruns/``;
* the flows write under ``<project>/outputs`` (``GEOAL_OUTPUTS`` overrides, read at import).

A variable the user has already set always wins (``os.environ.setdefault``).
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

#: The project root: the folder holding pyproject.toml when geoal is installed in editable mode,
#: otherwise the current working directory.
_PKG_PARENT = Path(__file__).resolve().parent.parent
PROJECT_ROOT = _PKG_PARENT if (_PKG_PARENT / "pyproject.toml").exists() else Path.cwd()

MLRUNS_DIR = PROJECT_ROOT / "mlruns"
#: Root of the flows' output folders (``GEOAL_OUTPUTS`` overrides).
OUTPUTS_DIR = Path(os.environ.get("GEOAL_OUTPUTS") or PROJECT_ROOT / "outputs")

_DEFAULTS = {
    "DO_NOT_TRACK": "true",
    "MLFLOW_DISABLE_TELEMETRY": "true",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "PREFECT_HOME": str(PROJECT_ROOT / ".prefect"),
    "DASK_LOGGING__DISTRIBUTED": "warning",  # dask's per-worker INFO lines drown the progress
    "MLFLOW_LOGGING_LEVEL": "WARNING",  # "Creating initial MLflow database tables..." etc.
    "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR": "false",  # a bar per download (geoal decide)
    # geoal's progress lines (rounds, lanes, requests for demonstrations) also go to the flow
    # and task run logs of the Prefect API; outside a flow run they stay local, silently
    "PREFECT_LOGGING_EXTRA_LOGGERS": "geoal",
    "PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW": "ignore",
}


def apply_defaults() -> None:
    """Set the offline defaults in ``os.environ`` unless the user set them already."""
    for key, value in _DEFAULTS.items():
        os.environ.setdefault(key, value)


class _Stderr(logging.StreamHandler):
    """A handler writing to ``sys.stderr`` as it is when a line is logged, not as it was when
    the handler was made (pytest's capture, or a tool, may have replaced and closed that one:
    measured, "--- Logging error ---" tracebacks in captured output)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def configure_logging() -> None:
    """geoal's progress lines (logger ``geoal``, INFO) on stderr, once per process: the command
    line's process and every Dask worker that runs a task (`flows.common.setup`)."""
    geoal_log = logging.getLogger("geoal")
    if any(isinstance(h, _Stderr) for h in geoal_log.handlers):  # Prefect adds its API handler
        return
    handler = _Stderr()
    handler.setFormatter(logging.Formatter("%(message)s"))
    geoal_log.addHandler(handler)
    geoal_log.setLevel(logging.INFO)
    geoal_log.propagate = False
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")


def mlflow_tracking_uri() -> str:
    """The MLflow tracking URI: ``MLFLOW_TRACKING_URI`` if set, else the project's sqlite store."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{MLRUNS_DIR / 'mlflow.db'}"


def mlflow_artifact_root() -> str:
    """Where new experiments put their artifacts when the project's default store is used."""
    return (MLRUNS_DIR / "artifacts").as_uri()
