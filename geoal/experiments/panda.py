"""The Franka Panda (paper Section robot_experiment), stream-based, simulated in MuJoCo.

Reaching demonstrations to two targets on either side of a wall, each starting low on its own
side (`geoal.data.panda`), train the model; the anchors are the two reaching end poses; the
geodesic between their latents is decoded to a joint path, re-timed (`geoal.data.retime`) and
executed in MuJoCo's dynamics (`geoal.data.panda.execute`): contacts, forces, tracking, jerk,
end-effector path. Where MF along it exceeds τ, the demonstrator shows the transition over the
wall. A scene the demonstrator cannot serve is refused before training (`check_demonstrations`).

Metrics per round beyond the loop's (`round_metrics`): the joint-space straight line between the
two end poses executed the same way, with prefix ``naive_``. Figures per round: latent_mf.png;
at the end (`final_figures`): ee_paths.png (before = round 0, after = last round, the naive line,
demonstrations grey), frames.png and motion.mp4 (the executed motion before and after; skipped
with a warning where no OpenGL is available).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, field_validator

from geoal import plots
from geoal.config import DataSection, PositiveFloat, PositiveInt, Strict
from geoal.data.panda import (
    JOINTS,
    VELOCITY_LIMITS,
    Box,
    Executed,
    JointScaling,
    Layout,
    PandaDemo,
    PandaScene,
    demonstrate,
    execute,
    reaching_demos,
    render_frames,
    transition_via,
)
from geoal.data.retime import retime
from geoal.errors import ConfigError, DataError
from geoal.experiments.base import StreamExperiment, register
from geoal.oracle import Demonstration, Oracle
from geoal.store import DEMOS, TRAJECTORIES
from geoal.stream import Pair


class PandaOracle(Oracle):
    """The robot's world: anchors are the two reaching end poses (the mean final configuration of
    each target's demonstrations), a demonstration is the transition over the obstacles, and a
    decoded trajectory is judged by executing it (`execute`).

    Args:
        scene: the MuJoCo scene.
        demos: the reaching demonstrations (the training data).
        min_seconds: shortest duration of an executed trajectory (`retime`).
        velocity_fraction: share of Franka's joint velocity limits an executed trajectory uses.
    """

    def __init__(self, scene: PandaScene, demos: list[PandaDemo], min_seconds: float = 2.0,
                 velocity_fraction: float = 0.5):
        self.scene = scene
        self.reaching = demos
        shown = np.concatenate([d.q for d in demos])  # (N, 7)
        self.scaling = JointScaling(shown.min(0), shown.max(0))
        self.min_seconds, self.velocity_fraction = min_seconds, velocity_fraction
        self.rate_hz = demos[0].rate_hz
        self.names = list(scene.layout.targets)
        self.ends = np.stack([np.mean([d.q[-1] for d in demos if d.target == t], 0)
                              for t in self.names])  # (2, 7)
        self._ee: dict[int, np.ndarray] = {}  # hash of a configuration array → its EE points

    def anchor_observations(self) -> np.ndarray:
        return self.scaling.to_x(self.ends)

    def demonstrate(self, i: int, j: int, n_frames: int, seed: int) -> Demonstration:
        """The transition from target i's end pose to target j, over the obstacles, n_frames
        samples at the demonstrator's rate."""
        rng = np.random.default_rng(seed)
        via = transition_via(self.scene, self.names[i], self.names[j], rng)
        demo = demonstrate(self.scene, via, self.ends[i], (n_frames - 1) / self.rate_hz,
                           self.rate_hz, f"{self.names[i]}->{self.names[j]}")
        return Demonstration(self.scaling.to_x(demo.q), demo.q)

    def naive(self, n_frames: int) -> np.ndarray:
        """The joint-space straight line between the two end poses as model inputs (F, 7)."""
        return np.linspace(*self.anchor_observations(), n_frames)

    def shown_points(self, shown: Sequence[Demonstration] = ()) -> np.ndarray:
        """End-effector positions of every 20th configuration shown (the reaching demonstrations,
        then ``shown``): (M, 3). Cached per configuration array."""
        parts = [d.q for d in self.reaching] + [np.asarray(d.states, dtype=np.float64) for d in shown]
        q = np.concatenate(parts)[::20]
        key = hash((len(q), q.tobytes()))
        if key not in self._ee:
            self._ee[key] = self.scene.ee_path(q)
        return self._ee[key]

    def execute(self, frames: np.ndarray) -> Executed:
        """Decoded frames (F, 7) re-timed (`retime`: minimum jerk within ``velocity_fraction``
        of the joint velocity limits, at least ``min_seconds``, at the demonstrations' rate)
        and executed in MuJoCo's dynamics through the arm's actuators."""
        ref = retime(self.scaling.to_q(frames), VELOCITY_LIMITS, self.rate_hz, self.min_seconds,
                     self.velocity_fraction)
        return execute(self.scene, ref)

    def measure(self, frames: np.ndarray, shown: Sequence[Demonstration] = ()) -> dict[str, float]:
        """The executed motion's figures (`Executed.figures`; distances to the end-effector
        positions demonstrated so far — the reaching demonstrations and ``shown``)."""
        return self.execute(frames).figures(self.scene, self.shown_points(shown))


