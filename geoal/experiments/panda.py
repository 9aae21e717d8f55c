"""The Franka Panda (paper Section robot_experiment), stream-based, simulated in MuJoCo.

Reaching demonstrations to two targets on either side of a wall (`geoal.data.panda`) train the
model; the anchors are the two reaching end poses; the geodesic between their latents is decoded
to a joint path and played back (collisions, jerk, end-effector path); where MF along it exceeds
τ, the demonstrator shows the transition over the wall.

Metrics per round beyond the loop's (`round_metrics`): the joint-space straight line between the
two end poses measured the same way, with prefix ``naive_``. Figures per round: latent_mf.png;
at the end (`final_figures`): ee_paths.png (before = round 0, after = last round, the naive line,
demonstrations grey) and frames.png (rendered frames of the executed motion before and after;
skipped with a warning where no OpenGL is available).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Literal

import numpy as np

from geoal import plots
from geoal.config import DataSection, PositiveFloat, PositiveInt
from geoal.data.panda import (
    JOINTS,
    TARGETS,
    WALL_CENTRE,
    WALL_HALF,
    JointScaling,
    PandaDemo,
    PandaScene,
    demonstrate,
    reaching_demos,
    render_frames,
    transition_via,
)
from geoal.experiments.base import StreamExperiment, register
from geoal.oracle import Demonstration, Oracle
from geoal.stream import Pair


class PandaOracle(Oracle):
    """The robot's world: anchors are the two reaching end poses (the mean final configuration of
    each target's demonstrations), a demonstration is the transition over the wall, and a
    decoded trajectory is judged by playing it back.

    Args:
        scene: the MuJoCo scene.
        demos: the reaching demonstrations (the training data).
        seconds: duration over which a decoded trajectory is played back (for the jerk).
    """

    def __init__(self, scene: PandaScene, demos: list[PandaDemo], seconds: float = 2.0):
        self.scene = scene
        self.reaching = demos
        shown = np.concatenate([d.q for d in demos])  # (N, 7)
        self.scaling = JointScaling(shown.min(0), shown.max(0))
        self.seconds = seconds
        self.rate_hz = demos[0].rate_hz
        self.names = list(TARGETS)
        self.ends = np.stack([np.mean([d.q[-1] for d in demos if d.target == t], 0)
                              for t in self.names])  # (2, 7)
        self._ee: dict[int, np.ndarray] = {}  # id of a configuration array → its EE points

    def anchor_observations(self) -> np.ndarray:
        return self.scaling.to_x(self.ends)

    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        """The transition from target i's end pose to target j, over the wall, n_frames samples
        at the demonstrator's rate."""
        rng = np.random.default_rng(seed)
        via = transition_via(self.scene, self.names[i], self.names[j], rng)
        demo = demonstrate(self.scene, via, self.ends[i], (n_frames - 1) / self.rate_hz,
                           self.rate_hz, f"{self.names[i]}->{self.names[j]}")
        return Demonstration(self.scaling.to_x(demo.q), demo.q)

    def naive(self, n_frames: int) -> np.ndarray:
        """The joint-space straight line between the two end poses as model inputs (F, 7)."""
        return np.linspace(*self.anchor_observations(), n_frames)

    def _shown_points(self, shown: Sequence[Demonstration]) -> np.ndarray:
        """End-effector positions of every 20th configuration shown (the reaching demonstrations,
        then ``shown``): (M, 3). Cached per configuration array."""
        parts = [d.q for d in self.reaching] + [np.asarray(d.states, dtype=np.float64) for d in shown]
        q = np.concatenate(parts)[::20]
        key = hash((len(q), q.tobytes()))
        if key not in self._ee:
            self._ee[key] = self.scene.ee_path(q)
        return self._ee[key]

    def measure(self, frames: np.ndarray, shown: Sequence[Demonstration] = ()) -> dict[str, float]:
        """Play decoded frames (F, 7) back kinematically: collision figures, ``jerk`` (joint
        space, RMS of d³q/dt³ with the frames spread over ``seconds``, rad/s³), ``path_length``
        (end effector, m), ``dist_to_demos`` (mean distance of the end effector to the nearest
        end-effector position demonstrated so far — the reaching demonstrations and ``shown`` — m)."""
        q = self.scaling.to_q(frames)
        ee = self.scene.ee_path(q)
        dt = self.seconds / (len(q) - 1)
        third = np.diff(q, n=3, axis=0) / dt**3 if len(q) > 3 else np.zeros((1, 7))
        points = self._shown_points(shown)  # (M, 3)
        near = np.sqrt(((ee[:, None] - points[None]) ** 2).sum(-1)).min(1)
        return {**self.scene.check_path(q), "jerk": float(np.sqrt((third**2).sum(1).mean())),
                "path_length": float(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum()),
                "dist_to_demos": float(near.mean())}


