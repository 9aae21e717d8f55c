"""The image pendulum (paper Section pendulum_experiment), stream-based: a rod seen only as a
16 × 16 image, trained on two ranges of angles R1 ∪ R2; geodesics between the anchors A1…A4
(paper: 40°, 120°, 200°, 280°) ask for a demonstration where their MF exceeds τ.

Per round (`round_figures`): latent_mf.png (log MF, latents coloured by true angle, the
geodesics, A1…A4), strips.png (decoded frames along each geodesic, the exceeding stretch
outlined), mf_profiles.png (MF along each geodesic with τ). The oracle's figures per pair:
``max_angle_jump`` and ``max_frame_distance`` (`PendulumOracle.measure`); per round
``fold_share`` (`fold_share`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Annotated, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from geoal import plots
from geoal.config import DataSection, PositiveFloat, PositiveInt
from geoal.data.pendulum import (
    SIZE,
    PendulumImages,
    angle_difference,
    demonstrate,
    make_pendulum,
    recover_angle,
    render,
)
from geoal.experiments.base import StreamExperiment, anchor_points, curve_label, register
from geoal.fit import check_centres
from geoal.geometry import log_mf_grid
from geoal.oracle import Demonstration, Oracle


class PendulumOracle(Oracle):
    """The pendulum's world: anchors A1… at given angles, demonstrations by
    `geoal.data.pendulum.demonstrate` (the shorter way round), and smoothness read off decoded
    images.

    Args:
        anchors_deg: anchor angles (paper: 40, 120, 200, 280).
        pixel_noise: noise of the demonstrations (the data set's).
    """

    def __init__(self, anchors_deg: tuple[float, ...], pixel_noise: float = 0.05):
        self.anchors_deg = tuple(float(a) for a in anchors_deg)
        self.pixel_noise = pixel_noise

    def anchor_observations(self) -> np.ndarray:
        """Clean images of the anchors: (A, 256)."""
        return render(np.asarray(self.anchors_deg))

    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        """The movement A_i → A_j, the shorter way round, with the data set's noise."""
        demo = demonstrate(self.anchors_deg[i], self.anchors_deg[j], n_frames,
                           pixel_noise=self.pixel_noise, seed=seed)
        return Demonstration(demo.images, demo.angles[:, None])

    def measure(self, frames: np.ndarray, shown: Sequence[Demonstration] = ()) -> dict[str, float]:
        """``max_angle_jump``: the largest change of the decoded angle (`recover_angle`) between
        consecutive frames, degrees; ``max_frame_distance``: the largest L2 distance between
        consecutive decoded images. Frames (F, 256), F ≥ 2; ``shown`` is not used."""
        angles = recover_angle(frames)
        jumps = np.abs(angle_difference(angles[1:], angles[:-1]))
        steps = np.linalg.norm(np.diff(frames, axis=0), axis=1)
        return {"max_angle_jump": float(jumps.max()), "max_frame_distance": float(steps.max())}


def fold_share(latents: np.ndarray, angles: np.ndarray, k: int = 10, max_diff: float = 10.0,
               chunk: int = 2048) -> float:
    """How much the latent folds: over all training latents, the share of their k nearest
    latent neighbours (Euclidean, self excluded) whose true angle differs by more than
    ``max_diff`` degrees. 0 for a latent in which nearby codes are nearby angles.

    Args:
        latents: (N, d) encoder means; angles: (N,) true angles in degrees; N > k.
    """
    z = torch.as_tensor(latents, dtype=torch.float32)
    far = 0
    for start in range(0, len(z), chunk):
        d = torch.cdist(z[start:start + chunk], z)  # (C, N)
        d[torch.arange(len(d)), torch.arange(start, start + len(d))] = float("inf")
        nn = d.topk(k, largest=False).indices.numpy()  # (C, k)
        diff = np.abs(angle_difference(angles[nn], angles[start:start + len(d), None]))
        far += int((diff > max_diff).sum())
    return far / (len(z) * k)


@register
class Pendulum(StreamExperiment):
    """Stream-based active learning on the image pendulum."""

    kind = "pendulum"
    x_dim = SIZE * SIZE

    class Data(DataSection):
        """The image-pendulum data set and its anchors."""

        kind: Literal["pendulum"] = "pendulum"
        """Selects the pendulum simulator."""
        n_images: PositiveInt = 15000
        """Number of training images T (paper: 15·10³)."""
        ranges_deg: Annotated[
            tuple[Annotated[tuple[float, float], Field(strict=False)], ...], Field(strict=False)
        ] = ((0.0, 150.0), (180.0, 330.0))
        """Half-open angle ranges [a, b) in degrees the images are drawn from (paper: R1, R2)."""
        pixel_noise: PositiveFloat = 0.05
        """Standard deviation of the Gaussian pixel noise (paper: 0.05)."""
        seed: int = 0
        """Seed of the data set."""
        anchors: Annotated[tuple[float, ...], Field(min_length=2, strict=False)] = (
            40.0, 120.0, 200.0, 280.0,
        )
        """The anchor angles A1, A2, … in degrees (paper: 40, 120, 200, 280); a trajectory's
        start and end latents are the encoder means of the anchors' clean images."""

        @model_validator(mode="after")
        def _ranges(self) -> Pendulum.Data:
            if any(a >= b for a, b in self.ranges_deg) or not self.ranges_deg:
                raise ValueError("ranges_deg must be pairs [a, b] with a < b")
            turns = [a % 360 for a in self.anchors]
            if len(set(turns)) != len(turns):
                raise ValueError(f"anchors {list(self.anchors)}: two anchors at one angle (modulo "
                                 "360°) make a trajectory that cannot move; give distinct angles")
            return self

    def x_reason(self) -> str:
        return f"the pendulum images have D = {self.x_dim}"

    def check(self) -> None:
        super().check()
        check_centres(self.cfg, self.cfg.data.n_images)

    @cached_property
    def images(self) -> PendulumImages:
        """The training images with their true angles."""
        d = self.cfg.data
        return make_pendulum(d.n_images, d.ranges_deg, d.pixel_noise, d.seed)

    def initial_data(self) -> np.ndarray:
        return self.images.images

    def make_oracle(self) -> PendulumOracle:
        return PendulumOracle(self.cfg.data.anchors, self.cfg.data.pixel_noise)

    def trained_angles(self, record) -> np.ndarray:
        """(N,) true angles of the round's training data: the images', then the demonstrations'."""
        return np.concatenate([self.images.angles, *(d.demo.states[:, 0] for d in record.trained_on)])

    def round_metrics(self, record) -> dict[str, float]:
        """``fold_share``: `fold_share` of the round's training latents (k = 10, 10°)."""
        return {"fold_share": fold_share(record.fit.latents.numpy(), self.trained_angles(record))}

    def round_figures(self, record) -> dict:
        """The paper's three pendulum figures for one round (module docstring)."""
        cfg, model, z = self.cfg, record.fit.model, record.fit.latents
        angles = self.trained_angles(record)
        trajs = record.trajectories
        tag = f"round {record.round}, τ = {record.fit.tau:.3g}"
        return {
            "latent_mf.png": plots.latent_mf_map(
                log_mf_grid(model.embedding, z), z, curves=[t.geodesic.points.numpy() for t in trajs],
                curve_labels=[curve_label(t) for t in trajs],
                latent_colors=angles, latent_cmap="hsv", latent_label="true angle (°)",
                point_labels=anchor_points(record),
                title=f"{cfg.name}: log MF and geodesics, {tag}"),
            "strips.png": plots.image_strips(
                {t.name: t.frames for t in trajs}, {t.name: t.frame_mf > t.tau for t in trajs},
                title=f"{cfg.name}: decoded geodesics, frames with MF > τ outlined ({tag})"),
            "mf_profiles.png": plots.mf_profile(
                np.stack([t.geodesic.t.numpy() for t in trajs]),
                np.stack([t.geodesic.mf.numpy() for t in trajs]), record.fit.tau,
                labels=[t.name for t in trajs],
                title=f"{cfg.name}: MF along the geodesics, round {record.round}"),
        }
