"""Deterministic derived seeds: one user seed, many independent but reproducible streams."""

from __future__ import annotations

import hashlib


def derive_seed(seed: int, *keys: object) -> int:
    """A seed in [0, 2³¹) derived from ``seed`` and a tuple of keys (strings, ints).

    ``derive_seed(s)`` with no keys is ``s`` itself (for s in range), so the first attempt of
    anything uses the user's seed unchanged.
    """
    if not keys and 0 <= seed < 2**31:
        return seed
    blob = repr((seed, *keys)).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:4], "little") & 0x7FFFFFFF


def restart_seed(seed: int, k: int) -> int:
    """The seed of restart ``k`` of a training from ``seed``: ``seed`` itself for the first,
    derived for the rest (``train.restarts`` and ``stream.initial_restarts`` alike, so both
    train the same models and differ only in which they keep)."""
    return seed if k == 0 else derive_seed(seed, "restart", k)
