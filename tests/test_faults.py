"""Faults injected into the real components while ``geoal run`` runs (slow: each test runs the
command two or three times in subprocesses).

    SIGTERM / Ctrl-C      the MLflow runs end KILLED, the lock is released, a rerun continues
    two runs at once      the second names the first's pid; one run, no lane computed twice
    a full disk           one clear error, no half-written file; after freeing space a rerun
                          continues
    Prefect server        stops and comes back inside the client's retries: the run finishes;
                          stays down: one clear error, and a rerun once it is back continues;
                          two temporary servers started at once on a fresh home: both answer
    MLflow HTTP server    stops and comes back: the run finishes; stays down: one clear error,
                          and a rerun once it is back fills in the lost writes
    a Dask worker         SIGKILLed mid-lane: the lane runs again on a new worker, nothing lost;
                          SIGTERM to a Dask run: runs KILLED, workers gone, a rerun continues
    a Dask scheduler      of a --dask-address run, SIGKILLed mid-lane: one clear error, runs
                          FAILED; a scheduler back at the address, a rerun continues

Every run must end with the curves of one uninterrupted run (`reference`), files and MLflow
histories alike, and with no finished round recomputed. Real subprocesses, real servers
(``prefect server start``, ``mlflow server`` over sqlite), a real tmpfs.
"""

from __future__ import annotations

import contextlib
import fcntl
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

from geoal.prefect_api import answers, free_port
from geoal.runs import LOCK_FILE
from geoal.tracking import Tracker
from tests.test_resume import CONFIG, LANES, R

pytestmark = pytest.mark.slow

COLS = ["round", "strategy", "seed", "test_recon_error", "tau", "alpha", "n_train"]
METRICS = ("test_recon_error", "tau", "n_train")


def _cmd(config: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "geoal.cli", "run", str(config), *extra]


def _env(root: Path, uri: str | None = None, **extra: str) -> dict:
    env = {**os.environ, "CI": "true", "GEOAL_OUTPUTS": str(root / "out"),
           "MLFLOW_TRACKING_URI": uri or f"sqlite:///{root / 'mlflow.db'}"}
    env.pop("PREFECT_API_URL", None)  # each command starts its temporary API unless told
    return {**env, **extra}


def _config(root: Path) -> Path:
    path = root / "resume.yaml"
    path.write_text(yaml.safe_dump(CONFIG))
    return path


def _run_folder(env: dict) -> Path | None:
    found = list((Path(env["GEOAL_OUTPUTS"]) / CONFIG["name"]).glob("*/run.json"))
    return found[0].parent if found else None


def _rounds_done(folder: Path | None, lane: str) -> int:
    path = folder / lane / "rounds.csv" if folder else None
    return len(pd.read_csv(path)) if path and path.is_file() else 0