REACH_TOLERANCE = 0.01
"""How close (m) a demonstration must end to its target."""


def _first_contact(scene: PandaScene, q: np.ndarray, rate_hz: float) -> str | None:
    """Where a joint path (T, 7) first touches the environment, as words, or None."""
    for k in range(0, len(q), 10):
        found = scene.contacts(q[k])
        if found:
            c = min(found, key=lambda c: c.distance)
            return (f"touches the {c.other_geom} with {c.robot_geom} "
                    f"({1000 * max(0.0, -c.distance):.0f} mm deep) "
                    f"at {k / rate_hz:.2f} s")
    return None


def check_demonstrations(scene: PandaScene, demos: Sequence[PandaDemo], oracle: PandaOracle,
                         transition_frames: int) -> None:
    """Every reaching demonstration ends within 1 cm of its target and touches nothing, and so
    does one transition between the targets (seed 0) — the demonstrator's promises, checked
    before any training.

    Raises:
        DataError: one line naming the target (or the transition) and why.
    """
    for d in demos:
        where = f"data.targets.{d.target} {tuple(round(float(v), 3) for v in scene.target(d.target))}"
        miss = float(np.linalg.norm(scene.ee(d.q[-1]) - scene.target(d.target)))
        if miss > REACH_TOLERANCE:
            raise DataError(f"{where}: out of the demonstrator's reach — its reaching demonstration "
                            f"ends {100 * miss:.1f} cm from it (it must end within "
                            f"{100 * REACH_TOLERANCE:.0f} cm); move the target towards the robot's "
                            "base (0, 0, 0)")
        if (hit := _first_contact(scene, d.q, d.rate_hz)) is not None:
            raise DataError(f"{where}: its reaching demonstration {hit}; move the target or the "
                            "obstacle (data.obstacles) apart")
    a, b = oracle.names
    demo = oracle.demonstrate(0, 1, transition_frames, seed=0)
    miss = float(np.linalg.norm(scene.ee(demo.states[-1]) - scene.target(b)))
    if miss > REACH_TOLERANCE:
        raise DataError(f"the transition {a} → {b} over the obstacles ends {100 * miss:.1f} cm from "
                        f"data.targets.{b}: out of the demonstrator's reach; lower the obstacles or "
                        "data.clearance")
    if (hit := _first_contact(scene, demo.states, oracle.rate_hz)) is not None:
        raise DataError(f"the transition {a} → {b} over the obstacles {hit}; raise data.clearance "
                        "or move the obstacle")


def motion_video(scene: PandaScene, motions: dict[str, np.ndarray], fps: int = 25) -> bytes:
    """An MP4 (H.264, imageio's ffmpeg) of executed motions side by side, each a joint path
    (T, 7) sampled every 10 ms, played in real time, titled by its key; the shorter holds its
    last pose."""
    import imageio.v3 as iio

    step = max(1, round(100 / fps))  # samples of 10 ms per video frame
    n = max(len(q) for q in motions.values())
    idx = np.arange(0, n, step)
    from PIL import Image, ImageDraw

    columns = []
    for title, q in motions.items():
        q = np.concatenate([q, np.repeat(q[-1:], n - len(q), axis=0)])
        frames = render_frames(scene, q[idx], n=len(idx), height=240, width=320, shadows=False)
        for k, frame in enumerate(frames):  # the title in the top-left corner
            image = Image.fromarray(frame)
            ImageDraw.Draw(image).text((8, 6), title, fill=(255, 255, 255))
            frames[k] = np.asarray(image)
        columns.append(np.stack(frames))  # (V, H, W, 3)
    video = np.concatenate(columns, axis=2)  # (V, H, W·k, 3)
    return iio.imwrite("<bytes>", video, extension=".mp4", fps=fps, codec="libx264",
                       macro_block_size=16)


