"""Bad input to ``geoal run``: one line naming the cause and the fix, exit status 2, no
traceback, nothing written, no MLflow run created and the earlier runs of the store untouched.

Runs `geoal.cli.main` in-process (each case fails before Prefect starts); the store is a real
sqlite MLflow store holding one earlier run."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from geoal import cli, machine, runs, settings
from geoal.config_loader import load_config
from geoal.tracking import Tracker


@pytest.fixture
def store(tmp_path, monkeypatch, sqlite_store):
    """A store with one earlier, finished run; the project's outputs redirected to tmp."""
    uri = sqlite_store(tmp_path / "store" / "mlflow.db")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.setattr(settings, "OUTPUTS_DIR", tmp_path / "out")
    tracker = Tracker("toy-quick", uri)
    earlier = tracker.start_parent("earlier", {"a": 1})
    tracker.log_metrics(earlier, {"m": 1.0})
    tracker.end(earlier)
    return tmp_path, tracker


def _snapshot(tmp_path: Path, tracker: Tracker) -> dict:
    runs_ = tracker.client.search_runs(
        [e.experiment_id for e in tracker.client.search_experiments()])
    files = {p.relative_to(tmp_path): hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(tmp_path.rglob("*")) if p.is_file() and "store" not in p.parts}
    return {"runs": sorted((r.info.run_id, r.info.status, r.info.end_time) for r in runs_),
            "files": files}


def _npz(tmp_path: Path, **overrides) -> str:
    rng = np.random.default_rng(0)
    arrays = {k: rng.normal(size=(n, 2)).astype(np.float32)
              for k, n in (("train", 50), ("test", 20), ("pool", 40))} | overrides
    path = tmp_path / "mine.npz"
    np.savez(path, **arrays)
    return str(path)


def _fails(capsys, argv: list[str], needle: str) -> str:
    code = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err and err[-1].startswith("geoal: error: ") and needle in err[-1], err
    assert not any("Traceback" in line for line in err)
    return err[-1]


def _garbage(tmp_path: Path) -> str:
    path = tmp_path / "garbage.npz"
    path.write_bytes(b"not a zip file at all")
    return str(path)


CASES = {
    "unknown key": (lambda t: ["--set", "train.lrate=0.1"], "train.lrate: Extra inputs are not permitted"),
    "wrong type": (lambda t: ["--set", "train.lr=fast"], "train.lr: Input should be a valid number"),
    "k larger than the pool": (lambda t: ["--set", "acquisition.k=1000"],
                               "need 3000 pool points, the pool has 2000"),
    "K < 1": (lambda t: ["--set", "train.n_importance=0"],
              "train.n_importance: Input should be greater than 0"),
    "zero latent dimensions": (lambda t: ["--set", "acquisition.strategies=[mf]",
                                              "--set", "model.z_dim=0"],
                                   "model.z_dim: Input should be greater than 0"),
    "missing data file": (lambda t: ["--set", f"data.path={t / 'nope.npz'}"], "no such data file"),
    "unreadable data file": (lambda t: ["--set", f"data.path={_garbage(t)}"],
                             "not a readable .npz file"),
    "non-finite data": (lambda t: ["--set", "data.path=" + _npz(
        t, pool=np.full((40, 2), np.nan, np.float32))], "has 40 rows with NaN or inf"),
    "data dimension ≠ explicit model.x_dim": (lambda t: ["--set", "data.path=" + _npz(
        t, **{k: np.zeros((n, 3), np.float32) for k, n in (("train", 50), ("test", 20), ("pool", 40))}),
        "--set", "model.x_dim=2"], "but model.x_dim = 2; set --set model.x_dim=3"),
    "unknown precision": (lambda t: ["--set", "train.precision=fp8"], "train.precision: Input should be"),
    "no scheduler at the address": (lambda t: ["--dask-address", "tcp://127.0.0.1:1"],
                                    "runner.address tcp://127.0.0.1:1: no Dask scheduler answers"),
    "not a scheduler address": (lambda t: ["--dask-address", "127.0.0.1"],
                                "not a Dask scheduler address; give tcp://HOST:PORT"),
    "empty registered-model name": (lambda t: ["--register", ""], "--register '': not a registered"),
    "registered-model name with a slash": (lambda t: ["--register", "a/b"], "cannot contain '/'"),
    "unknown stopping rule": (lambda t: ["--set", "acquisition.stop=[never]"],
                              "acquisition.stop: unknown stopping rule 'never'"),
    "label budget between rounds": (lambda t: ["--set", "acquisition.stop=[{name: budget, labels: 15}]"],
                                    "labels 15 is not a multiple of acquisition.k = 10"),
    "rank fusion of one strategy twice": (
        lambda t: ["--set", "acquisition.strategies=[{name: mf_loss, members: [mf, mf]}]"],
        "members must be distinct"),
}
if not torch.cuda.is_available():  # this machine and CI: asking for CUDA is a one-line error
    CASES["no CUDA device"] = (lambda t: ["--set", "device=cuda"], "device: cuda, but torch sees no CUDA")


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_fails_cleanly(store, capsys, case):
    tmp_path, tracker = store
    make_args, needle = CASES[case]
    args = make_args(tmp_path)
    before = _snapshot(tmp_path, tracker)
    _fails(capsys, ["run", "configs/toy-quick.yaml", *args], needle)
    assert _snapshot(tmp_path, tracker) == before
    assert not settings.OUTPUTS_DIR.exists()


