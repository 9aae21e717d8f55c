"""A pool experiment's data: training, test and pool arrays, and a user's own as an .npz."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoal.errors import DataError


@dataclass(frozen=True)
class Dataset:
    """Training, test and pool arrays, (N, D) float32, with optional region labels (N,) and
    their names (label → name; per-region test errors are reported under those names)."""

    train: np.ndarray
    test: np.ndarray
    pool: np.ndarray
    train_region: np.ndarray | None = None
    test_region: np.ndarray | None = None
    pool_region: np.ndarray | None = None
    region_names: dict[int, str] | None = None

    @property
    def dim(self) -> int:
        """Observation dimension D."""
        return int(self.train.shape[1])

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything as named arrays (a run's data.npz; `from_arrays` inverts it)."""
        out = {"train": self.train, "test": self.test, "pool": self.pool}
        for split in ("train", "test", "pool"):
            if (region := getattr(self, f"{split}_region")) is not None:
                out[f"{split}_region"] = region
        if self.region_names is not None:
            out["region_ids"] = np.array(list(self.region_names), dtype=np.int64)
            out["region_names"] = np.array(list(self.region_names.values()), dtype=np.str_)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Dataset:
        """The data set `arrays` wrote."""
        names = (dict(zip(arrays["region_ids"].tolist(), arrays["region_names"].tolist(), strict=True))
                 if "region_ids" in arrays else None)
        return cls(arrays["train"], arrays["test"], arrays["pool"], arrays.get("train_region"),
                   arrays.get("test_region"), arrays.get("pool_region"), names)


def read_arrays(path: str | Path, missing: str, how: str) -> dict[str, np.ndarray]:
    """Every array of an .npz file (no pickles): the one reader of users' files.

    Args:
        missing: the message's fix when there is no such file.
        how: how to write a readable file (the message's fix when it cannot be read).

    Raises:
        DataError: ``<path>: <missing>``, or ``<path>: not a readable .npz file (…); <how>``.
    """
    if not Path(path).is_file():
        raise DataError(f"{path}: {missing}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except Exception as err:  # noqa: BLE001 — unreadable for whatever reason
        raise DataError(f"{path}: not a readable .npz file ({err.__class__.__name__}); {how}") from None


def npz_columns(path: str | Path, name: str) -> int | None:
    """The columns D of the (N, D) array ``name`` in an .npz, or None if the file or array cannot
    be read as one (`load_npz` then says why)."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            shape = npz[name].shape
    except Exception:  # noqa: BLE001 — any unreadable file: the loader reports it
        return None
    return int(shape[1]) if len(shape) == 2 else None


def load_npz(path: str | Path, x_dim: int | None = None) -> Dataset:
    """A user's own data: an .npz holding float arrays ``train``, ``test``, ``pool`` of shape (N, D).

    Args:
        path: the .npz file.
        x_dim: the model's observation dimension, if it must match.

    Raises:
        DataError: missing or unreadable file, missing array, wrong shape or type, non-finite
            values, mismatched D — one message each, naming the cause and the fix.
    """
    arrays = read_arrays(path, "no such data file; pass an existing .npz with --set data.path=FILE",
                         "write it with numpy.savez(path, train=..., test=..., pool=...)")
    out = {}
    for name in ("train", "test", "pool"):
        if name not in arrays:
            raise DataError(
                f"{path}: missing array '{name}' (has: {', '.join(sorted(arrays)) or 'none'}); "
                "the file needs float arrays train, test and pool of shape (N, D)"
            )
        a = arrays[name]
        if a.ndim != 2 or a.shape[0] == 0 or not np.issubdtype(a.dtype, np.number):
            raise DataError(
                f"{path}: array '{name}' has shape {a.shape} and dtype {a.dtype}; "
                "expected a non-empty numeric (N, D) array"
            )
        if not np.isfinite(a).all():
            bad = int((~np.isfinite(a)).any(1).sum())
            raise DataError(
                f"{path}: array '{name}' has {bad} rows with NaN or inf; remove or impute them"
            )
        out[name] = a.astype(np.float32)
    dims = {k: v.shape[1] for k, v in out.items()}
    if len(set(dims.values())) > 1:
        raise DataError(f"{path}: arrays disagree on D ({dims}); all three need the same columns")
    if x_dim is not None and dims["train"] != x_dim:
        raise DataError(
            f"{path}: the data have D = {dims['train']} columns but model.x_dim = {x_dim}; "
            f"set --set model.x_dim={dims['train']}"
        )
    return Dataset(out["train"], out["test"], out["pool"])
