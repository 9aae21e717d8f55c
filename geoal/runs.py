"""A run's folder under ``outputs/<name>/``: what identifies it, who holds it, how it resumes.

A flow run writes into ``outputs/<name>/<parent run id>/`` and records there, in ``run.json``:

    key            `run_key` of the config (what must match for a rerun to continue this run)
    uri            the MLflow tracking URI its runs live in
    parent_run_id  the MLflow parent run
    children       {lane name: run id} of the pool lanes (empty for stream flows)
    status         "running" until the flow ends, then "finished"
    code           the code that made it (`code_version`): geoal's version and, in a git
                   checkout, the commit and digests of the committed and uncommitted code
    runtime        what its numbers depend on beyond config and code: the resolved training
                   precision and device (`geoal.machine.resolved`)

Rerunning the same command after a crash (``SIGKILL``, an exception, a power cut) finds the newest
folder with the same key and store whose status is not "finished" and continues it, if the same
code made it (`code_version`) at the same resolved precision and device (``runtime``; otherwise
it refuses unless told to continue anyway): the loops'
round files (`geoal.store`, read by `geoal.pool` and `geoal.stream`) say which rounds are done.
A rerun of a finished experiment starts a new run. Two processes never share a folder: the flow
holds an exclusive ``flock`` on ``<folder>/.lock`` (which holds its pid) while it runs — the
kernel drops it when the process dies — and a second run of the same config while the first is
alive refuses, naming the first's pid, instead of computing its lanes again; `claiming`
serialises the look-and-create step, so this holds for two commands started at the same instant.

No MLflow or Prefect here (the flows pair the folder with the Tracker).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import logging
import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from geoal.config import ExperimentConfig
from geoal.errors import CheckpointError, RunError
from geoal.model.iwae import read_checkpoint
from geoal.store import write_text

log = logging.getLogger(__name__)

RUN_FILE = "run.json"
LOCK_FILE = ".lock"


def run_key(cfg: ExperimentConfig) -> str:
    """What a resumed run must share with the crashed one: the config's `digest` (execution
    settings excluded) and, for an experiment reading a file (``data.path``, e.g. a user's
    .npz), the bytes of the file (an edited file is new data).
    """
    h = hashlib.sha256(cfg.digest().encode())
    path = getattr(cfg.data, "path", None)  # an experiment reading a file: its bytes count
    if isinstance(path, str) and Path(path).is_file():
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()[:16]


@dataclass
class RunFolder:
    """A run folder this process holds (locked until `release` or the process ends)."""

    path: Path
    """``outputs/<name>/<parent run id>/``."""
    record: dict
    """The contents of run.json."""
    resumed: bool = False
    """True when the folder comes from an earlier, unfinished flow run."""
    _lock: object = field(default=None, repr=False)

    @property
    def parent_run_id(self) -> str:
        return self.record["parent_run_id"]

    @property
    def children(self) -> dict[str, str]:
        return self.record.get("children", {})

    def write(self) -> None:
        """Rewrite run.json atomically."""
        write_text(self.path / RUN_FILE, json.dumps(self.record, indent=2, sort_keys=True))

    def finish(self) -> None:
        """Mark the run finished (a rerun then starts a new one) and release the lock."""
        self.record["status"] = "finished"
        self.write()
        self.release()

    def release(self) -> None:
        if self._lock is not None:
            self._lock.close()  # closing the descriptor drops the flock
            self._lock = None


def _try_lock(folder: Path):
    """An open, exclusively flocked ``<folder>/.lock`` holding this process's pid, or None if
    another process holds it."""
    handle = open(folder / LOCK_FILE, "a")  # noqa: SIM115 — kept open while the run lives
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    return handle


def _held(folder: Path) -> RunError:
    """The error for an unfinished run that a live process holds (its pid from the lock file)."""
    try:
        pid = (folder / LOCK_FILE).read_text().strip() or "?"
    except OSError:
        pid = "?"
    return RunError(f"{folder}: another geoal run (pid {pid}) is running this config now; wait "
                    "for it to end (a rerun then continues or starts anew), or rerun with --fresh "
                    "to start a separate run")


def _record(folder: Path) -> dict | None:
    try:
        return json.loads((folder / RUN_FILE).read_text())
    except (OSError, ValueError):
        return None


def _of_key(root: Path, key: str, uri: str) -> list[tuple[Path, dict]]:
    """(folder, run.json) of every run under ``root`` with this key and store, newest first."""
    if not root.is_dir():
        return []
    found = [(f, rec) for f in root.iterdir() if f.is_dir() and (rec := _record(f))
             and rec.get("key") == key and rec.get("uri") == uri]
    return sorted(found, key=lambda fr: (fr[0] / RUN_FILE).stat().st_mtime, reverse=True)


def folder_of(outputs: Path, run_id: str) -> Path | None:
    """The folder ``outputs/<name>/<run_id>/`` of a parent run (None: no such run folder)."""
    found = sorted(Path(outputs).glob(f"*/{run_id}/{RUN_FILE}"))
    return found[0].parent if found else None


def unfinished(root: Path, key: str, uri: str) -> list[Path]:
    """Folders under ``root`` with this key and store that are not finished, newest first."""
    return [f for f, rec in _of_key(root, key, uri) if rec.get("status") != "finished"]


def repeated(root: Path, key: str, uri: str, runtime: dict | None = None
             ) -> tuple[Path, dict] | None:
    """(folder, run.json) of the newest finished run with this key and store made by this code
    at this ``runtime`` (None: not compared): a new run of the same config would repeat it bit
    for bit (a scheduled run skips it)."""
    here = code_version()
    return next(((f, rec) for f, rec in _of_key(root, key, uri)
                 if rec.get("status") == "finished" and same_code(rec.get("code"), here)
                 and (runtime is None or rec.get("runtime") == runtime)), None)


CODE = ("geoal", "flows")
"""The folders whose content is the code of a run (docs and tests do not change its numbers)."""


@functools.cache
def code_version() -> dict[str, object]:
    """The code of this process: ``geoal`` (the package version) and, when geoal runs from a git
    checkout, ``commit`` (for information), ``tree`` (a digest of the committed `CODE` folders)
    and ``changes`` (a digest of their uncommitted changes, None when there are none). Two
    runs have the same code when all but ``commit`` agree: a commit that only edits docs or
    tests changes nothing."""
    from geoal import __version__, settings

    out: dict[str, object] = {"geoal": __version__}
    root = settings.PROJECT_ROOT

    def git(*args: str) -> bytes | None:
        try:
            done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout if done.returncode == 0 else None

    trees = git("rev-parse", *(f"HEAD:{d}" for d in CODE)) if (root / ".git").exists() else None
    if trees and (commit := git("rev-parse", "HEAD")):
        diff = git("diff", "HEAD", "--no-ext-diff", "--binary", "--", *CODE)
        out["commit"] = commit.decode().strip()
        out["tree"] = hashlib.sha256(trees).hexdigest()[:12]
        out["changes"] = hashlib.sha256(diff).hexdigest()[:12] if diff else None
    return out


def same_code(a: dict | None, b: dict | None) -> bool:
    """Whether two `code_version` records describe the same code (``commit`` aside)."""
    def strip(c: dict | None) -> dict | None:
        return None if c is None else {k: v for k, v in c.items() if k != "commit"}
    return strip(a) == strip(b)


def describe(code: dict | None) -> str:
    """``geoal 0.1.0 (commit 1a2b3c4, uncommitted changes 5d6e…)`` for a run.json ``code``."""
    if not code:
        return "an unrecorded version of geoal"
    text = f"geoal {code.get('geoal', '?')}"
    if code.get("commit"):
        changes = f", uncommitted changes {code['changes']}" if code.get("changes") else ""
        text += f" (commit {str(code['commit'])[:10]}{changes})"
    return text


OtherVersion = Literal["refuse", "continue", "new"]
"""What to do with an unfinished run that other code made: refuse (one line naming both
versions; the default), continue it anyway (``--resume-other-version``), or leave it and start a
new run (scheduled runs: a schedule must not stall on a run an upgrade left behind)."""


def describe_runtime(runtime: dict | None) -> str:
    """``precision 32-true on cpu`` for a run.json ``runtime``."""
    if not runtime:
        return "an unrecorded precision and device"
    return f"precision {runtime.get('precision', '?')} on {runtime.get('device', '?')}"


def _usable(folder: Path, rec: dict, other_version: OtherVersion, runtime: dict | None = None
            ) -> bool:
    """Whether the unfinished run in ``folder`` may be continued by this code at ``runtime``
    (None: not compared)."""
    code_ok = same_code(rec.get("code"), code_version())
    same_runtime = runtime is None or rec.get("runtime") == runtime
    if other_version == "continue" or (code_ok and same_runtime):
        return True
    if not code_ok:
        theirs, ours, what = describe(rec.get("code")), describe(code_version()), "version"
    else:
        theirs, ours = describe_runtime(rec.get("runtime")), describe_runtime(runtime)
        what = "precision"
    if other_version == "new":
        log.info("leaving the unfinished run in %s as it is (made by %s, this is %s); starting "
                 "a new run", folder, theirs, ours)
        return False
    raise RunError(
        f"{folder}: the unfinished run to continue was made by {theirs}, this is {ours}; rerun "
        "with --fresh to start a new run, or with --resume-other-version to continue it anyway "
        f"(its finished rounds keep the other {what}'s numbers)")


def claim(root: Path, key: str, uri: str, other_version: OtherVersion = "refuse",
          runtime: dict | None = None) -> RunFolder | None:
    """Lock and return the newest unfinished run folder with this key and store that this code
    may continue at ``runtime`` (`OtherVersion`); None when there is none (start a new run).

    Raises:
        RunError: a live process holds that run (two runs of one config at once).
        RunError: that run was made by other code (`code_version`) or at another precision or
            device (``runtime``) and ``other_version`` is "refuse" (the lock is released).
    """
    for folder in unfinished(root, key, uri):
        lock = _try_lock(folder)
        if lock is None:
            raise _held(folder)  # a live flow run holds it: never compute its lanes twice
        rec = _record(folder)
        if rec is None or rec.get("status") == "finished":  # finished while we looked
            lock.close()
            continue
        try:
            usable = _usable(folder, rec, other_version, runtime)
        except RunError:
            lock.close()
            raise
        if usable:
            return RunFolder(folder, rec, resumed=True, _lock=lock)
        lock.close()
    return None


def precheck(root: Path, key: str, uri: str, other_version: OtherVersion = "refuse",
             runtime: dict | None = None) -> Path | None:
    """The folder `claim` would continue, its code and checkpoints checked (`check_checkpoints`),
    or None. Takes no lock: for a command-line check before the flow starts."""
    for folder in unfinished(root, key, uri):
        lock = _try_lock(folder)
        if lock is None:
            raise _held(folder)
        lock.close()
        if _usable(folder, _record(folder) or {}, other_version, runtime):
            check_checkpoints(folder)
            return folder
    return None


@contextlib.contextmanager
def claiming(root: Path, key: str) -> Iterator[None]:
    """Hold ``root/.claim-<key>`` (an exclusive ``flock``, waited for) while a process looks for
    a run to continue and creates one: two commands started at once cannot both find nothing
    and both start a run; the second then finds the first's held folder (`claim` refuses)."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f".claim-{key}", "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # released when the file is closed
        yield