Point = Annotated[list[float], Field(min_length=3, max_length=3)]
"""(x, y, z) in metres, robot frame: x forward, z up, the table top at z = 0."""


class Obstacle(Strict):
    """A box on the table."""

    name: str
    """The geom's name (unique; not ``table``)."""
    centre: Point
    """Centre (m)."""
    half: Annotated[list[PositiveFloat], Field(min_length=3, max_length=3)]
    """Half-extents (m)."""


_DEFAULT = Layout()


_DEMOS: dict[tuple[str, int], tuple[PandaDemo, ...]] = {}


def _reaching_demos(data: Panda.Data, seed: int) -> tuple[PandaDemo, ...]:
    """`reaching_demos` of a scene config, computed once per process: the pre-run check, the
    data task and the oracle each build the experiment, and the demonstrator's inverse
    kinematics is most of the Panda's set-up (deterministic in ``data`` and ``seed``; the
    arrays are made read-only, as they are shared)."""
    key = (data.model_dump_json(), seed)
    if key not in _DEMOS:
        demos = reaching_demos(PandaScene(data.layout()), data.demos_per_target, data.rate_hz,
                               seed=seed)
        for demo in demos:
            demo.q.setflags(write=False)
        _DEMOS.clear()  # one scene config at a time is what a process runs
        _DEMOS[key] = tuple(demos)
    return _DEMOS[key]


