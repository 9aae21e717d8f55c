"""Resume after a crash: ``geoal run`` is SIGKILLed mid-run (the whole process group, as when a
machine dies), the same command is run again, and it must continue the run — no finished round
recomputed, no acquired point lost or duplicated, the final curves equal to those of an
uninterrupted run. Real subprocesses (the crashed run and its rerun), a real MLflow sqlite
store, a real Prefect API (the test harness's, shared with the uninterrupted reference run,
which runs in this process)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from geoal.config import AcquisitionConfig, StreamConfig
from geoal.config_loader import load_config
from geoal.oracle import Demonstration, Oracle
from geoal.store import RunStore
from geoal.tracking import Tracker
from tests.conftest import tiny_config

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


def _env(root: Path, name: str, uri: str) -> dict:
    from prefect.settings import PREFECT_API_URL

    return {**os.environ, "CI": "true", "MLFLOW_TRACKING_URI": uri,
            "GEOAL_OUTPUTS": str(root / name / "out"), "PREFECT_API_URL": PREFECT_API_URL.value()}


def _lane_rounds(folder: Path) -> dict[str, int]:
    return {lane: len(pd.read_csv(folder / lane / "rounds.csv"))
            for lane in LANES if (folder / lane / "rounds.csv").is_file()}


@pytest.fixture(scope="module")
def crashed_and_resumed(prefect_api, tmp_path_factory, sqlite_store):
    from flows.pool import pool_active_learning

    root = tmp_path_factory.mktemp("resume")
    config = root / "resume.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    pool_active_learning(load_config(config), uri=sqlite_store(root / "reference" / "mlflow.db"),
                         outputs=str(root / "reference" / "out"))

    env = _env(root, "crash", sqlite_store(root / "crash" / "mlflow.db"))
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


# ----------------------------------------------------------------------------- the stream loop


class LineOracle:
    """A 2-D oracle on the toy data: anchors are two points, a demonstration is the noisy
    straight line between them. Counts the demonstrations it is asked for."""

    def __init__(self, ends: np.ndarray):
        self.ends = ends.astype(np.float32)
        self.calls = 0

    def anchor_observations(self) -> np.ndarray:
        return self.ends

    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        self.calls += 1
        rng = np.random.default_rng(seed)
        t = np.linspace(0.0, 1.0, n_frames)[:, None]
        x = (1 - t) * self.ends[i] + t * self.ends[j] + 0.02 * rng.normal(size=(n_frames, 2))
        return Demonstration(x.astype(np.float32), t)

    def measure(self, frames: np.ndarray, shown=()) -> dict[str, float]:
        return {"max_step": float(np.linalg.norm(np.diff(frames, axis=0), axis=1).max())}


Oracle.register(LineOracle)


def test_the_stream_loop_continues_without_asking_for_a_demonstration_twice(toy_data, tmp_path,
                                                                           monkeypatch):
    """Crash after round 1's demonstrations reached demos.npz but before its rounds.csv row:
    the rerun reuses them (the oracle is not asked again) and its saved model, and ends as the
    uninterrupted run."""
    import geoal.stream as stream

    cfg = tiny_config(warmup_steps=200, rbf_steps=100, max_retries=0).model_copy(update={
        "stream": StreamConfig(rounds=3, demo_frames=30, frames=12, geodesic_points=32,
                               geodesic_graph_latents=500, cyclic=False)})
    x0 = toy_data.train
    ends = x0[[np.argmin(x0[:, 0]), np.argmax(x0[:, 0])]]
    reference = LineOracle(ends)
    ref_rounds = stream.run_stream(cfg, x0, reference, RunStore(tmp_path / "ref"))
    requested = [len(r.requested) for r in ref_rounds]
    assert requested[0] and requested[1], f"the toy pair must exceed τ in rounds 0, 1: {requested}"

    real_append = RunStore.append

    def crash_in_round_1(self, name, rows):
        if name == "rounds" and rows[0]["round"] == 1:
            raise RuntimeError("killed")
        return real_append(self, name, rows)

    monkeypatch.setattr(RunStore, "append", crash_in_round_1)
    first = LineOracle(ends)
    with pytest.raises(RuntimeError, match="killed"):
        stream.run_stream(cfg, x0, first, RunStore(tmp_path / "crash"))
    monkeypatch.setattr(RunStore, "append", real_append)
    folder = tmp_path / "crash"
    assert RunStore(folder).arrays("demos")["round"].max() == 1  # round 1's demonstrations were kept
    round0 = (folder / "round-0" / "model.pt").stat().st_mtime_ns
    round1 = (folder / "round-1" / "model.pt").stat().st_mtime_ns

    second = LineOracle(ends)
    stream.run_stream(cfg, x0, second, RunStore(folder))
    assert first.calls == requested[0] + requested[1]
    assert second.calls == sum(requested[2:])  # nothing asked twice
    assert (folder / "round-0" / "model.pt").stat().st_mtime_ns == round0
    assert (folder / "round-1" / "model.pt").stat().st_mtime_ns == round1  # reused, not retrained
    rows = (pd.read_csv(f / "trajectories.csv")["round"].tolist() for f in (folder, tmp_path / "ref"))
    assert next(rows) == next(rows)  # the unfinished round's rows were not left twice
    cols = ["round", "tau", "alpha", "n_train", "n_demonstrations", "requested"]
    pd.testing.assert_frame_equal(pd.read_csv(folder / "rounds.csv")[cols],
                                  pd.read_csv(tmp_path / "ref" / "rounds.csv")[cols])
    got, ref = RunStore(folder).arrays("demos"), RunStore(tmp_path / "ref").arrays("demos")
    for key in ref:
        np.testing.assert_array_equal(got[key], ref[key])
    third = LineOracle(ends)  # a finished folder: nothing left to do, nothing asked
    assert stream.run_stream(cfg, x0, third, RunStore(folder)) == [] and third.calls == 0


# ----------------------------------------------------------------------------- a pool lane


def test_a_lane_continues_a_round_whose_points_were_acquired(toy_data, tmp_path, monkeypatch):
    """Crash after round 1's acquisitions reached acquired.csv but before its rounds.csv row:
    the rerun neither retrains round 1 (its model is on disk) nor acquires its points again,
    and the lane ends as the uninterrupted one."""
    import geoal.pool as pool
    from geoal.acquisition import get_strategy

    lane = pool.Lane("mf", 0)
    cfg = tiny_config(warmup_steps=100, rbf_steps=100, max_retries=0).model_copy(update={
        "acquisition": AcquisitionConfig(strategies=("mf",), seeds=(0,), k=5, rounds=3)})
    zero = pool.fit_round(cfg, toy_data, [], 0)
    strategy = get_strategy("mf")
    ref = pool.run_lane(cfg, toy_data, strategy, lane, zero, RunStore(tmp_path / "ref"))

    real_append = RunStore.append

    def crash(self, name, rows):
        if name == "rounds" and rows["round"].iloc[0] == 1:
            raise RuntimeError("killed")
        real_append(self, name, rows)

    monkeypatch.setattr(RunStore, "append", crash)
    with pytest.raises(RuntimeError, match="killed"):
        pool.run_lane(cfg, toy_data, strategy, lane, zero, RunStore(tmp_path / "lane"))
    monkeypatch.setattr(RunStore, "append", real_append)
    assert pd.read_csv(tmp_path / "lane" / "acquired.csv")["round"].max() == 1

    calls = {"fit": 0, "select": 0}
    real_fit, real_select = pool.fit_round, type(strategy).select

    def counting_fit(*args, **kwargs):
        calls["fit"] += 1
        return real_fit(*args, **kwargs)

    def counting_select(self, *args, **kwargs):
        calls["select"] += 1
        return real_select(self, *args, **kwargs)

    monkeypatch.setattr(pool, "fit_round", counting_fit)
    monkeypatch.setattr(type(strategy), "select", counting_select)
    got = pool.run_lane(cfg, toy_data, strategy, lane, zero, RunStore(tmp_path / "lane"))
    assert calls == {"fit": 2, "select": 1}  # rounds 2 and 3 trained; round 2 acquired
    cols = ["round", "test_recon_error", "tau", "alpha", "n_train"]
    pd.testing.assert_frame_equal(got[cols], ref[cols])
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "lane" / "acquired.csv"),
                                  pd.read_csv(tmp_path / "ref" / "acquired.csv"))


def test_a_lane_folder_of_another_lane_is_refused(toy_data, tmp_path):
    import geoal.pool as pool
    from geoal.acquisition import get_strategy
    from geoal.model import CheckpointError

    lane = tmp_path / "lane"
    lane.mkdir()
    pd.DataFrame([{"round": 0, "strategy": "random", "seed": 0, "test_recon_error": 1.0}]).to_csv(
        lane / "rounds.csv", index=False)
    cfg = tiny_config()
    with pytest.raises(CheckpointError, match="belongs to another lane"):
        pool.run_lane(cfg, toy_data, get_strategy("mf"), pool.Lane("mf", 0), None, RunStore(lane))


def test_a_stream_that_had_stopped_is_not_continued(toy_data, tmp_path):
    """rounds.csv whose last round requested nothing (an empty cell, NaN once read back): the
    loop had ended before its round limit; a rerun trains nothing and asks nothing."""
    import geoal.stream as stream

    pd.DataFrame([{"round": 0, "tau": 1.0, "requested": "A1A2"},
                  {"round": 1, "tau": 1.0, "requested": ""}]).to_csv(tmp_path / "rounds.csv",
                                                                     index=False)
    cfg = tiny_config().model_copy(update={"stream": StreamConfig(rounds=5, cyclic=False)})
    oracle = LineOracle(toy_data.train[:2])
    assert stream.run_stream(cfg, toy_data.train, oracle, RunStore(tmp_path)) == [] and oracle.calls == 0
