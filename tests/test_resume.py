"""Resume after a crash: ``geoal run`` is SIGKILLed mid-run (the whole process group, as when a
machine dies), the same command is run again, and it must continue the run — no finished round
recomputed, no acquired point lost or duplicated, the final curves equal to those of an
uninterrupted run. Real subprocesses, a real MLflow sqlite store, Prefect's temporary API."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from geoal.tracking import Tracker

CONFIG = {
    "name": "resume",
    "data": {"kind": "toy", "n_train": 600, "n_test": 300, "n_pool": 300},
    "model": {"encoder_hidden": 32, "decoder_hidden": 32, "n_centres": 16},
    "train": {"warmup_steps": 100, "rbf_steps": 100, "centre_refresh_every": 50,
              "batch_size": 150, "max_retries": 0},
    "acquisition": {"strategies": ["mf", "random"], "seeds": [0, 1], "k": 4, "rounds": 3,
                    "warm_start": True},
    "torch_threads": 1,
}
LANES = ("mf-seed0", "random-seed0", "mf-seed1", "random-seed1")
R = CONFIG["acquisition"]["rounds"]


def _cmd(config: Path) -> list[str]:
    return [sys.executable, "-m", "geoal.cli", "run", str(config)]


def _env(root: Path, name: str) -> dict:
    return {**os.environ, "CI": "true", "MLFLOW_TRACKING_URI": f"sqlite:///{root / name / 'mlflow.db'}",
            "GEOAL_OUTPUTS": str(root / name / "out")}


def _lane_rounds(folder: Path) -> dict[str, int]:
    return {lane: len(pd.read_csv(folder / lane / "rounds.csv"))
            for lane in LANES if (folder / lane / "rounds.csv").is_file()}


@pytest.fixture(scope="module")
def crashed_and_resumed(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    config = root / "resume.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    reference = subprocess.run(_cmd(config), env=_env(root, "reference"), capture_output=True,
                               text=True, timeout=600)
    assert reference.returncode == 0, reference.stderr[-2000:]

    env = _env(root, "crash")
    proc = subprocess.Popen(_cmd(config), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    runs_root = Path(env["GEOAL_OUTPUTS"]) / "resume"
    deadline = time.monotonic() + 300
    folder = None
    while time.monotonic() < deadline and proc.poll() is None:  # kill in lane 2, after round 1
        folders = list(runs_root.glob("*/run.json")) if runs_root.is_dir() else []
        if folders and _lane_rounds(folders[0].parent).get("random-seed0", 0) >= 2:
            folder = folders[0].parent
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert folder is not None, "the run ended before it could be killed"
    before = {
        "rounds": {lane: pd.read_csv(folder / lane / "rounds.csv") for lane in _lane_rounds(folder)},
        "models": {p.relative_to(folder): (p.stat().st_mtime_ns, p.read_bytes())
                   for p in folder.glob("*/round-*/model.pt")},
        "record": json.loads((folder / "run.json").read_text()),
    }
    resumed = subprocess.run(_cmd(config), env=env, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    ref_folder = next((root / "reference" / "out" / "resume").glob("*/run.json")).parent
    return folder, ref_folder, before, Tracker("resume", env["MLFLOW_TRACKING_URI"]), resumed


def test_the_kill_left_a_partial_run(crashed_and_resumed):
    _, _, before, _, _ = crashed_and_resumed
    done = {lane: len(rows) for lane, rows in before["rounds"].items()}
    assert done.get("mf-seed0") == R + 1 and 2 <= done["random-seed0"] <= R + 1
    assert before["record"]["status"] == "running"
    assert any(n < R + 1 for n in done.values()) or len(done) < len(LANES)


def test_the_rerun_continues_without_recomputing_finished_rounds(crashed_and_resumed):
    folder, _, before, tracker, resumed = crashed_and_resumed
    assert "done in an earlier flow run" in resumed.stderr
    assert str(folder) in resumed.stdout  # the same folder, not a new run
    for path, (mtime, data) in before["models"].items():  # round models untouched
        assert (folder / path).stat().st_mtime_ns == mtime and (folder / path).read_bytes() == data
    for lane, rows in before["rounds"].items():  # finished rounds' rows, wall times included
        after = pd.read_csv(folder / lane / "rounds.csv")
        pd.testing.assert_frame_equal(after.iloc[: len(rows)], rows)
    assert json.loads((folder / "run.json").read_text())["status"] == "finished"
    parents = tracker.client.search_runs([tracker.experiment_id], "tags.`geoal.role` = 'parent'")
    assert [p.info.run_id for p in parents] == [before["record"]["parent_run_id"]]
    assert parents[0].info.status == "FINISHED"


def test_no_acquired_point_is_lost_or_duplicated(crashed_and_resumed):
    folder, ref_folder, _, tracker, _ = crashed_and_resumed
    k = CONFIG["acquisition"]["k"]
    for lane in LANES:
        got = pd.read_csv(folder / lane / "acquired.csv")
        ref = pd.read_csv(ref_folder / lane / "acquired.csv")
        assert got["pool_index"].is_unique and len(got) == k * R
        pd.testing.assert_frame_equal(got, ref)
    for run in tracker.children(json.loads((folder / "run.json").read_text())["parent_run_id"]):
        assert run.info.status == "FINISHED"
        for key in ("test_recon_error", "n_train", "tau"):  # every round once, none missing
            assert [s for s, _ in tracker.metric_history(run.info.run_id, key)] == list(range(R + 1))


def test_the_final_curves_equal_an_uninterrupted_run(crashed_and_resumed):
    folder, ref_folder, _, _, _ = crashed_and_resumed
    cols = ["round", "strategy", "seed", "test_recon_error", "tau", "alpha", "n_train"]
    got, ref = (pd.read_csv(f / "rounds.csv")[cols] for f in (folder, ref_folder))
    pd.testing.assert_frame_equal(got, ref)
