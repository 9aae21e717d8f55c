"""The illustrative experiment (paper Section toy_experiment): pool-based, on the 2-D toy data of
`geoal.data.toy` — an arc with a gap, two clusters and a sparse transition between them."""

from __future__ import annotations

from typing import Literal

from geoal.config import DataSection, PositiveFloat, PositiveInt
from geoal.data import Dataset, make_toy
from geoal.errors import ConfigError
from geoal.experiments.base import PoolExperiment, register


@register
class Toy(PoolExperiment):
    """The toy comparison of MF against max-entropy and random acquisition."""

    kind = "toy"
    x_dim = 2

    class Data(DataSection):
        """The illustrative experiment's 2-D data set (`geoal.data.toy.make_toy`)."""

        kind: Literal["toy"] = "toy"
        """Selects the generated toy data set."""
        n_train: PositiveInt = 3300
        """Training points (paper: 3.3·10³)."""
        n_test: PositiveInt = 2000
        """Test points (paper: 2·10³), drawn from the same distribution as the pool."""
        n_pool: PositiveInt = 2000
        """Acquisition-pool points (paper: 2·10³)."""
        noise: PositiveFloat = 0.08
        """Standard deviation of the isotropic Gaussian noise around the toy manifolds (not in
        the paper)."""
        seed: int = 0
        """Seed of the data set; fixed across model seeds so that strategies are compared on
        one data set."""

    def dataset(self) -> Dataset:
        d, x_dim = self.cfg.data, self.cfg.model.x_dim
        if x_dim != 2:
            raise ConfigError(f"model.x_dim: the toy data have D = 2, got {x_dim}")
        return make_toy(d.n_train, d.n_test, d.n_pool, d.noise, d.seed)
