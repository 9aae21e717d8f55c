"""The one package that talks to MLflow (geoal.tracking), against a real sqlite store."""

from __future__ import annotations

import pytest
from mlflow.exceptions import MlflowException

from geoal.tracking import Tracker, store


def test_tracker_round_trips_runs_metrics_and_files(tmp_path, sqlite_store):
    uri = sqlite_store(tmp_path / "store" / "mlflow.db")
    tr = Tracker("exp", uri)
    assert Tracker("exp", uri).experiment_id == tr.experiment_id  # found, not duplicated
    parent = tr.start_parent("p", {"a": {"b": 1, "c": [1, 2]}, "name": "exp"})
    child = tr.start_child(parent, "mf-seed3", {"strategy": "mf", "seed": 3})
    for step in range(4):
        tr.log_metrics(child, {"err": 1.0 / (step + 1), "bad": float("nan")}, step=step)
    tr.end(child)
    tr.end(parent)
    assert tr.metric_history(child, "err") == [(s, 1.0 / (s + 1)) for s in range(4)]
    assert tr.metric_history(child, "bad") == []  # non-finite values are not logged
    (run,) = tr.children(parent)
    assert run.data.tags["strategy"] == "mf" and run.data.tags["seed"] == "3"
    assert run.info.status == "FINISHED"
    prun = tr.client.get_run(parent)
    assert prun.data.params["a.b"] == "1" and prun.data.params["a.c"] == "[1, 2]"
    folder = tr.artifact_dir(parent)
    assert (folder / "config.yaml").read_text().startswith("a:")
    assert str(folder).startswith(str(tmp_path / "store" / "artifacts"))


def test_writes_retry_while_the_database_is_locked(monkeypatch):
    calls = []
    monkeypatch.setattr(store.time, "sleep", lambda s: None)

    @store._retry
    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise MlflowException("(sqlite3.OperationalError) database is locked")
        return "ok"

    assert flaky() == "ok" and len(calls) == 3

    @store._retry
    def broken():
        raise MlflowException("RESOURCE_DOES_NOT_EXIST")

    with pytest.raises(MlflowException, match="RESOURCE"):
        broken()