@register
class Panda(StreamExperiment):
    """Stream-based active learning on the simulated Panda."""

    kind = "panda"
    x_dim = len(JOINTS)

    class Data(DataSection):
        """The Franka Panda reaching demonstrations."""

        kind: Literal["panda"] = "panda"
        """Selects the MuJoCo Panda scene and its scripted demonstrator."""
        demos_per_target: PositiveInt = 5
        """Reaching demonstrations per target location (the paper shows five)."""
        rate_hz: PositiveFloat = 1000.0
        """Recording rate of the joint angles (paper: 1 kHz)."""
        seed: int = 0
        """Seed of the demonstrator's variation."""

    def x_reason(self) -> str:
        return f"the Panda has {self.x_dim} joints"

    @cached_property
    def scene(self) -> PandaScene:
        return PandaScene()

    @cached_property
    def demos(self) -> list[PandaDemo]:
        """The reaching demonstrations (the initial data)."""
        d = self.cfg.data
        return reaching_demos(self.scene, d.demos_per_target, d.rate_hz, seed=d.seed)

    def make_oracle(self) -> PandaOracle:
        return PandaOracle(self.scene, self.demos)

    def initial_data(self) -> np.ndarray:
        return np.concatenate([self.oracle.scaling.to_x(d.q) for d in self.demos])

    def round_metrics(self, record) -> dict[str, float]:
        """The naive joint interpolation between the end poses, measured against everything
        demonstrated by the end of the round (``naive_<figure>``)."""
        shown = [d.demo for d in (*record.trained_on, *record.recorded)]
        naive = self.oracle.measure(self.oracle.naive(self.cfg.stream.frames), shown)
        return {f"naive_{k}": v for k, v in naive.items()}

    def final_figures(self, store, last_round: int) -> dict:
        """End-effector paths and rendered frames before (round 0) and after (the last round),
        read back from the rounds' files (earlier rounds may have run in an interrupted run)."""
        oracle, scene, cfg = self.oracle, self.scene, self.cfg
        key = f"{Pair(0, 1).name}_frames"  # the one pair, a → b
        paths = {}
        for r in (0, last_round):
            with np.load(store.round_dir(r) / "trajectories.npz") as npz:
                paths[r] = oracle.scaling.to_q(npz[key])
        before, after = "before (round 0)", f"after (round {last_round})"
        naive_q = oracle.scaling.to_q(oracle.naive(cfg.stream.frames))
        figs = {"ee_paths.png": plots.ee_paths(
            [scene.ee_path(d.q[::20]) for d in self.demos],
            {before: scene.ee_path(paths[0]), after: scene.ee_path(paths[last_round]),
             "naive joint interpolation": scene.ee_path(naive_q)},
            colors={before: "tab:orange", after: "tab:blue", "naive joint interpolation": "tab:red"},
            box=(np.array(WALL_CENTRE), np.array(WALL_HALF)),
            targets=np.stack([scene.target("a"), scene.target("b")]),
            title=f"{cfg.name}: end-effector paths")}
        frames = {before: render_frames(scene, paths[0]), after: render_frames(scene, paths[last_round])}
        if all(v is not None for v in frames.values()):
            figs["frames.png"] = plots.image_grid(frames, title=f"{cfg.name}: executed motion a → b")
        return figs
