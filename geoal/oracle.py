"""The demonstrator of a stream experiment (numpy only): the stand-in for asking a person."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoal.data.dataset import read_arrays
from geoal.errors import DataError


@dataclass(frozen=True)
class Demonstration:
    """A demonstrated movement."""

    observations: np.ndarray
    """(F, D) float32 frames as the model sees them."""
    states: np.ndarray
    """(F, S) the true states that made them (pendulum: angle in degrees, S = 1)."""


class Oracle(ABC):
    """A stream experiment's world: its anchors, its demonstrator, and how a decoded
    trajectory is judged."""

    @abstractmethod
    def anchor_observations(self) -> np.ndarray:
        """Clean observations of the anchors A1, A2, …: (A, D)."""

    @abstractmethod
    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        """A demonstration of the movement from anchor i to anchor j."""

    @abstractmethod
    def measure(self, frames: np.ndarray, shown: Sequence[Demonstration]) -> dict[str, float]:
        """Figures of decoded frames (F, D) along a trajectory (larger = rougher or worse).

        Args:
            frames: (F, D) decoder means along the trajectory.
            shown: the demonstrations the model has been shown beyond the initial data (for
                figures such as the distance to what was demonstrated).
        """


@dataclass(frozen=True)
class Request:
    """A demonstration asked of a person."""

    pair: str
    """The movement, ``A2A3`` (from anchor 2 to anchor 3, 1-based as in the figures)."""
    n_frames: int
    """Frames the loop would record from a simulator (a person's file may hold any number ≥ 2)."""
    x_dim: int
    """D of each frame."""
    attempt: int
    """How many requests this oracle has made before (a unique key per request)."""
    reason: str = ""
    """Why the previous answer to this request was refused (empty on the first ask)."""

    @property
    def key(self) -> str:
        """A key unique among one process's requests, lowercase (Prefect's rule for pause and
        input keys): ``a2a3-3``."""
        return f"{self.pair.lower()}-{self.attempt}"


def read_demonstration(path: str | Path, x_dim: int) -> Demonstration:
    """A person's demonstration: an .npz with ``observations`` (F, D), F ≥ 2 frames in order,
    and optionally ``states`` (F, S) (unknown states are NaN, S = 1).

    Raises:
        DataError: one line naming what is wrong with the file and how to write it.
    """
    how = "write it with numpy.savez(path, observations=frames) (frames: (F, D) float, F ≥ 2)"
    arrays = read_arrays(path, f"no such file; {how}", how)
    obs = arrays.get("observations")
    if obs is None:
        has = ", ".join(sorted(arrays)) or "none"
        raise DataError(f"{path}: no array 'observations' (has: {has}); {how}")
    if obs.ndim != 2 or obs.shape[0] < 2 or obs.shape[1] != x_dim or not np.issubdtype(obs.dtype, np.number):
        raise DataError(f"{path}: 'observations' has shape {obs.shape} and dtype {obs.dtype}; "
                        f"expected (F, {x_dim}) numbers with F ≥ 2 frames")
    if not np.isfinite(obs).all():
        raise DataError(f"{path}: 'observations' holds NaN or inf; give finite frames")
    states = arrays.get("states", np.full((len(obs), 1), np.nan))
    states = states.reshape(len(obs), -1) if states.size % max(len(obs), 1) == 0 else None
    if states is None:
        raise DataError(f"{path}: 'states' must have one row per frame ({len(obs)})")
    return Demonstration(obs.astype(np.float32), states.astype(np.float64))


class HumanOracle(Oracle):
    """A person demonstrates; the experiment's oracle (``world``) keeps the anchors and the
    figures. Each request goes to ``ask`` (the flow supplies one that waits for a person:
    `flows.human.ask`), which returns the path of the person's file; a file that
    `read_demonstration` refuses is asked for again, with the reason.

    Args:
        world: the experiment's oracle (anchors, `Oracle.measure`); its demonstrator is unused.
        ask: request → path of an .npz (`read_demonstration`).
        x_dim: D of the model's observations.
    """

    def __init__(self, world: Oracle, ask: Callable[[Request], str], x_dim: int):
        self.world, self.ask, self.x_dim = world, ask, x_dim
        self._asked = 0

    def anchor_observations(self) -> np.ndarray:
        return self.world.anchor_observations()

    def measure(self, frames: np.ndarray, shown: Sequence[Demonstration]) -> dict[str, float]:
        return self.world.measure(frames, shown)

    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        """Ask until a file is accepted (``seed`` is unused: a person is not seeded)."""
        reason = ""
        while True:
            request = Request(f"A{i + 1}A{j + 1}", n_frames, self.x_dim, self._asked, reason)
            self._asked += 1
            try:
                return read_demonstration(self.ask(request), self.x_dim)
            except DataError as err:
                reason = str(err)
