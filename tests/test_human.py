"""A person as the oracle (`flows.human`, `geoal.oracle.HumanOracle`) and a user's own stream
experiment (`geoal.experiments.demos`): the request/refuse/accept protocol with a scripted
person, then (slow) the whole thing against a real Prefect server — a user's demonstrations
file, the flow pausing, answered through Prefect's client and `geoal demonstrate`, killed while
waiting and continued."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from uuid import UUID

import numpy as np
import pytest
import yaml

from geoal.config_loader import load_config
from geoal.data.pendulum import demonstrate, movement, render
from geoal.errors import ConfigError, DataError
from geoal.experiments import experiment
from geoal.oracle import Demonstration, HumanOracle, Oracle, Request, read_demonstration
from tests.conftest import THREADS

ANCHORS = (40.0, 120.0, 200.0, 280.0)


class _World(Oracle):
    def anchor_observations(self):
        return np.zeros((2, 3), np.float32)

    def demonstrate(self, i, j, n_frames, seed):
        raise AssertionError("a person demonstrates, not the world")

    def measure(self, frames, shown):
        return {"n": float(len(frames))}


def test_a_refused_file_is_asked_for_again_with_the_reason(tmp_path):
    """The person's answers in order: a missing file, a file of the wrong width, a good one.
    Each refusal comes back as the next request's reason; the good file is the demonstration."""
    good = np.arange(12, dtype=np.float32).reshape(4, 3)
    np.savez(tmp_path / "wide.npz", observations=np.zeros((4, 5)))
    np.savez(tmp_path / "good.npz", observations=good)
    answers = [str(tmp_path / "missing.npz"), str(tmp_path / "wide.npz"), str(tmp_path / "good.npz")]
    asked: list[Request] = []

    def ask(request: Request) -> str:
        asked.append(request)
        return answers[len(asked) - 1]

    demo = HumanOracle(_World(), ask, x_dim=3).demonstrate(1, 2, n_frames=30, seed=7)
    np.testing.assert_array_equal(demo.observations, good)
    assert demo.states.shape == (4, 1) and np.isnan(demo.states).all()  # no states given
    assert [r.pair for r in asked] == ["A2A3"] * 3 and [r.attempt for r in asked] == [0, 1, 2]
    assert asked[0].reason == "" and "no such file" in asked[1].reason
    assert "expected (F, 3)" in asked[2].reason
    assert len({r.key for r in asked}) == 3  # every pause gets its own key


@pytest.mark.parametrize("arrays, needle", [
    ({"frames": np.zeros((4, 3))}, "no array 'observations'"),
    ({"observations": np.zeros((1, 3))}, "F ≥ 2"),
    ({"observations": np.full((4, 3), np.nan)}, "NaN or inf"),
    ({"observations": np.zeros((4, 3)), "states": np.zeros(5)}, "one row per frame"),
])
def test_read_demonstration_names_what_is_wrong(tmp_path, arrays, needle):
    np.savez(tmp_path / "d.npz", **arrays)
    with pytest.raises(DataError, match=needle.replace("(", r"\(")):
        read_demonstration(tmp_path / "d.npz", x_dim=3)
    np.savez(tmp_path / "ok.npz", observations=np.ones((4, 3)), states=np.arange(4.0))
    assert read_demonstration(tmp_path / "ok.npz", 3).states[:, 0].tolist() == [0, 1, 2, 3]


def user_demos(path: Path, per_arc: int = 10, frames: int = 150, seed: int = 0) -> Path:
    """A user's demonstrations file: pendulum swings inside R1 = [0°, 150°) and R2 = [180°,
    330°) (never across the gaps), their ids, and the paper's four anchors."""
    rng = np.random.default_rng(seed)
    obs, ids = [], []
    for k in range(2 * per_arc):
        lo, hi = ((0.0, 150.0), (180.0, 330.0))[k % 2]
        a, b = np.sort(rng.uniform(lo, hi, 2))
        angles = movement(a, b, frames, "ccw") if k % 4 < 2 else movement(b, a, frames, "cw")
        obs.append(np.clip(render(angles) + rng.normal(0, 0.05, (frames, 256)), 0, 1))
        ids.append(np.full(frames, k))
    np.savez(path, observations=np.concatenate(obs).astype(np.float32), demo=np.concatenate(ids),
             anchors=render(np.array(ANCHORS)).astype(np.float32))
    return path