def _start(config: Path, env: dict, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(_cmd(config, *extra), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_for(proc: subprocess.Popen, env: dict, lane: str = "random-seed0", rounds: int = 2,
              timeout: float = 300) -> Path:
    """Wait until ``lane`` has finished ``rounds`` rounds (the run is mid-way); its folder."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        folder = _run_folder(env)
        if _rounds_done(folder, lane) >= rounds:
            return folder
        time.sleep(0.05)
    proc.kill()
    out, err = proc.communicate()
    raise AssertionError(f"the run ended (or stalled) before the fault: {err[-2000:]}")


def _models(folder: Path) -> dict:
    return {p.relative_to(folder): p.stat().st_mtime_ns for p in folder.glob("*/round-*/model.pt")}


def _assert_untouched(folder: Path, before: dict) -> None:
    """No round model written before the fault was written again (nothing recomputed)."""
    after = _models(folder)
    assert before and all(after[p] == t for p, t in before.items())


def _assert_like_reference(folder: Path, tracker: Tracker, reference: Path) -> None:
    """The run's files and MLflow histories equal those of the uninterrupted reference run."""
    got, ref = (pd.read_csv(f / "rounds.csv")[COLS] for f in (folder, reference))
    pd.testing.assert_frame_equal(got, ref)
    for lane in LANES:
        pd.testing.assert_frame_equal(pd.read_csv(folder / lane / "acquired.csv"),
                                      pd.read_csv(reference / lane / "acquired.csv"))
    record = json.loads((folder / "run.json").read_text())
    assert record["status"] == "finished"
    assert tracker.status(record["parent_run_id"]) == "FINISHED"
    ref_rows = pd.read_csv(reference / "rounds.csv")
    for lane, run_id in record["children"].items():
        assert tracker.status(run_id) == "FINISHED"
        strategy, seed = lane.rsplit("-seed", 1)
        rows = ref_rows[(ref_rows.strategy == strategy) & (ref_rows.seed == int(seed))]
        for key in METRICS:  # every round once, none missing, the reference's values
            history = tracker.metric_history(run_id, key)
            assert [s for s, _ in history] == list(range(R + 1)), (lane, key, history)
            assert [v for _, v in history] == pytest.approx(rows[key].tolist(), rel=1e-6)


def _no_partial_files(folder: Path) -> None:
    """Every file of the run reads back: no temporary file left, every table and model whole."""
    from geoal.model.iwae import read_checkpoint

    assert not [p for p in folder.rglob("*.tmp")]
    for path in folder.rglob("*.csv"):
        pd.read_csv(path)
    for path in folder.rglob("*.json"):
        json.loads(path.read_text())
    for path in folder.rglob("model.pt"):
        read_checkpoint(path)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The folder of one uninterrupted run of the config."""
    root = tmp_path_factory.mktemp("reference")
    done = subprocess.run(_cmd(_config(root)), env=_env(root), capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return _run_folder(_env(root))


# ----------------------------------------------------------------------------- signals


@pytest.mark.parametrize("sig, code, group", [(signal.SIGTERM, 143, False),
                                              (signal.SIGINT, 130, True)],
                         ids=["sigterm", "ctrl-c"])
def test_an_interrupted_run_ends_killed_and_a_rerun_continues(reference, tmp_path, sig, code,
                                                              group):
    """SIGTERM to the process (as `kill` sends it) or SIGINT to its process group (Ctrl-C in a
    terminal): out within a round, MLflow runs KILLED, the lock free, a rerun continues."""
    config, env = _config(tmp_path), _env(tmp_path)
    proc = _start(config, env)
    folder = _wait_for(proc, env)
    rows = sum(_rounds_done(folder, lane) for lane in LANES)
    (os.killpg if group else os.kill)(proc.pid, sig)
    _, err = proc.communicate(timeout=120)  # a guard against a hang, not a measurement
    assert proc.returncode == code, err[-2000:]
    # The running lane stops within a training step: at most the round it was finishing when
    # the signal came is added (without the stop request it trained on to the end of the lane).
    assert sum(_rounds_done(folder, lane) for lane in LANES) <= rows + 1
    before = _models(folder)
    assert "interrupted by" in err and "Traceback" not in err, err[-2000:]
    record = json.loads((folder / "run.json").read_text())
    tracker = Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"])
    assert tracker.status(record["parent_run_id"]) == "KILLED"
    assert {tracker.status(i) for i in record["children"].values()} <= {"KILLED", "FINISHED"}
    assert "KILLED" in {tracker.status(i) for i in record["children"].values()}
    with open(folder / LOCK_FILE, "a") as handle:  # the lock is free
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    _no_partial_files(folder)

    rerun = subprocess.run(_cmd(config), env=env, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert str(folder) in rerun.stdout
    _assert_untouched(folder, before)
    _assert_like_reference(folder, tracker, reference)


def test_two_runs_of_one_config_at_once(reference, tmp_path):
    """Started at the same instant on an empty store: one runs, the other refuses naming the
    first's pid; one MLflow parent run, and its lanes equal the reference's."""
    config, env = _config(tmp_path), _env(tmp_path)
    procs = [_start(config, env) for _ in range(2)]
    results = [(p, *p.communicate(timeout=600)) for p in procs]
    codes = sorted(p.returncode for p, _, _ in results)
    assert codes == [0, 2], [e[-1500:] for _, _, e in results]
    winner = next(p for p, _, _ in results if p.returncode == 0)
    _, _, refused = next(r for r in results if r[0].returncode == 2)
    assert f"another geoal run (pid {winner.pid})" in refused
    assert "Traceback" not in refused and len(refused.strip().splitlines()) <= 3, refused
    tracker = Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"])
    parents = tracker.client.search_runs([tracker.experiment_id], "tags.`geoal.role` = 'parent'")
    assert len(parents) == 1
    folders = list((Path(env["GEOAL_OUTPUTS"]) / CONFIG["name"]).glob("*/run.json"))
    assert len(folders) == 1
    _assert_like_reference(folders[0].parent, tracker, reference)


# ----------------------------------------------------------------------------- Dask workers


def _dask_workers(proc: subprocess.Popen) -> list:
    """The LocalCluster's worker processes under ``proc``: the children of the run's fork
    server (`flows.common` forks them; a nanny's replacement too)."""
    import psutil

    def server(p) -> bool:
        try:
            return "multiprocessing.forkserver" in " ".join(p.cmdline())
        except psutil.Error:  # gone, or a zombie, since it was listed
            return False

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        kids = psutil.Process(proc.pid).children(recursive=True)
        workers = [w for s in kids if server(s) for w in s.children()]
        if len(workers) >= 2:
            return workers
        time.sleep(0.2)
    raise AssertionError("no Dask worker processes found under the run")


def test_a_killed_dask_worker_loses_nothing(reference, tmp_path):
    """One worker of ``--runner dask --workers 2`` SIGKILLed mid-lane (as the kernel's OOM
    killer does): its nanny starts a new one, the lane runs again there from its files, and
    the run ends with the uninterrupted run's curves, no finished round recomputed."""
    config, env = _config(tmp_path), _env(tmp_path)
    proc = _start(config, env, "--runner", "dask", "--workers", "2")
    folder = _wait_for(proc, env, lane="mf-seed0", rounds=2)
    before = _models(folder)
    _dask_workers(proc)[0].kill()
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-3000:]
    _assert_untouched(folder, before)
    _no_partial_files(folder)
    _assert_like_reference(folder, Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"]), reference)


def test_a_dask_run_interrupted_mid_lane_continues(reference, tmp_path):
    """SIGTERM to a ``--runner dask`` run mid-lane: the command ends (143) with its runs KILLED
    and its lock free, the workers gone; the rerun continues to the uninterrupted run's curves."""
    import psutil

    config, env = _config(tmp_path), _env(tmp_path)
    proc = _start(config, env, "--runner", "dask", "--workers", "2")
    folder = _wait_for(proc, env, lane="mf-seed0", rounds=2)
    workers = _dask_workers(proc)
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=180)  # a guard against a hang, not a measurement
    assert proc.returncode == 143, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    psutil.wait_procs(workers, timeout=30)
    assert not [w for w in workers if w.is_running() and w.status() != psutil.STATUS_ZOMBIE]
    record = json.loads((folder / "run.json").read_text())
    tracker = Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"])
    assert tracker.status(record["parent_run_id"]) == "KILLED"
    with open(folder / LOCK_FILE, "a") as handle:  # the lock is free
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    _no_partial_files(folder)
    before = _models(folder)
    rerun = subprocess.run(_cmd(config, "--runner", "dask", "--workers", "2"), env=env,
                           capture_output=True, text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    _assert_untouched(folder, before)
    _assert_like_reference(folder, tracker, reference)


@contextlib.contextmanager
def _dask_cluster(env: dict, port: int, log: Path):
    """A Dask scheduler at ``port`` and two one-thread workers, separate processes (each its
    own session) as a user starts them for ``--dask-address``; all stopped on leaving."""
    dask = str(Path(sys.executable).with_name("dask"))
    address = f"tcp://127.0.0.1:{port}"
    commands = [["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]]
    commands += [["worker", address, "--nthreads", "1", "--no-dashboard"]] * 2
    with open(log, "ab") as out:
        procs = [subprocess.Popen([dask, *cmd], env=env, stdout=out, stderr=subprocess.STDOUT,
                                  start_new_session=True) for cmd in commands]
    try:
        from distributed import Client

        with Client(address, timeout=60) as client:  # the scheduler answers, both workers joined
            client.wait_for_workers(2, timeout=120)
        yield procs
    finally:
        for proc in procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_a_stopped_dask_scheduler_ends_the_run_and_a_rerun_continues(reference, tmp_path,
                                                                      prefect_home):
    """The scheduler of a ``--dask-address`` run SIGKILLed mid-lane: the command ends with one
    line naming the scheduler and how to continue, its runs FAILED and its lock free; with a
    scheduler and workers at the same address again, the same command continues the run to the
    uninterrupted run's curves, no finished round recomputed."""
    config = _config(tmp_path)
    dask_port = free_port()
    address = f"tcp://127.0.0.1:{dask_port}"
    server, api = _prefect(tmp_path, free_port())
    with server:  # the workers report to this Prefect API, as the run does
        env = _env(tmp_path, PREFECT_API_URL=api)
        cmd = ("--runner", "dask", "--dask-address", address)
        with _dask_cluster(env, dask_port, tmp_path / "dask.log") as (scheduler, *_):
            proc = _start(config, env, *cmd)
            folder = _wait_for(proc, env, lane="mf-seed0", rounds=2)
            os.killpg(scheduler.pid, signal.SIGKILL)
            _, err = proc.communicate(timeout=600)  # a guard against a hang, not a measurement
        assert proc.returncode == 2, err[-3000:]
        assert f"the Dask scheduler at {address}" in err and "rerun" in err, err[-3000:]
        assert "Traceback" not in err, err[-3000:]
        tracker = Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"])
        record = json.loads((folder / "run.json").read_text())
        assert tracker.status(record["parent_run_id"]) == "FAILED"
        with open(folder / LOCK_FILE, "a") as handle:  # the lock is free
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        _no_partial_files(folder)
        before = _models(folder)
        with _dask_cluster(env, dask_port, tmp_path / "dask.log"):
            rerun = subprocess.run(_cmd(config, *cmd), env=env, capture_output=True, text=True,
                                   timeout=900)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    _assert_untouched(folder, before)
    _assert_like_reference(folder, tracker, reference)


# ----------------------------------------------------------------------------- the disk


@contextlib.contextmanager
def _tmpfs(path: Path, size_kb: int):
    path.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(path)],
                       check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError) as err:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {err}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_a_full_disk_gives_one_error_and_a_rerun_continues(reference, tmp_path):
    """The outputs on a tmpfs smaller than the run (≈ 750 kB): one line naming the file and the
    fix, exit 2, no half-written file; the disk grown, the rerun finishes like the reference."""
    with _tmpfs(tmp_path / "disk", 400) as disk:
        config = _config(tmp_path)
        env = {**_env(tmp_path), "GEOAL_OUTPUTS": str(disk)}
        first = subprocess.run(_cmd(config), env=env, capture_output=True, text=True, timeout=600)
        assert first.returncode == 2, first.stderr[-2000:]
        assert "No space left on device" in first.stderr and "free space" in first.stderr
        assert "Traceback" not in first.stderr, first.stderr[-2000:]
        folder = _run_folder(env)
        _no_partial_files(folder)
        before = _models(folder)
        tracker = Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"])
        assert tracker.status(json.loads((folder / "run.json").read_text())["parent_run_id"]) \
            == "FAILED"
        subprocess.run(["mount", "-o", "remount,size=8m", str(disk)], check=True)
        rerun = subprocess.run(_cmd(config), env=env, capture_output=True, text=True,
                               timeout=600)
        assert rerun.returncode == 0, rerun.stderr[-2000:]
        _assert_untouched(folder, before)
        _assert_like_reference(folder, tracker, reference)


# ----------------------------------------------------------------------------- servers


@contextlib.contextmanager
def _server(cmd: list[str], url: str, log: Path, timeout: float = 120):
    """A server process (its own session) answering ``<url>/health``; stopped on leaving."""
    with open(log, "ab") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    deadline = time.monotonic() + timeout
    while not answers(url, timeout=1):
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-2000:]
        time.sleep(0.2)
    try:
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _prefect(root: Path, port: int):
    api = f"http://127.0.0.1:{port}/api"
    cmd = [str(Path(sys.executable).with_name("prefect")), "server", "start", "--host",
           "127.0.0.1", "--port", str(port), "--no-ui", "--analytics-off"]
    return _server(cmd, api, root / "prefect.log"), api


def _mlflow(root: Path, port: int):
    cmd = [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port),
           "--backend-store-uri", f"sqlite:///{root / 'server.db'}",
           "--artifacts-destination", str(root / "artifacts"), "--workers", "1"]
    return _server(cmd, f"http://127.0.0.1:{port}", root / "mlflow.log")


@pytest.fixture
def prefect_home(tmp_path, monkeypatch):
    """The test's Prefect server keeps its state in the test's folder."""
    monkeypatch.setenv("PREFECT_HOME", str(tmp_path / "prefect"))


def test_temporary_apis_started_at_once_on_a_fresh_home_all_answer(tmp_path):
    """Two commands started together in a fresh clone each start a temporary Prefect API under
    the same new PREFECT_HOME: one creates the server's database while the other waits for it
    (`geoal.prefect_api`), and both answer — two concurrent migrations left one server dead."""
    code = ("from geoal.prefect_api import answers, temporary_api\n"
            "with temporary_api() as api:\n    print(answers(api))")
    env = {**os.environ, "PREFECT_HOME": str(tmp_path / "prefect")}
    env.pop("PREFECT_API_URL", None)
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [proc.communicate(timeout=300) for proc in procs]
    assert [proc.returncode for proc in procs] == [0, 0], [err[-2000:] for _, err in outs]
    assert [out.strip() for out, _ in outs] == ["True", "True"]


def test_a_prefect_server_restart_is_absorbed(reference, tmp_path, prefect_home):
    """The server stops mid-run and is back 20 s later: the client's retries carry the run
    through; it finishes like the reference."""
    port = free_port()
    config = _config(tmp_path)
    server, api = _prefect(tmp_path, port)
    with server:
        env = _env(tmp_path, PREFECT_API_URL=api)
        proc = _start(config, env)
        folder = _wait_for(proc, env, rounds=1)
    time.sleep(20)
    with _prefect(tmp_path, port)[0]:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-2000:]
    assert "temporary Prefect API" not in err  # it ran on the server
    _assert_like_reference(folder, Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"]), reference)


def test_a_prefect_server_that_stays_down_ends_the_run_and_a_rerun_continues(
        reference, tmp_path, prefect_home):
    """The server stops for good (the client retries once): one line saying how to continue;
    the server back, the same command continues the run."""
    port = free_port()
    config = _config(tmp_path)
    server, api = _prefect(tmp_path, port)
    env = _env(tmp_path, PREFECT_API_URL=api, PREFECT_CLIENT_MAX_RETRIES="1")
    with server:
        proc = _start(config, env)
        folder = _wait_for(proc, env, rounds=1)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2, err[-2000:]
    assert f"the Prefect API at {api} stopped answering" in err and "rerun" in err
    before = _models(folder)
    tracker = Tracker(CONFIG["name"], env["MLFLOW_TRACKING_URI"])
    assert tracker.status(json.loads((folder / "run.json").read_text())["parent_run_id"]) \
        == "FAILED"
    with _prefect(tmp_path, port)[0]:
        rerun = subprocess.run(_cmd(config), env=env, capture_output=True, text=True,
                               timeout=600)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert str(folder) in rerun.stdout
    _assert_untouched(folder, before)
    _assert_like_reference(folder, tracker, reference)


def test_an_mlflow_server_restart_is_absorbed(reference, tmp_path):
    """The tracking server (HTTP, sqlite behind) stops mid-run and is back 10 s later: MLflow's
    client retries; the curves in MLflow equal the reference's."""
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    config, env = _config(tmp_path), _env(tmp_path, uri)
    with _mlflow(tmp_path, port):
        proc = _start(config, env)
        folder = _wait_for(proc, env)
    time.sleep(10)
    with _mlflow(tmp_path, port):
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-2000:]
        _assert_like_reference(folder, Tracker(CONFIG["name"], uri), reference)


def test_an_mlflow_server_that_stays_down_and_a_rerun_fills_in_its_writes(reference, tmp_path):
    """The tracking server stops for good (no client retries): one line naming it and how to
    continue; the server back, the rerun continues and back-fills the lost round metrics."""
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    config = _config(tmp_path)
    env = _env(tmp_path, uri, MLFLOW_HTTP_REQUEST_MAX_RETRIES="0")
    with _mlflow(tmp_path, port):
        proc = _start(config, env)
        folder = _wait_for(proc, env)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2, err[-2000:]
    assert f"MLflow tracking server {uri} stopped answering" in err and "rerun" in err
    assert "Traceback" not in err, err[-2000:]
    before = _models(folder)
    with _mlflow(tmp_path, port):
        rerun = subprocess.run(_cmd(config), env=env, capture_output=True, text=True,
                               timeout=600)
        assert rerun.returncode == 0, rerun.stderr[-2000:]
        _assert_untouched(folder, before)
        _assert_like_reference(folder, Tracker(CONFIG["name"], uri), reference)
