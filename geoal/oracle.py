"""The demonstrator of a stream experiment (numpy only): the stand-in for asking a person."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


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
    def measure(self, frames: np.ndarray) -> dict[str, float]:
        """Smoothness figures of decoded frames (F, D) along a trajectory (larger = rougher)."""

    def replay(self, demo: Demonstration) -> None:  # noqa: B027 — optional hook, no-op default
        """Take note of a demonstration an earlier, interrupted run recorded (it is not asked
        for again). Oracles that keep what they have shown override this."""