def demos_config(tmp_path: Path, data: Path) -> Path:
    """The tiny pendulum of tests/test_stream.py, on a user's file, a person demonstrating."""
    tree = {
        "name": "my-demos", "torch_threads": THREADS,  # the test worker's share of the cores
        "data": {"kind": "demos", "path": str(data)},
        "model": {"encoder_hidden": 128, "decoder": "residual", "decoder_hidden": 64,
                  "decoder_layers": 2, "mean_activation": "sigmoid",
                  "bandwidth": "cluster_spread", "n_centres": 64},
        "train": {"lr": 1e-3, "batch_size": 64, "warmup_std": 0.4, "warmup_steps": 400,
                  "rbf_phase": "variance", "rbf_steps": 100, "centre_refresh_every": 100,
                  "max_retries": 0},
        "stream": {"oracle": "human", "rounds": 1, "demo_frames": 30, "frames": 12,
                   "geodesic_points": 32, "geodesic_graph_latents": 1000},
    }
    path = tmp_path / "my-demos.yaml"
    path.write_text(yaml.safe_dump(tree))
    return path


def test_a_users_stream_experiment_reads_its_file_and_needs_a_person(tmp_path):
    data = user_demos(tmp_path / "demos.npz", per_arc=2, frames=20)
    cfg = load_config(demos_config(tmp_path, data))
    assert cfg.model.x_dim == 256  # the file's D
    exp = experiment(cfg)
    exp.check()
    assert exp.initial_data().shape == (80, 256) and exp.oracle.anchor_observations().shape == (4, 256)
    frames = render(np.linspace(40, 120, 12))
    figures = exp.oracle.measure(frames, [Demonstration(frames, np.zeros((12, 1)))])
    assert figures["dist_to_demos"] == pytest.approx(0.0, abs=1e-6)  # the frames were shown
    assert figures["max_step"] == pytest.approx(np.linalg.norm(np.diff(frames, axis=0), axis=1).max())
    simulator = load_config(demos_config(tmp_path, data), ["stream.oracle=simulator"])
    with pytest.raises(ConfigError, match="set stream.oracle: human"):
        experiment(simulator).check()
    np.savez(tmp_path / "bad.npz", observations=np.zeros((5, 256)), anchors=np.zeros((2, 256)))
    with pytest.raises(DataError, match="missing array 'demo'"):
        experiment(load_config(demos_config(tmp_path, tmp_path / "bad.npz"))).check()
    # --set data.path keeps a file-reading experiment's kind
    assert load_config(demos_config(tmp_path, data), [f"data.path={data}"]).data.kind == "demos"


# ----------------------------------------------------------------------------- a real server


def _paused(name: str, timeout: float, skip_runs=(), not_key: str | None = None, done=None):
    """(flow run id, Asked) once a flow run named after config ``name`` (not in ``skip_runs``)
    is paused with a key other than ``not_key``; None once ``done()`` is true first."""
    from prefect import get_client

    from flows import human

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if done is not None and done():
            return None
        with get_client(sync_client=True) as client:
            runs = [r for r in client.read_flow_runs() if r.name.startswith(name)
                    and r.id not in skip_runs]
        for run in runs:
            asked = human.waiting_for(run.id)
            if asked is not None and asked.key != not_key:
                return run.id, asked
        time.sleep(0.5)
    raise AssertionError(f"no paused flow run within {timeout} s")


def _round_done(folder: Path, r: int) -> bool:
    """Round ``r`` of the stream run in ``folder`` has its row (its demonstrations are in)."""
    import pandas as pd

    path = folder / "rounds.csv"
    return path.is_file() and (pd.read_csv(path)["round"] == r).any()


def _start(cmd: list[str], env: dict, log: Path) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=env, stdout=open(log, "ab"), stderr=subprocess.STDOUT)  # noqa: SIM115