@register
class Panda(StreamExperiment):
    """Stream-based active learning on the simulated Panda."""

    kind = "panda"
    x_dim = len(JOINTS)

    class Data(DataSection):
        """The Franka Panda scene, its reaching demonstrations and how motions are executed."""

        kind: Literal["panda"] = "panda"
        """Selects the MuJoCo Panda scene and its scripted demonstrator."""
        demos_per_target: PositiveInt = 5
        """Reaching demonstrations per target location (the paper shows five)."""
        rate_hz: PositiveFloat = 1000.0
        """Recording rate of the joint angles (paper: 1 kHz); also the control rate."""
        seed: int | None = None
        """Seed of the demonstrator's variation (default: the experiment's ``seed``)."""
        targets: dict[str, Point] = {k: list(v) for k, v in _DEFAULT.targets.items()}
        """The two reaching targets (end-effector positions, m, gripper pointing down)."""
        obstacles: list[Obstacle] = [Obstacle(name=o.name, centre=list(o.centre), half=list(o.half))
                                     for o in _DEFAULT.obstacles]
        """Boxes the arm must not touch (with the table)."""
        start_height: PositiveFloat = _DEFAULT.start_height
        """Height (m) of the reaching demonstrations' start poses, on their target's side."""
        start_outward: float = _DEFAULT.start_outward
        """How far (m) beyond its target, away from the other target, a reaching demonstration
        starts (negative: towards the other target)."""
        clearance: PositiveFloat = _DEFAULT.clearance
        """How far (m) the demonstrated transition passes above the highest obstacle."""
        execute_seconds: PositiveFloat = 2.0
        """Shortest duration (s) of an executed trajectory."""
        velocity_fraction: Annotated[float, Field(gt=0, le=1)] = 0.5
        """Share of Franka's joint velocity limits an executed trajectory may use."""

        @field_validator("targets")
        @classmethod
        def _two_targets(cls, v: dict) -> dict:
            if len(v) != 2:
                raise ValueError(f"data.targets: the Panda scene connects two targets, got "
                                 f"{len(v)} ({', '.join(v) or 'none'}); give both, e.g. "
                                 "--set 'data.targets={a: [0.5, 0.35, 0.12], b: [0.5, -0.35, 0.12]}'")
            return v

        @field_validator("obstacles")
        @classmethod
        def _distinct_names(cls, v: list) -> list:
            names = [o.name for o in v]
            if len(set(names)) != len(names) or "table" in names:
                raise ValueError(f"data.obstacles: names must be distinct and not 'table', got {names}")
            return v

        def layout(self) -> Layout:
            return Layout({k: tuple(v) for k, v in self.targets.items()},
                          tuple(Box(o.name, tuple(o.centre), tuple(o.half)) for o in self.obstacles),
                          self.start_height, self.start_outward, self.clearance)

    def x_reason(self) -> str:
        return f"the Panda has {self.x_dim} joints"

    @cached_property
    def scene(self) -> PandaScene:
        return PandaScene(self.cfg.data.layout())

    @cached_property
    def demos(self) -> list[PandaDemo]:
        """The reaching demonstrations (the initial data)."""
        d = self.cfg.data
        return list(_reaching_demos(d, self.cfg.seed if d.seed is None else d.seed))

    def make_oracle(self) -> PandaOracle:
        d = self.cfg.data
        return PandaOracle(self.scene, self.demos, d.execute_seconds, d.velocity_fraction)

    def check(self) -> None:
        """Beyond the loop's checks, before any training: the scene builds, and every reaching
        demonstration and one transition reach their targets without touching the table or
        an obstacle (`check_demonstrations`); the recording rate is the simulation's."""
        super().check()
        step_hz = 1.0 / self.scene.model.opt.timestep
        if abs(self.cfg.data.rate_hz - step_hz) > 1e-6:
            raise ConfigError(f"data.rate_hz: decoded motions are executed at the rate the "
                              f"demonstrations were recorded, and the scene steps at {step_hz:g} Hz; "
                              f"got {self.cfg.data.rate_hz:g} (set data.rate_hz: {step_hz:g})")
        check_demonstrations(self.scene, self.demos, self.oracle, self.cfg.stream.demo_frames)

    def initial_data(self) -> np.ndarray:
        return np.concatenate([self.oracle.scaling.to_x(d.q) for d in self.demos])

    def round_metrics(self, record) -> dict[str, float]:
        """The naive joint interpolation between the end poses, executed and measured against
        everything demonstrated by the end of the round (``naive_<figure>``)."""
        shown = [d.demo for d in (*record.trained_on, *record.recorded)]
        naive = self.oracle.measure(self.oracle.naive(self.cfg.stream.frames), shown)
        return {f"naive_{k}": v for k, v in naive.items()}

    def final_figures(self, store, last_round: int) -> dict:
        """End-effector paths, rendered frames and a video of the executed motion before
        (round 0) and after (the last round), executed again from the rounds' decoded frames
        (the simulation is deterministic; earlier rounds may have run in an interrupted run)."""
        oracle, scene, cfg = self.oracle, self.scene, self.cfg
        key = f"{Pair(0, 1).name}_frames"  # the one pair, a → b
        runs = {}
        for r in (0, last_round):
            with np.load(store.round_dir(r) / f"{TRAJECTORIES}.npz") as npz:
                runs[r] = oracle.execute(npz[key]).q[::10]  # (T / 10, 7): every 10 ms
        before, after = "before (round 0)", f"after (round {last_round})"
        naive_q = oracle.execute(oracle.naive(cfg.stream.frames)).q[::10]
        shown = store.arrays(DEMOS)  # the requested transitions (None: none were asked)
        requested = []
        if shown is not None:  # one demonstration per (round, index): there is one pair
            for r, k in sorted(set(zip(shown["round"].tolist(), shown["demo"].tolist(), strict=True))):
                q = shown["states"][(shown["round"] == r) & (shown["demo"] == k)]
                requested.append(scene.ee_path(q[::40]))
        figs: dict = {"ee_paths.png": plots.ee_paths(
            [scene.ee_path(d.q[::20]) for d in self.demos],
            {before: scene.ee_path(runs[0]), after: scene.ee_path(runs[last_round]),
             "naive joint interpolation": scene.ee_path(naive_q)},
            colors={before: "tab:orange", after: "tab:blue", "naive joint interpolation": "tab:red"},
            boxes=[(np.array(o.centre), np.array(o.half)) for o in scene.layout.obstacles],
            targets=np.stack([scene.target(n) for n in oracle.names]),
            title=f"{cfg.name}: executed end-effector paths", requested=requested)}
        frames = {before: render_frames(scene, runs[0]), after: render_frames(scene, runs[last_round])}
        if all(v is not None for v in frames.values()):
            figs["frames.png"] = plots.image_grid(frames, title=f"{cfg.name}: executed motion a → b")
            figs["motion.mp4"] = motion_video(scene, {before: runs[0], after: runs[last_round]})
        return figs
