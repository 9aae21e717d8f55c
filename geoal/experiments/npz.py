"""A user's own data, pool-based: an .npz with float arrays ``train``, ``test``, ``pool`` of shape
(N, D) (`geoal.data.load_npz` checks it). ``geoal run CONFIG --set data.path=FILE.npz``."""

from __future__ import annotations

from typing import Literal

from geoal.config import DataSection
from geoal.data import Dataset, load_npz, npz_columns
from geoal.experiments.base import PoolExperiment, register


@register
class Npz(PoolExperiment):
    """Pool-based active learning on a user's arrays."""

    kind = "npz"

    class Data(DataSection):
        """A user's own data: an .npz with float arrays ``train``, ``test``, ``pool`` of shape (N, D)."""

        kind: Literal["npz"] = "npz"
        """Selects a user-supplied .npz file."""
        path: str
        """Path to the .npz file (relative paths are taken from the working directory)."""

    @classmethod
    def observation_dim(cls, data: Data) -> int | None:
        """The columns of the file's ``train`` array (None if it cannot be read)."""
        return npz_columns(data.path, "train")

    def dataset(self) -> Dataset:
        return load_npz(self.cfg.data.path, x_dim=self.cfg.model.x_dim)
