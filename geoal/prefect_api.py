"""The Prefect API a command talks to: a long-running server's (``PREFECT_API_URL``), or a
temporary one that `geoal run` starts for itself.

Why not Prefect's own temporary API (started by the first flow call when no URL is set): it
runs in the command's process group, so Ctrl-C in a terminal stops it together with geoal, and
the flow's crash handling then retried the dead API for 72 s before the command could exit
(measured). `temporary_api` starts ``prefect server start`` in a session of its own, tied to
this process (``PR_SET_PDEATHSIG`` on Linux: it stops when geoal dies, even by SIGKILL), and
stops it when the command ends.

No flow or MLflow code here; Prefect is used through its command line only.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

from geoal.errors import ServerError

DEFAULT_PREFECT_API = "http://127.0.0.1:4200/api"
"""Where ``geoal server`` serves the Prefect API, and where ``geoal serve`` looks for it."""

STARTUP_SECONDS = 120.0
"""How long `temporary_api` waits for the server to answer (≈ 4 s here with its database made;
≈ 10 s the first time)."""


def prefect_command() -> str:
    """The ``prefect`` script beside this interpreter (a venv), else the one on PATH."""
    prefect = Path(sys.executable).with_name("prefect")
    return str(prefect) if prefect.exists() else "prefect"


def answers(api: str, timeout: float = 5.0) -> bool:
    """Whether a server answers ``<api>/health`` (a Prefect API's, or an MLflow server's)."""
    try:
        with urllib.request.urlopen(api.rstrip("/") + "/health", timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def check_server(api: str, timeout: float = 5.0) -> None:
    """Raise `ServerError` unless a Prefect server answers at ``api`` (``…/api``)."""
    if not answers(api, timeout):
        raise ServerError(
            f"no Prefect server answers at {api}; schedules need a long-running server: start "
            "one with `geoal server` in another terminal (or set PREFECT_API_URL to yours)")


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent dies (Linux ``prctl``)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def temporary_api() -> Iterator[str]:
    """A Prefect server on a free local port for the duration of the block, its URL in
    ``PREFECT_API_URL`` (set before Prefect reads its settings; restored after). Its state lives
    under ``PREFECT_HOME`` like every Prefect server of the project.

    Raises:
        ServerError: the server did not answer within `STARTUP_SECONDS`.
    """
    port = free_port()
    api = f"http://127.0.0.1:{port}/api"
    with _one_start_at_a_time():
        proc, log = _start_server(port, api)
    saved = os.environ.get("PREFECT_API_URL")
    try:
        os.environ["PREFECT_API_URL"] = api
        yield api
    finally:
        if "prefect.logging.handlers" in sys.modules:  # send the run's last log lines first
            from prefect.logging.handlers import APILogHandler

            APILogHandler().flush()
        if saved is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = saved
        _stop(proc)
        log.close()


@contextlib.contextmanager
def _one_start_at_a_time() -> Iterator[None]:
    """Hold ``<PREFECT_HOME>/.geoal-server-start.lock`` (an exclusive ``flock``, waited for)
    while a temporary server starts: the first server under a PREFECT_HOME creates and migrates
    its database, and two doing so at once broke one of them ("Server stopped!", measured with
    two `geoal run` commands started together in a fresh clone). Released once the server
    answers."""
    home = Path(os.environ.get("PREFECT_HOME") or Path.home() / ".prefect")
    home.mkdir(parents=True, exist_ok=True)
    with open(home / ".geoal-server-start.lock", "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # released when the file is closed
        yield


def _start_server(port: int, api: str):
    """``prefect server start`` on ``port``, waited for until ``api`` answers: (process, log)."""
    cmd = [prefect_command(), "server", "start", "--host", "127.0.0.1", "--port", str(port),
           "--no-ui", "--analytics-off"]
    linux = sys.platform.startswith("linux")
    log = tempfile.TemporaryFile()  # noqa: SIM115 — a file, not a pipe: a full pipe blocks it
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True,
                            preexec_fn=_die_with_parent if linux else None)
    try:
        deadline = time.monotonic() + STARTUP_SECONDS
        while not answers(api, timeout=1.0):
            if proc.poll() is not None or time.monotonic() > deadline:
                log.seek(0)
                last = (log.read().decode(errors="replace").strip().splitlines() or ["no answer"])
                raise ServerError(
                    f"the temporary Prefect API did not start on port {port} ({last[-1]}); "
                    "start a server with `geoal server` and set "
                    "PREFECT_API_URL=http://127.0.0.1:4200/api")
            time.sleep(0.1)
    except BaseException:  # a failed start, or an interrupt while waiting: no server left
        _stop(proc)
        log.close()
        raise
    return proc, log


def _stop(proc: subprocess.Popen) -> None:
    """Terminate a server, killing it after 10 s."""
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
