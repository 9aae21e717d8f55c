"""A stop request: how an interrupted command (SIGTERM, Ctrl-C) reaches the work running in
other threads of the process.

Python delivers a signal to the main thread only. There the flow waits for its tasks, which
train in task-runner threads; without a request they would train to the end of their lane
before the process could exit (measured: the runner waits for the running task). The flows call
`request` when the main thread is interrupted; training (a Lightning callback, every step) and
the loops (between rounds and anchor pairs) call `check`, which raises `Interrupted`. What a
round wrote before the stop stays on disk and a rerun continues from it (`geoal.runs`).

Standard library only: `geoal.pool`, `geoal.stream` and the training import it.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

_REQUESTED = threading.Event()
MESSAGE = "stopped on request (SIGTERM or Ctrl-C)"
"""The text of every `Interrupted` (`flows.common` hides Prefect's lines quoting it)."""


class Interrupted(Exception):
    """Work stopped on a stop request: not a failure, not the user's input (exit 130/143)."""


def request() -> None:
    """Ask every thread's work to stop at its next `check`."""
    _REQUESTED.set()


def clear() -> None:
    """Forget an earlier request (a new flow run in a long-lived process)."""
    _REQUESTED.clear()


def requested() -> bool:
    return _REQUESTED.is_set()


def check() -> None:
    """Raise `Interrupted` if a stop was requested."""
    if _REQUESTED.is_set():
        raise Interrupted(MESSAGE)


def interrupted(exc: BaseException | None) -> bool:
    """Whether ``exc`` ends work because the command was interrupted, not because it failed:
    a stop (`Interrupted`), ``KeyboardInterrupt`` or a termination signal (Prefect's
    ``TerminationSignal`` and every other non-``Exception`` but ``SystemExit``)."""
    return isinstance(exc, Interrupted) or (
        exc is not None and not isinstance(exc, Exception | SystemExit))


@contextlib.contextmanager
def on_interrupt() -> Iterator[None]:
    """`request` a stop when the block is left by an interruption (`interrupted`), so that the
    task threads stop before the task runner waits for them."""
    try:
        yield
    except BaseException as exc:
        if interrupted(exc):
            request()
        raise
