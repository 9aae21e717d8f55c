"""Scheduled reruns: ``geoal server`` (a real ``prefect server start``) and ``geoal serve
--seeds-per-run 1`` with a short interval produce completed flow runs, one at a time, each on
the next seed, whose MLflow parent runs hold the comparison."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest
import yaml

from geoal.tracking import Tracker
from tests.test_resume import CONFIG

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _post(url: str, body: dict) -> list[dict]:
    req = urllib.request.Request(url, json.dumps(body).encode(), {"content-type": "application/json"})
    with urllib.request.urlopen(req, timeout=10) as resp:
        return json.loads(resp.read())


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if (value := predicate()):
                return value
        except OSError:
            pass
        time.sleep(1)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def test_a_served_deployment_runs_on_its_schedule(tmp_path, sqlite_store):
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    uri = sqlite_store(tmp_path / "mlflow.db")
    env = {**os.environ, "CI": "true", "PREFECT_HOME": str(tmp_path / "prefect"),
           "PREFECT_API_URL": api, "MLFLOW_TRACKING_URI": uri, "GEOAL_OUTPUTS": str(tmp_path / "out")}
    config = tmp_path / "served.yaml"
    config.write_text(yaml.safe_dump({**CONFIG, "name": "served"}))
    procs = []
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "geoal.cli", "server", "--port", str(port)],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      start_new_session=True))
        _wait(lambda: urllib.request.urlopen(api + "/health", timeout=5).read() == b"true", 180,
              "the Prefect server")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/ui-settings", timeout=10) as r:
            assert json.loads(r.read())["api_url"] == api  # the UI calls this server's API
        procs.append(subprocess.Popen([sys.executable, "-m", "geoal.cli", "serve", str(config),
                                       "--interval", "20", "--seeds-per-run", "1"], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      start_new_session=True))
        completed = {"flow_runs": {"state": {"type": {"any_": ["COMPLETED"]}}}}
        runs = _wait(lambda: len(r := _post(api + "/flow_runs/filter", completed)) >= 2 and r,
                     500, "two completed runs")
        with urllib.request.urlopen(f"{api}/deployments/{runs[0]['deployment_id']}", timeout=10) as r:
            deployment = json.loads(r.read())
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
    assert deployment["name"] == "served" and deployment["schedules"]
    assert (deployment["global_concurrency_limit"] or {}).get("limit") == 1  # one run at a time
    tracker = Tracker("served", uri)
    finished = tracker.client.search_runs(
        [tracker.experiment_id], "tags.`geoal.role` = 'parent' and attributes.status = 'FINISHED'")
    assert len(finished) >= 2, "fewer than two finished MLflow parent runs"
    assert sorted(p.data.tags["seeds"] for p in finished)[:2] == ["0", "1"]  # the next seed each
    for parent in finished:
        assert {"auc_mf", "auc_random"} <= set(parent.data.metrics)
        children = tracker.children(parent.info.run_id)
        assert len(children) == 2 and all(c.info.status == "FINISHED" for c in children)
