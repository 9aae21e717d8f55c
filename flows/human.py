"""A person as the stream loop's demonstrator (``stream.oracle: human``).

The orchestrator holds the wait, not a Python prompt: when a pair's MF exceeds τ the flow run
pauses in Prefect (a Paused state with a typed input form, what ``pause_flow_run(wait_for_input=
...)`` sets up) and resumes when someone answers — in the Prefect UI's form or with

    geoal demonstrate RUN_ID --pair A2A3 --file demo.npz

(`answer`, which Prefect's client also offers as ``resume_flow_run(id, run_input=...)``). The
answer is a path to an .npz on the flow's machine (`geoal.oracle.read_demonstration`); a file it
refuses gets the form again, its description saying why. The demonstration is recorded like a
simulator's (`geoal.stream` saves each at once), so a flow killed while waiting loses nothing
recorded and asks again for what is missing when the same command runs again.

Not ``pause_flow_run`` itself: it sleeps in a loop that no stop request reaches, so a SIGTERM or
Ctrl-C while waiting would hang until its timeout. `ask` is the same steps with `geoal.stop`
checked between polls.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any
from uuid import UUID

from prefect import get_client
from prefect.context import FlowRunContext
from prefect.input import RunInput
from prefect.input.run_input import keyset_from_paused_state
from prefect.states import Paused
from prefect.utilities.engine import propose_state_sync
from pydantic import Field

from geoal import stop
from geoal.errors import GeoalError
from geoal.oracle import Request

log = logging.getLogger("geoal.flows.human")

POLL_SECONDS = 1.0
"""How often a paused flow run looks for an answer."""


class DemonstrationInput(RunInput):
    """The form a person fills in for a requested demonstration."""

    file: str = Field(description="Path of an .npz on the flow's machine holding 'observations' "
                                  "(F, D): the demonstrated movement's frames in order, F ≥ 2; "
                                  "optionally 'states' (F, S).")


def describe(request: Request) -> str:
    """The form's text: the movement asked for, the file's shape, why the last was refused."""
    text = (f"Demonstrate the movement {request.pair[:2]} → {request.pair[2:]} ({request.pair}): "
            f"an .npz with 'observations' of shape (F, {request.x_dim}), F ≥ 2 frames in order "
            f"(the simulator records {request.n_frames}).")
    return f"{text}\n\n{REFUSED} {request.reason}" if request.reason else text


def _flow_run_id() -> UUID:
    context = FlowRunContext.get()
    if context is None or context.flow_run is None:
        raise RuntimeError("stream.oracle human asks inside a flow run (flows.stream)")
    return context.flow_run.id


def ask(request: Request, timeout_hours: float) -> str:
    """Pause this flow run until a person answers ``request``; the path they gave.

    Raises:
        GeoalError: nobody answered within ``timeout_hours`` (the run's files are kept).
        geoal.stop.Interrupted: the command was stopped while waiting.
    """
    flow_run_id = _flow_run_id()
    form = DemonstrationInput.with_initial_data(description=describe(request))  # file required
    timeout = int(timeout_hours * 3600)
    state = Paused(timeout_seconds=timeout, reschedule=False, pause_key=request.key)
    keyset = keyset_from_paused_state(state)
    state.state_details.run_input_keyset = keyset
    with get_client(sync_client=True) as client:
        proposed = propose_state_sync(client=client, state=state, flow_run_id=flow_run_id)
        if not proposed.is_paused():
            raise RuntimeError(f"Prefect did not pause the flow run ({proposed.type})")
        form.save(keyset)
        log.info("waiting for a demonstration of %s (%s): answer in the Prefect UI (flow run "
                 "%s, Resume) or with: geoal demonstrate RUN_ID --pair %s --file FILE.npz",
                 request.pair, request.reason or "first request", flow_run_id, request.pair)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            stop.check()
            run = client.read_flow_run(flow_run_id)
            if run.state is not None and run.state.is_running():
                path = form.load(keyset).file
                log.info("demonstration of %s answered: %s", request.pair, path)
                return path
            time.sleep(POLL_SECONDS)
    raise GeoalError(f"nobody demonstrated {request.pair} within {timeout_hours:g} h "
                     "(stream.human_timeout_hours); the run's files are kept: rerun the same "
                     "command to be asked again")


@dataclass(frozen=True)
class Asked:
    """What a paused flow run asks for."""

    key: str
    """The pause's key (`geoal.oracle.Request.key`): a new key is a new request."""
    pair: str
    """The movement, ``A2A3``."""
    text: str
    """The form's description (with the reason the last file was refused, if it was)."""

    @property
    def refused(self) -> str:
        """Why the last answer was refused ("" if this is a first request)."""
        return self.text.partition(REFUSED)[2].strip()


REFUSED = "The last file was refused:"


def waiting_for(flow_run_id: UUID | str) -> Asked | None:
    """What a paused flow run asks for, or None if it is not waiting."""
    with get_client(sync_client=True) as client:
        run = client.read_flow_run(UUID(str(flow_run_id)))
        if run.state is None or not run.state.is_paused():
            return None
        details = run.state.state_details
        text = ""
        if details.run_input_keyset:
            try:
                text = client.read_flow_run_input(run.id, details.run_input_keyset["description"])
            except Exception:  # noqa: BLE001 — no description saved: the pair is enough
                text = ""
        key = details.pause_key or ""
        return Asked(key, key.rpartition("-")[0].upper(), _plain(text))


def _plain(value: Any) -> str:
    """A stored form description (JSON-encoded by Prefect) as text."""
    import json

    try:
        return str(json.loads(value))
    except (TypeError, ValueError):
        return str(value)


def answer(flow_run_id: UUID | str, path: str) -> None:
    """Resume a paused flow run with a demonstration file (what the UI's form sends)."""
    from prefect.flow_runs import resume_flow_run

    resume_flow_run(UUID(str(flow_run_id)), run_input={"file": path})


def retire(flow_run_id: UUID | str, by: UUID | str) -> None:
    """Cancel a flow run left Paused by a process that died while it waited (its API would list
    it as waiting forever), once flow run ``by`` continues its work. Other states, and a flow
    run this API does not know, are left alone."""
    from prefect.exceptions import ObjectNotFound
    from prefect.states import Cancelled

    with get_client(sync_client=True) as client:
        try:
            run = client.read_flow_run(UUID(str(flow_run_id)))
            if run.state is None or not run.state.is_paused():
                return
            client.set_flow_run_state(run.id, Cancelled(message=f"continued by flow run {by}"),
                                      force=True)
        except ObjectNotFound:  # made on another API (its database is not this one's)
            return
    log.info("flow run %s, killed while it waited, cancelled: flow run %s continues it",
             flow_run_id, by)
