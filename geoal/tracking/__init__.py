"""MLflow: the one package of geoal that imports it — `store` (where the store is, whether it
answers, runs read by id, the names geoal tags with), `tracker` (`Tracker`: the writes) and
`queries` (the reads a comparison is computed from).

Every call names its run explicitly (`MlflowClient` with a run id): MLflow's active run is
thread-local and does not reach Prefect's task threads (docs/ARCHITECTURE.md, stack facts).

Layout in the store: an experiment per config name; a parent run per flow run (the resolved
config as params and as ``config.yaml``; figures, tables and metrics); child runs under it
(a pool flow's lanes, tagged ``strategy`` and ``seed``) with the round metrics at step = round,
so the UI's compare view overlays the error curves by strategy.

SQLite under several writers raises "database is locked" now and then: every call retries
(`geoal.tracking.store`).
"""

from __future__ import annotations

from geoal.tracking.queries import Queries
from geoal.tracking.store import (
    COMPARE_DIGEST,
    CONFIG_DIGEST,
    CURVES,
    DESCRIPTION,
    EXPERIMENT_KIND,
    FLOW_RUN,
    MAX_TAG_VAL_LENGTH,
    PARENT_RUN,
    PREFECT_API,
    ROLE,
    RUN_KEY,
    SEARCH_PAGE,
    SEEDS,
    UI_PORT,
    artifact_root,
    check_model_name,
    check_store,
    client,
    experiment_url,
    experiments,
    run_config,
    run_seconds,
    run_tags,
    run_url,
    ui_base,
)
from geoal.tracking.tracker import Tracker, flatten

__all__ = [
    "COMPARE_DIGEST", "CONFIG_DIGEST", "CURVES", "DESCRIPTION", "EXPERIMENT_KIND", "FLOW_RUN",
    "MAX_TAG_VAL_LENGTH", "PARENT_RUN", "PREFECT_API", "ROLE", "RUN_KEY", "SEARCH_PAGE", "SEEDS",
    "UI_PORT", "Queries", "Tracker", "artifact_root", "check_model_name", "check_store", "client",
    "experiment_url", "experiments", "flatten", "run_config", "run_seconds", "run_tags", "run_url",
    "ui_base",
]
