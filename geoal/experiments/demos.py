"""A user's own stream experiment: their demonstrations and the anchors to connect, from an .npz,
with a person as the demonstrator (``stream.oracle: human``).

    data:
      kind: demos
      path: my_demos.npz   # observations (N, D) frames, demo (N,) demonstration id per frame,
                           # anchors (A, D) the observations to connect (A1, A2, …)
    stream:
      oracle: human

Round 0 trains on every frame; geodesics join the anchors (A1→A2, …, and back when
``stream.cyclic``); a pair whose MF exceeds τ asks the person for that movement
(`flows.human`). There is no simulator: the decoded trajectories are judged by their own
smoothness and their distance to what was demonstrated (`DemosWorld.measure`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Literal

import numpy as np

from geoal.data import read_arrays
from geoal.errors import ConfigError, DataError
from geoal.experiments.base import FileData, StreamExperiment, register
from geoal.fit import check_centres
from geoal.oracle import Demonstration, Oracle


def load_demos(path: str) -> dict[str, np.ndarray]:
    """The user's arrays: observations (N, D) float32, demo (N,) int64, anchors (A, D) float32.

    Raises:
        DataError: one line naming what is wrong and how to write the file.
    """
    how = "write it with numpy.savez(path, observations=X, demo=ids, anchors=A)"
    arrays = read_arrays(path, "no such data file; pass an existing .npz with --set data.path=FILE",
                         how)
    missing = [k for k in ("observations", "demo", "anchors") if k not in arrays]
    if missing:
        raise DataError(f"{path}: missing array '{missing[0]}' (has: {', '.join(sorted(arrays)) or 'none'}); "
                        f"the file needs observations (N, D), demo (N,) and anchors (A, D); {how}")
    x, ids, anchors = arrays["observations"], arrays["demo"], arrays["anchors"]
    if x.ndim != 2 or len(x) < 2 or not np.issubdtype(x.dtype, np.number) or not np.isfinite(x).all():
        raise DataError(f"{path}: 'observations' must be finite numbers of shape (N, D), N ≥ 2; "
                        f"got {x.shape} {x.dtype}")
    if ids.shape != (len(x),) or not np.issubdtype(ids.dtype, np.integer):
        raise DataError(f"{path}: 'demo' must hold one integer id per frame ({len(x)}); "
                        f"got {ids.shape} {ids.dtype}")
    if (anchors.ndim != 2 or anchors.shape[1] != x.shape[1] or len(anchors) < 2
            or not np.isfinite(anchors).all()):
        raise DataError(f"{path}: 'anchors' must be (A, {x.shape[1]}) finite, A ≥ 2; got {anchors.shape}")
    return {"observations": x.astype(np.float32), "demo": ids.astype(np.int64),
            "anchors": anchors.astype(np.float32)}


class DemosWorld(Oracle):
    """The anchors of the user's file; no simulator (a person demonstrates: `HumanOracle`).

    Args:
        anchors: (A, D) observations to connect.
        data: (N, D) the user's demonstrated frames.
    """

    def __init__(self, anchors: np.ndarray, data: np.ndarray):
        self.anchors, self.data = anchors, data

    def anchor_observations(self) -> np.ndarray:
        return self.anchors

    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        raise ConfigError("data.kind demos has no simulator to demonstrate with: set "
                          "stream.oracle: human (a person answers each request)")

    def measure(self, frames: np.ndarray, shown: Sequence[Demonstration]) -> dict[str, float]:
        """``max_step``: the largest distance between consecutive decoded frames (smoothness, in
        the data's units); ``dist_to_demos``: the mean distance of a frame to its nearest
        demonstrated frame (the user's data and the demonstrations shown)."""
        seen = np.concatenate([self.data, *(d.observations for d in shown)])  # (M, D)
        nearest = np.sqrt(((frames[:, None, :] - seen[None]) ** 2).sum(-1)).min(1)  # (F,)
        return {"max_step": float(np.linalg.norm(np.diff(frames, axis=0), axis=1).max()),
                "dist_to_demos": float(nearest.mean())}


@register
class Demos(StreamExperiment):
    """Stream-based active learning on a user's demonstrations."""

    kind = "demos"

    class Data(FileData):
        """A user's own demonstrations: an .npz with observations (N, D), demo (N,), anchors (A, D)."""

        observations = "observations"
        kind: Literal["demos"] = "demos"
        """Selects a user-supplied demonstrations file."""

    @cached_property
    def arrays(self) -> dict[str, np.ndarray]:
        return load_demos(self.cfg.data.path)

    @property
    def x_dim(self) -> int:  # the file's D (StreamExperiment.check compares it with the model's)
        return int(self.arrays["observations"].shape[1])

    def x_reason(self) -> str:
        return f"the observations in {self.cfg.data.path} have D = {self.x_dim}"

    def check(self) -> None:
        """The file reads, the model fits it, and a person will demonstrate."""
        super().check()
        check_centres(self.cfg, len(self.arrays["observations"]))
        if self.cfg.stream.oracle != "human":
            raise ConfigError("stream.oracle: data.kind demos has no simulator; set "
                              "stream.oracle: human (a person answers each request)")

    def initial_data(self) -> np.ndarray:
        return self.arrays["observations"]

    def make_oracle(self) -> DemosWorld:
        return DemosWorld(self.arrays["anchors"], self.arrays["observations"])
