"""Data sets and simulators.

    geoal.data.toy       the illustrative experiment's 2-D data, and `load_npz` for a user's own
"""

from geoal.data.toy import DataError, Dataset, load_npz, make_toy

__all__ = ["Dataset", "DataError", "make_toy", "load_npz"]