@pytest.mark.slow
def test_a_person_answers_a_paused_stream_run_through_prefect(tmp_path, monkeypatch):
    """Against a real Prefect server: the run pauses for the first pair above τ; killed while it
    waits and rerun, it asks for the same pair again (same MLflow run); a missing file sent with
    Prefect's client gets the form back with the reason; `geoal demonstrate` answers; killed
    again once that answer is recorded, the rerun keeps it and asks for the next pair; every
    requested pair answered, the run finishes with the person's frames recorded as given."""
    from prefect import get_client
    from prefect.flow_runs import resume_flow_run
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from geoal import prefect_api
    from geoal.store import RunStore
    from geoal.stream import pairs
    from geoal.tracking import Tracker

    config = demos_config(tmp_path, user_demos(tmp_path / "demos.npz"))
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}",
           "GEOAL_OUTPUTS": str(tmp_path / "out"), "PREFECT_HOME": str(tmp_path / "prefect")}
    monkeypatch.setenv("PREFECT_HOME", env["PREFECT_HOME"])  # the server's own, empty database
    cmd = [sys.executable, "-m", "geoal.cli", "run", str(config)]
    given = {}
    with prefect_api.temporary_api() as api, temporary_settings({PREFECT_API_URL: api}):
        env["PREFECT_API_URL"] = api
        first = _start(cmd, env, tmp_path / "run.log")
        try:
            first_run, asked = _paused("my-demos", 300)
            killed = (first_run,)
        finally:
            first.send_signal(signal.SIGKILL)  # killed while it waits: nothing was recorded
            first.wait()
        second = _start(cmd, env, tmp_path / "run.log")
        try:
            flow_run, again = _paused("my-demos", 300, skip_runs=killed)
            assert again.pair == asked.pair and not again.refused  # asked again on rerun
            with get_client(sync_client=True) as client:  # the dead run's pause is withdrawn
                assert client.read_flow_run(first_run).state.is_cancelled()
            tracker = Tracker("my-demos", env["MLFLOW_TRACKING_URI"])
            parents = tracker._search("tags.`geoal.role` = 'parent'")
            assert len(parents) == 1  # the rerun continued the killed run
            parent = parents[0].info.run_id
            resume_flow_run(flow_run, run_input={"file": str(tmp_path / "missing.npz")})
            _, refused = _paused("my-demos", 60, skip_runs=killed, not_key=again.key)
            assert refused.pair == asked.pair and "no such file" in refused.refused
            pending = refused
            while True:  # answer every request: the CLI for the first, Prefect's client after
                pair = next(p for p in pairs(4, True) if p.name == pending.pair)
                frames = demonstrate(ANCHORS[pair.i], ANCHORS[pair.j], 25, seed=len(given)).images
                path = tmp_path / f"{pending.pair}.npz"
                np.savez(path, observations=frames)
                given[pending.pair] = frames
                if len(given) == 1:
                    done = subprocess.run([sys.executable, "-m", "geoal.cli", "demonstrate", parent,
                                           "--pair", pending.pair, "--file", str(path)],
                                          env=env, capture_output=True, text=True, timeout=120)
                    assert done.returncode == 0, done.stderr
                    assert f"as the demonstration of {pending.pair}" in done.stdout
                else:
                    resume_flow_run(flow_run, run_input={"file": str(path)})
                nxt = _paused("my-demos", 300, skip_runs=killed, not_key=pending.key,
                              done=lambda: _round_done(tmp_path / "out" / "my-demos" / parent, 0))
                if nxt is None:  # no further request: round 0 ended, the run goes on to round 1
                    break
                _, pending = nxt
                if len(given) == 1:  # killed after one answer: it is kept, the next is asked
                    second.send_signal(signal.SIGKILL)
                    second.wait()
                    kept = RunStore(tmp_path / "out" / "my-demos" / parent).arrays("demos")
                    np.testing.assert_array_equal(kept["observations"], given[asked.pair])
                    killed = (*killed, flow_run)
                    second = _start(cmd, env, tmp_path / "run.log")
                    flow_run, resumed = _paused("my-demos", 300, skip_runs=killed)
                    assert resumed.pair == pending.pair != asked.pair
            assert second.wait(timeout=600) == 0, (tmp_path / "run.log").read_text()[-3000:]
        finally:
            if second.poll() is None:
                second.kill()
    demos = RunStore(tmp_path / "out" / "my-demos" / parent).arrays("demos")
    names = [pairs(4, True)[k].name for k in demos["pair"]]
    assert set(names) == set(given)
    for pair, frames in given.items():  # the person's frames, as given, with NaN states
        sel = np.array([n == pair for n in names])
        np.testing.assert_array_equal(demos["observations"][sel], frames.astype(np.float32))
        assert np.isnan(demos["states"][sel]).all()
    run = tracker.client.get_run(parent)
    assert run.info.status == "FINISHED"
    assert "demonstrations" in {d.dataset.name for d in run.inputs.dataset_inputs}
    assert UUID(run.data.tags["prefect.flow_run_id"]) == flow_run
