"""Data sets and simulators (numpy, and MuJoCo for the Panda); the experiments that use them
are in `geoal.experiments`.

    geoal.data.dataset   `Dataset` (train / test / pool arrays) and `load_npz` for a user's own
    geoal.data.toy       the illustrative experiment's 2-D data
    geoal.data.pendulum  the image pendulum: renderer, simulator, demonstrator
    geoal.data.panda     the Franka Panda scene in MuJoCo and its scripted demonstrator
"""

from geoal.data.dataset import Dataset, load_npz, npz_columns, read_arrays
from geoal.data.toy import make_toy
from geoal.errors import DataError

__all__ = ["Dataset", "DataError", "make_toy", "load_npz", "npz_columns", "read_arrays"]
