"""Atomic file writes: a temporary sibling, flushed to the disk, then renamed into place, so a
crash leaves a file either as it was or complete. Imports nothing of geoal but its errors:
every layer that writes files (the store, the model's checkpoints, the machine's cache) uses it.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import BinaryIO

import numpy as np
import pandas as pd

from geoal.errors import DiskError

_DISK_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)


def atomic_write(path: Path, write: Callable[[BinaryIO], None]) -> Path:
    """Write ``path`` through ``write(handle)`` on a temporary sibling, flushed to the disk
    (``fsync``: a full disk fails here, not after the rename), then renamed into place.

    Raises:
        DiskError: the disk is full or read-only (the temporary file is removed; ``path`` is
            as it was).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as err:
        if err.errno in _DISK_FULL:
            raise DiskError(
                f"{path}: cannot be written ({err.strerror}); free space under {path.parent} "
                "(or make it writable) and rerun the same command: the run continues from its "
                "last complete file") from None
        raise
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_text(path: Path, text: str) -> Path:
    """``text`` (UTF-8) to ``path``, atomically."""
    return atomic_write(path, lambda fh: fh.write(text.encode()))


def write_csv(path: Path, frame: pd.DataFrame) -> Path:
    """A table to ``path`` (no index), atomically."""
    return atomic_write(path, lambda fh: frame.to_csv(fh, index=False))


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> Path:
    """Arrays to an uncompressed .npz, atomically."""
    return atomic_write(path, lambda fh: np.savez(fh, **arrays))
