"""The demonstrator of a stream experiment (numpy only): the stand-in for asking a person."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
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
    def measure(self, frames: np.ndarray, shown: Sequence[Demonstration]) -> dict[str, float]:
        """Figures of decoded frames (F, D) along a trajectory (larger = rougher or worse).

        Args:
            frames: (F, D) decoder means along the trajectory.
            shown: the demonstrations the model has been shown beyond the initial data (for
                figures such as the distance to what was demonstrated).
        """