def test_a_stream_flow_rejects_a_dimension_runner_or_rule_it_cannot_use(store, capsys):
    tmp_path, tracker = store
    before = _snapshot(tmp_path, tracker)
    _fails(capsys, ["run", "configs/pendulum-quick.yaml", "--set", "model.z_dim=3"],
           "model.z_dim: the pendulum flow draws a 2-D latent map")
    _fails(capsys, ["run", "configs/panda-quick.yaml", "--runner", "dask"],
           "runner.kind: the panda flow is one loop")
    _fails(capsys, ["run", "configs/pendulum-quick.yaml", "--set", "stream.decision=bogus"],
           "stream.decision: unknown rule 'bogus'; known: lambda_max, mean_stretch, mf, "
           "nearest_data, roundtrip, stretch")
    _fails(capsys, ["run", "configs/pendulum-quick.yaml", "--set", "stream.reference.curves=5"],
           "stream.reference.curves")
    _fails(capsys, ["run", "configs/pendulum-quick.yaml", "--set", "stream.reference.curves=50",
                    "--set", "stream.reference.false_alarm=0.01"],
           "a false_alarm of 0.01 needs at least 99 reference curves")
    for setting, message in [
            ("stream.demo_frames=1", "stream.demo_frames: Input should be greater than or equal to 2"),
            ("stream.reference.max_edge=0.5", "stream.reference.max_edge: Input should be greater"),
            ("stream.reference.nodes=8", "8 nodes cannot each have knn = 8 neighbours"),
            ("data.anchors=[40,400,200,280]", "two anchors at one angle (modulo 360°)")]:
        _fails(capsys, ["run", "configs/pendulum-quick.yaml", "--set", setting], message)
    assert _snapshot(tmp_path, tracker) == before


@pytest.mark.parametrize(("setting", "needle"), [
    ("data.targets={a: [1.3, 0.35, 0.12], b: [0.5, -0.35, 0.12]}",
     "data.targets.a (1.3, 0.35, 0.12): out of the demonstrator's reach — its reaching demonstration ends"),
    ("data.obstacles=[{name: wall, centre: [0.47, 0, 0.21], half: [0.25, 0.02, 0.21]}, "
     "{name: shelf, centre: [0.5, -0.35, 0.25], half: [0.1, 0.1, 0.01]}]",
     "data.targets.b (0.5, -0.35, 0.12): its reaching demonstration touches the shelf"),
    ("data.clearance=0.01", "the transition a → b over the obstacles touches the wall"),
    ("data.targets={a: [0.5, 0.35, 0.12]}", "data.targets: the Panda scene connects two targets, got 1"),
    ("data.rate_hz=500", "data.rate_hz: decoded motions are executed at the rate the demonstrations"),
])
def test_a_panda_scene_the_demonstrator_cannot_serve(store, capsys, setting, needle):
    """Unreachable targets and demonstrations that would collide: one line naming the target
    (or the transition) and the reason, before any training; nothing written."""
    tmp_path, tracker = store
    before = _snapshot(tmp_path, tracker)
    _fails(capsys, ["run", "configs/panda-quick.yaml", "--set", setting], needle)
    assert _snapshot(tmp_path, tracker) == before
    assert not settings.OUTPUTS_DIR.exists()


@pytest.mark.parametrize(("uri", "needle"), [
    ("http://127.0.0.1:9", "no tracking server answers"),
    ("sqlite:////proc/geoal/mlflow.db", "cannot write under /proc"),
])
def test_an_unusable_tracking_uri(store, capsys, monkeypatch, uri, needle):
    tmp_path, tracker = store
    before = _snapshot(tmp_path, tracker)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    _fails(capsys, ["run", "configs/toy-quick.yaml"], needle)
    assert _snapshot(tmp_path, tracker) == before
    assert not settings.OUTPUTS_DIR.exists()


def test_a_corrupt_checkpoint_of_the_run_to_continue(store, capsys):
    """An unfinished run (as a crash leaves it) whose round-0 model is garbage: the rerun names
    the file and stops; the run, its folder and the store stay as they were."""
    tmp_path, tracker = store
    cfg = load_config("configs/toy-quick.yaml")
    parent = tracker.start_parent("crashed", {"a": 1})
    run = runs.create(settings.OUTPUTS_DIR / cfg.name, runs.run_key(cfg), tracker.uri, parent,
                      runtime=machine.resolved(cfg))
    bad = run.path / "seed-0" / "round-0"
    bad.mkdir(parents=True)
    (bad / "model.pt").write_bytes(b"\x00" * 100)
    (bad / "metrics.json").write_text(json.dumps({"alpha": 1.0}))
    run.release()  # the crashed process is gone
    before = _snapshot(tmp_path, tracker)
    _fails(capsys, ["run", "configs/toy-quick.yaml"], "seed-0/round-0/model.pt: corrupt checkpoint")
    assert _snapshot(tmp_path, tracker) == before
    assert tracker.client.get_run(parent).info.status == "RUNNING"


def test_serve_without_a_prefect_server_says_how_to_start_one(store, capsys, monkeypatch):
    tmp_path, tracker = store
    before = _snapshot(tmp_path, tracker)
    monkeypatch.setenv("PREFECT_API_URL", "http://127.0.0.1:9/api")
    line = _fails(capsys, ["serve", "configs/toy-quick.yaml", "--interval", "60"],
                  "no Prefect server answers at http://127.0.0.1:9/api")
    assert "start one with `geoal server`" in line
    assert _snapshot(tmp_path, tracker) == before