def create(root: Path, key: str, uri: str, parent_run_id: str,
           children: dict[str, str] | None = None, runtime: dict | None = None) -> RunFolder:
    """A new, locked run folder ``root/<parent_run_id>/`` with its run.json (``runtime``: the
    resolved precision and device, `geoal.machine.resolved`)."""
    folder = root / parent_run_id
    folder.mkdir(parents=True, exist_ok=False)
    lock = _try_lock(folder)
    run = RunFolder(folder, {"key": key, "uri": uri, "parent_run_id": parent_run_id,
                             "children": dict(children or {}), "status": "running",
                             "code": code_version(), "runtime": runtime}, _lock=lock)
    run.write()
    return run


def check_checkpoints(folder: Path) -> None:
    """Every model file an unfinished run left reads back (`read_checkpoint`), checked before
    anything resumes. No torch kernel runs here: torch work in the flow's main thread would make
    the task threads' training 3–4× slower (measured; see `flows.common`).

    Raises:
        CheckpointError: naming the file and the fix (delete it to recompute it, or --fresh).
    """
    for path in sorted(Path(folder).rglob("model.pt")):
        try:
            read_checkpoint(path)
        except CheckpointError:
            raise CheckpointError(
                f"{path}: corrupt checkpoint of the unfinished run to continue; delete the file "
                "to recompute that round, or rerun with --fresh to start a new run") from None
