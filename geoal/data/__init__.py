"""Data sets and simulators.

    geoal.data.toy       the illustrative experiment's 2-D data, and `load_npz` for a user's own
"""

from geoal.config import ConfigError, ExperimentConfig
from geoal.data.toy import DataError, Dataset, load_npz, make_toy


def load_dataset(cfg: ExperimentConfig) -> Dataset:
    """The data set a config names (toy or a user's .npz), checked against the model.

    Raises:
        ConfigError: the model does not fit the data, or the kind has no loader here.
        DataError: an unusable data file.
    """
    data = cfg.data
    if data.kind == "toy":
        if cfg.model.x_dim != 2:
            raise ConfigError(f"model.x_dim: the toy data have D = 2, got {cfg.model.x_dim}")
        return make_toy(data.n_train, data.n_test, data.n_pool, data.noise, data.seed)
    if data.kind == "npz":
        return load_npz(data.path, x_dim=cfg.model.x_dim)
    raise ConfigError(f"data.kind: '{data.kind}' data are not available to this command")


__all__ = ["Dataset", "DataError", "make_toy", "load_npz", "load_dataset"]
