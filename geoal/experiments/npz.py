"""A user's own data, pool-based: an .npz with float arrays ``train``, ``test``, ``pool`` of shape
(N, D) (`geoal.data.load_npz` checks it). ``geoal run CONFIG --set data.path=FILE.npz``."""

from __future__ import annotations

from typing import Literal

from geoal.data import Dataset, load_npz
from geoal.experiments.base import FileData, PoolExperiment, register


@register
class Npz(PoolExperiment):
    """Pool-based active learning on a user's arrays: trained on ``train``, scored on ``test``,
    acquired from ``pool`` (no region labels, so the test error is reported over all of it)."""

    kind = "npz"

    class Data(FileData):
        """A user's own data: an .npz with float arrays ``train``, ``test``, ``pool`` of shape (N, D)."""

        observations = "train"
        kind: Literal["npz"] = "npz"
        """Selects a user-supplied .npz file."""

    def dataset(self) -> Dataset:
        return load_npz(self.cfg.data.path, x_dim=self.cfg.model.x_dim)
