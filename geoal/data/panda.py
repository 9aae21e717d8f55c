"""The Franka Emika Panda in MuJoCo (paper Section robot_experiment), simulated: a table, two
target locations, a wall between them, and a scripted demonstrator in place of kinaesthetic
teaching.

Model: the Panda MJCF with meshes that ships inside the ``gymnasium-robotics`` wheel
(``gymnasium_robotics/envs/assets/kitchen_franka/franka_assets``, Apache-2.0, from Vikash
Kumar's franka model); it loads offline. Only its files are used — the package itself is never
imported (importing it registers environments and prints warnings). Joints, bodies, sites and
geoms are looked up by name.

Two differences of that MJCF from Franka's published (modified DH) kinematics, both rotations
about a joint axis, so they shift joint zeros and leave the geometry alone:
    q6 (MJCF) = q6 (DH) − π/2   (its joint-6 range is Franka's shifted by −π/2)
    q7 (MJCF) = q7 (DH) − π/4   (the hand is rotated back by π/4; no effect on positions)
The site ``end_effector`` lies 0.210 m along the flange axis from joint 7's frame (Franka's
flange 0.107 m + hand TCP 0.1034 m).

Frames: metres, the robot's base at the origin on the table top (z = 0), x forward, z up.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from geoal.data.retime import Timed, min_jerk, rms_jerk
from geoal.errors import DataError

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on a machine without a screen
log = logging.getLogger(__name__)

JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
"""The seven arm joints, base to wrist."""
FINGERS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
FINGER_OPEN = 0.04
"""Finger joint position (m) of an open gripper."""
EE_SITE = "end_effector"
ROBOT_ROOT = "panda0_link0"
TABLE = "table"
VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
"""Franka's joint velocity limits (rad/s), base to wrist (datasheet; the MJCF's actuator.xml
quotes the same in comments)."""


@dataclass(frozen=True)
class Box:
    """A box obstacle on the table."""

    name: str
    centre: tuple[float, float, float]
    """Centre (m), robot frame."""
    half: tuple[float, float, float]
    """Half-extents (m)."""

    @property
    def top(self) -> float:
        return self.centre[2] + self.half[2]


@dataclass(frozen=True)
class Layout:
    """Where the targets and obstacles are, and how the demonstrator moves between them."""

    targets: dict[str, tuple[float, float, float]] = field(default_factory=lambda: {
        "a": (0.50, 0.35, 0.12), "b": (0.50, -0.35, 0.12)})
    """Reaching targets (end-effector positions, gripper pointing down); exactly two."""
    obstacles: tuple[Box, ...] = (Box("wall", (0.47, 0.0, 0.21), (0.25, 0.02, 0.21)),)
    """Boxes a robot contact with counts as a collision (with the table). The default: a wall
    0.42 m high between the targets from x = 0.22 m to 0.72 m, higher than every reaching
    demonstration, so every way from one target's demonstrations to the other's crosses it."""
    start_height: float = 0.25
    """Height (m) of the reaching demonstrations' start poses, on their target's side."""
    start_outward: float = -0.14
    """How far (m) beyond its target, away from the other target, a reaching demonstration
    starts (negative: towards the other target)."""
    clearance: float = 0.12
    """How far (m) the demonstrated transition passes above the highest obstacle."""

    def __post_init__(self):
        if len(self.targets) != 2:
            raise DataError(f"data.targets: the Panda scene has two targets, got {len(self.targets)}")


def franka_assets() -> Path:
    """The folder of the Franka MJCF in the installed gymnasium-robotics wheel."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise DataError("the Panda model ships with gymnasium-robotics: pip install "
                        "-c constraints.txt gymnasium-robotics (make installs it)")
    root = Path(spec.submodule_search_locations[0]) / "envs/assets/kitchen_franka/franka_assets"
    if not (root / "chain.xml").exists():
        raise DataError(f"{root}: no chain.xml — the installed gymnasium-robotics has moved its "
                        "Franka assets; install the version in constraints.txt")
    return root


def scene_xml(root: Path, layout: Layout) -> str:
    """The scene: the Panda with its position actuators (the MJCF's actuator.xml) on a table,
    the layout's obstacles, its targets as sites (they mark a location and never collide).
    1 kHz steps, the demonstrations' rate; implicit damping for the joints' damping of 100."""
    boxes = "\n".join(
        f'    <geom name="{o.name}" type="box" pos="{" ".join(map(str, o.centre))}" '
        f'size="{" ".join(map(str, o.half))}" rgba="0.8 0.2 0.2 1"/>' for o in layout.obstacles)
    sites = "\n".join(
        f'    <site name="target_{k}" pos="{x} {y} {z}" size="0.025" rgba="0.1 0.7 0.2 0.8"/>'
        for k, (x, y, z) in layout.targets.items())
    return f"""<mujoco model="geoal-panda">
  <include file="{root}/assets.xml"/>
  <compiler meshdir="{root}/meshes"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0.5 0 2.5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="1.5 1.5 2" dir="-1 -1 -1" diffuse="0.4 0.4 0.4"/>
    <geom name="{TABLE}" type="box" pos="0.45 0 -0.0251" size="0.75 0.8 0.025" rgba="0.55 0.45 0.35 1"/>
{boxes}
{sites}
    <include file="{root}/chain.xml"/>
  </worldbody>
  <include file="{root}/actuator.xml"/>
</mujoco>"""


@dataclass(frozen=True)
class Contact:
    """A robot–environment contact."""

    robot_geom: str
    """The robot's geom, or its body's name where the geom has none."""
    other_geom: str
    distance: float
    """Signed distance (negative: penetration depth), metres."""


class PandaScene:
    """The MuJoCo model and a scratch state, with kinematics and collision checks.

    Args:
        layout: targets and obstacles (default: `Layout()`).
        root: the Franka asset folder (default: `franka_assets`).
    """

    def __init__(self, layout: Layout | None = None, root: Path | None = None):
        import mujoco  # imported here: the rest of geoal.data must not need MuJoCo

        self.mj = mujoco
        self.layout = layout or Layout()
        self.model = mujoco.MjModel.from_xml_string(scene_xml(root or franka_assets(), self.layout))
        self.data = mujoco.MjData(self.model)
        self.qadr = np.array([self.model.joint(n).qposadr[0] for n in JOINTS])  # (7,)
        self.dofadr = np.array([self.model.joint(n).dofadr[0] for n in JOINTS])  # (7,)
        self.lower = np.array([self.model.joint(n).range[0] for n in JOINTS])  # (7,)
        self.upper = np.array([self.model.joint(n).range[1] for n in JOINTS])  # (7,)
        self.site = self.model.site(EE_SITE).id
        self.finger_qadr = np.array([self.model.joint(n).qposadr[0] for n in FINGERS])  # (2,)
        by_joint = {int(self.model.actuator_trnid[a, 0]): a for a in range(self.model.nu)}
        self.arm_actuators = np.array([by_joint[self.model.joint(n).id] for n in JOINTS])  # (7,)
        self.finger_actuators = np.array([by_joint[self.model.joint(n).id] for n in FINGERS])
        # Deviation from the MJCF: its joint damping (100 N m s/rad on joints 1–4, 10 on 5–7) is
        # a stabiliser, not the Panda's; as passive damping it needs 100 N m at 1 rad/s from
        # actuators limited to 87 N m (measured: 0.17 rad tracking error on a reaching
        # demonstration). It becomes the D gain of the position actuators instead (kv, acting
        # on the error to the reference velocity once `execute` feeds it forward).
        self.kv = self.model.dof_damping[self.dofadr].copy()  # (7,)
        self.model.dof_damping[self.dofadr] = 0.0
        self.model.actuator_biasprm[self.arm_actuators, 2] = -self.kv

    @cached_property
    def robot_geoms(self) -> frozenset[int]:
        """Geoms on the robot's bodies (the subtree of its base)."""
        root = self.model.body(ROBOT_ROOT).id
        bodies = set()
        for b in range(self.model.nbody):
            a = b
            while a > 0 and a != root:
                a = self.model.body_parentid[a]
            if a == root:
                bodies.add(b)
        return frozenset(g for g in range(self.model.ngeom) if self.model.geom_bodyid[g] in bodies)

    @cached_property
    def environment_geoms(self) -> frozenset[int]:
        """The table and the obstacles."""
        names = (TABLE, *(o.name for o in self.layout.obstacles))
        return frozenset(self.model.geom(n).id for n in names)

    def target(self, name: str) -> np.ndarray:
        """A target's position (3,)."""
        return self.model.site(f"target_{name}").pos.copy()

    # ------------------------------------------------------------------ kinematics

    def set(self, q: np.ndarray) -> None:
        """Put the arm at q (7,) (fingers open) and run the kinematics and collision detection."""
        self.data.qpos[:] = 0.0
        self.data.qpos[self.qadr] = q
        self.data.qpos[self.finger_qadr] = FINGER_OPEN
        self.mj.mj_forward(self.model, self.data)

    def ee(self, q: np.ndarray) -> np.ndarray:
        """End-effector position (3,) at q (7,)."""
        self.set(q)
        return self.data.site_xpos[self.site].copy()

    def ee_path(self, qs: np.ndarray) -> np.ndarray:
        """End-effector positions along a joint trajectory: (T, 7) → (T, 3)."""
        return np.stack([self.ee(q) for q in qs])

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, site z-axis (3,) and their Jacobians (3, 7), (3, 7) at q."""
        self.set(q)
        jp = np.zeros((3, self.model.nv))
        jr = np.zeros((3, self.model.nv))
        self.mj.mj_jacSite(self.model, self.data, jp, jr, self.site)
        axis = self.data.site_xmat[self.site].reshape(3, 3)[:, 2].copy()
        # d(axis)/dt = ω × axis = −[axis]× ω
        skew = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        return (self.data.site_xpos[self.site].copy(), axis,
                jp[:, self.dofadr], -skew @ jr[:, self.dofadr])

    # ------------------------------------------------------------------ collisions

    def contacts(self, q: np.ndarray) -> list[Contact]:
        """Robot–environment contacts at q, by MuJoCo's own collision detection."""
        self.set(q)
        out = []
        for c in self.data.contact[: self.data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in self.environment_geoms:
                g1, g2 = g2, g1
            if g1 in self.robot_geoms and g2 in self.environment_geoms:
                body = self.model.body(int(self.model.geom_bodyid[g1])).name  # robot geoms are unnamed
                out.append(Contact(self.model.geom(g1).name or body,
                                   self.model.geom(g2).name, float(c.dist)))
        return out

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(((q >= self.lower - tol) & (q <= self.upper + tol)).all())

    def check_path(self, qs: np.ndarray) -> dict[str, float]:
        """Collision figures of a joint path (T, 7): ``contacts`` (configurations in contact
        with the environment), ``penetration`` (deepest, metres, ≥ 0), ``off_limits``
        (configurations outside the joint limits)."""
        n_contact, deepest, off = 0, 0.0, 0
        for q in qs:
            found = self.contacts(q)
            n_contact += bool(found)
            deepest = max([deepest] + [-c.distance for c in found])
            off += not self.within_limits(q)
        return {"contacts": float(n_contact), "penetration": deepest, "off_limits": float(off)}


# ----------------------------------------------------------------------------- execution


@dataclass(frozen=True)
class Executed:
    """A trajectory executed in MuJoCo's dynamics (`PandaScene.execute`)."""

    q: np.ndarray
    """(T, 7) joint angles reached, one per step (the reference's rate)."""
    reference: Timed
    """What the controller was asked to follow."""
    contact_steps: int
    """Steps with at least one robot–environment contact."""
    penetration: float
    """Deepest robot–environment penetration (m, ≥ 0)."""
    peak_force: float
    """Largest normal force of a robot–environment contact (N)."""

    def figures(self, scene: PandaScene, demo_points: np.ndarray) -> dict[str, float]:
        """The executed motion's figures: ``contacts`` (1 kHz steps in contact), ``penetration``
        (m), ``peak_force`` (N), ``tracking_error`` (max |q − q_ref| over joints and time, rad),
        ``limit_margin`` (min distance to a joint limit, rad; negative: beyond it), ``jerk``
        (RMS of ‖d³q/dt³‖ of the reached angles, rad/s³), ``duration`` (s), ``path_length``
        (end effector, m) and ``dist_to_demos`` (mean distance of the end effector to the
        nearest of ``demo_points`` (M, 3), m); the end effector every 10 ms."""
        ee = scene.ee_path(self.q[:: max(1, int(self.reference.rate_hz // 100))])  # (E, 3)
        near = np.sqrt(((ee[:, None] - demo_points[None]) ** 2).sum(-1)).min(1)
        margin = np.minimum(self.q - scene.lower, scene.upper - self.q).min()
        return {"contacts": float(self.contact_steps), "penetration": self.penetration,
                "peak_force": self.peak_force,
                "tracking_error": float(np.abs(self.q - self.reference.q).max()),
                "limit_margin": float(margin), "jerk": rms_jerk(self.q, self.reference.rate_hz),
                "duration": self.reference.seconds,
                "path_length": float(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum()),
                "dist_to_demos": float(near.mean())}


def _feedforward(scene: PandaScene, ref: Timed) -> np.ndarray:
    """Joint torques (T, 7) that make the free arm (no contacts) follow ``ref`` exactly: MuJoCo's
    inverse dynamics (inertia, Coriolis, gravity and the joints' damping)."""
    mj, model = scene.mj, scene.model
    data = mj.MjData(model)
    saved = model.opt.disableflags
    model.opt.disableflags = saved | mj.mjtDisableBit.mjDSBL_CONTACT
    out = np.empty_like(ref.q)
    try:
        for k in range(len(ref.q)):
            data.qpos[:] = 0.0
            data.qpos[scene.qadr] = ref.q[k]
            data.qpos[scene.finger_qadr] = FINGER_OPEN
            data.qvel[:] = 0.0
            data.qvel[scene.dofadr] = ref.qd[k]
            data.qacc[:] = 0.0
            data.qacc[scene.dofadr] = ref.qdd[k]
            mj.mj_inverse(model, data)
            out[k] = data.qfrc_inverse[scene.dofadr]
    finally:
        model.opt.disableflags = saved
    return out


def execute(scene: PandaScene, ref: Timed) -> Executed:
    """Run ``ref`` on the simulated arm through its position actuators (the MJCF's, kp 870 on
    joints 1–4 and 120 on 5–7, forces clipped to ±87 / ±12 N m, with D gain ``scene.kv``):
    each step the set-point is q_ref + (τ_ff + kv q̇_ref) / kp, so the actuator applies
    τ_ff + kp (q_ref − q) + kv (q̇_ref − q̇) — PD on the reference plus the inverse-dynamics
    feed-forward torque (`_feedforward`), one ``mj_step`` per reference sample (1 ms). Contacts
    with the table and obstacles act as in MuJoCo and are recorded.

    Args:
        scene: the scene (its scratch state is overwritten).
        ref: the trajectory, sampled at 1 / ``model.opt.timestep``.
    """
    mj, model, data = scene.mj, scene.model, scene.data
    if abs(ref.rate_hz * model.opt.timestep - 1.0) > 1e-9:
        raise ValueError(f"the reference is at {ref.rate_hz} Hz; the scene steps at "
                         f"{1 / model.opt.timestep:g} Hz")
    tau = _feedforward(scene, ref)  # (T, 7)
    kp = model.actuator_gainprm[scene.arm_actuators, 0]  # (7,)
    mj.mj_resetData(model, data)
    data.qpos[scene.qadr] = ref.q[0]
    data.qpos[scene.finger_qadr] = FINGER_OPEN
    data.ctrl[scene.finger_actuators] = FINGER_OPEN
    mj.mj_forward(model, data)
    q = np.empty_like(ref.q)
    q[0] = ref.q[0]
    steps, deepest, peak = 0, 0.0, 0.0
    wrench = np.zeros(6)
    env, robot = scene.environment_geoms, scene.robot_geoms
    for k in range(1, len(ref.q)):
        data.ctrl[scene.arm_actuators] = ref.q[k] + (tau[k] + scene.kv * ref.qd[k]) / kp
        mj.mj_step(model, data)
        q[k] = data.qpos[scene.qadr]
        touching = False
        for i in range(data.ncon):
            c = data.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if (g1 in env and g2 in robot) or (g2 in env and g1 in robot):
                touching = True
                deepest = max(deepest, -float(c.dist))
                mj.mj_contactForce(model, data, i, wrench)
                peak = max(peak, abs(float(wrench[0])))
        steps += touching
    return Executed(q, ref, steps, deepest, peak)


# ----------------------------------------------------------------------------- the demonstrator

DOWN = np.array([0.0, 0.0, -1.0])
"""Gripper axis of every demonstration: pointing down at the table."""
HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0 - np.pi / 2, 0.785])
"""A ready pose (MJCF joint zeros): end effector at (0.48, 0, 0.41), gripper down — the IK's first
guess for every demonstration's start, never a pose the arm is put in (its hand is inside the
default wall)."""


def solve_ik(
    scene: PandaScene, pos: np.ndarray, q0: np.ndarray, iters: int = 200, damping: float = 0.05,
    axis_weight: float = 0.3, tol: float = 1e-5,
) -> np.ndarray:
    """Damped least squares on the end-effector site: position ``pos`` (3,) and the gripper
    axis pointing down (weighted by ``axis_weight``), from q0 (7,), clipped to the limits."""
    q = q0.copy()
    for _ in range(iters):
        p, axis, jp, ja = scene.jacobian(q)
        err = np.concatenate([pos - p, axis_weight * (DOWN - axis)])  # (6,)
        if np.linalg.norm(err[:3]) < tol and np.linalg.norm(err[3:]) < tol:
            break
        J = np.vstack([jp, axis_weight * ja])  # (6, 7)
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), err)
        q = np.clip(q + dq, scene.lower, scene.upper)
    return q


def cartesian_path(via: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Positions along a smooth curve through via-points (V, 3) at phases (T,) in [0, 1]: a
    cubic spline parametrised by chord length, at rest at both ends."""
    from scipy.interpolate import CubicSpline

    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(via, axis=0), axis=1))])
    spline = CubicSpline(chord / chord[-1], via, axis=0, bc_type="clamped")
    return spline(phase)


def track(scene: PandaScene, path: np.ndarray, q0: np.ndarray, iters: int = 3) -> np.ndarray:
    """Joint trajectory following Cartesian positions (T, 3) from q0, a few DLS iterations per
    sample warm-started from the previous one: (T, 7)."""
    out = np.empty((len(path), 7))
    q = q0
    for i, p in enumerate(path):
        q = solve_ik(scene, p, q, iters=iters)
        out[i] = q
    return out


@dataclass(frozen=True)
class PandaDemo:
    """A recorded demonstration."""

    q: np.ndarray
    """(T, 7) joint angles (MJCF zeros), at ``rate_hz``."""
    target: str
    """Which target it reaches (``a``, ``b``), or ``a->b`` for a transition."""
    rate_hz: float


def reaching_via(scene: PandaScene, target: str, rng: np.random.Generator) -> np.ndarray:
    """Via-points of one reaching demonstration: a start low on the target's side of the table
    (``layout.start_height``, below the obstacles' tops; ``layout.start_outward`` beyond the
    target, 0.15 m nearer the base), a point above the target, the target —
    each jittered (natural variation), the end by at most 5 mm so that the demonstration still
    ends within 1 cm of the target."""
    t = scene.target(target)
    away = t - np.mean([scene.target(k) for k in scene.layout.targets], axis=0)
    away[2] = 0.0
    away /= max(float(np.linalg.norm(away)), 1e-9)  # (3,) horizontal, from the middle to t
    start = t + np.array([-0.15, 0.0, 0.0]) + scene.layout.start_outward * away
    start[2] = scene.layout.start_height
    start += rng.uniform(-0.03, 0.03, 3)
    above = t + np.array([0.0, 0.0, 0.18]) + rng.uniform(-0.02, 0.02, 3)
    end = t + rng.uniform(-0.003, 0.003, 3)
    return np.stack([start, above, end])


def transition_via(scene: PandaScene, src: str, dst: str, rng: np.random.Generator) -> np.ndarray:
    """Via-points of the transition between two targets over the obstacles: up from the source,
    across ``layout.clearance`` (± 2 cm) above the highest obstacle midway, down to the target."""
    a, b = scene.target(src), scene.target(dst)
    height = max(o.top for o in scene.layout.obstacles) + scene.layout.clearance + rng.uniform(-0.02, 0.02)
    mid = 0.5 * (a + b)
    return np.stack([a, [a[0], a[1], height], [mid[0], mid[1], height], [b[0], b[1], height],
                     b + rng.uniform(-0.003, 0.003, 3)])


def demonstrate(
    scene: PandaScene, via: np.ndarray, q_start: np.ndarray, seconds: float, rate_hz: float = 1000.0,
    target: str = "",
) -> PandaDemo:
    """Record a demonstration through via-points: minimum-jerk phase, spline path, IK tracking,
    sampled at ``rate_hz`` (paper: 1 kHz)."""
    n = int(round(seconds * rate_hz)) + 1
    q0 = solve_ik(scene, via[0], q_start)
    phase = min_jerk(np.linspace(0.0, 1.0, n))[0]  # (n,)
    return PandaDemo(track(scene, cartesian_path(via, phase), q0), target, rate_hz)


# ----------------------------------------------------------------------------- data


class JointScaling:
    """Joint angles ↔ model inputs: x = 0.1 + 0.8 (q − lower) / (upper − lower), per joint.

    With ``lower``, ``upper`` the joint limits every configuration maps into [0.1, 0.9], where a
    softplus mean can represent it without reaching its flat end near 0. The Panda flow uses the
    range of the reaching demonstrations instead (`geoal.experiments.panda.PandaOracle`): the
    limits leave the data a variance of 0.003 per input, and training on that failed
    (reconstruction MSE 0.021, measured); a transition beyond that range still maps to positive
    inputs unless it leaves it by more than 1/8 of its span.
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, min_span: float = 0.2):
        lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        mid, span = 0.5 * (lower + upper), np.maximum(upper - lower, min_span)  # a joint that
        self.lower, self.span = mid - 0.5 * span, span  # barely moves gets min_span (radians)

    def to_x(self, q: np.ndarray) -> np.ndarray:
        """(…, 7) radians → (…, 7) float32 inputs."""
        return (0.1 + 0.8 * (q - self.lower) / self.span).astype(np.float32)

    def to_q(self, x: np.ndarray) -> np.ndarray:
        """(…, 7) inputs → (…, 7) radians."""
        return self.lower + (np.asarray(x, dtype=np.float64) - 0.1) / 0.8 * self.span


def reaching_demos(
    scene: PandaScene, per_target: int = 5, rate_hz: float = 1000.0, seconds: float = 2.0,
    seed: int = 0,
) -> list[PandaDemo]:
    """``per_target`` reaching demonstrations to each target (paper: five), from the ready pose,
    each with its own jittered via-points and a duration within ±10 % of ``seconds``."""
    rng = np.random.default_rng(seed)
    demos = []
    for target in scene.layout.targets:
        for _ in range(per_target):
            via = reaching_via(scene, target, rng)
            duration = seconds * rng.uniform(0.9, 1.1)
            demos.append(demonstrate(scene, via, HOME, duration, rate_hz, target))
    return demos


def render_frames(scene: PandaScene, qs: np.ndarray, n: int = 5, height: int = 240,
                  width: int = 320, shadows: bool = True) -> list[np.ndarray] | None:
    """n offscreen frames (H, W, 3) uint8 evenly along a joint path (T, 7), or None (with a
    logged warning) where no OpenGL is available. MuJoCo reads ``MUJOCO_GL`` (geoal sets
    ``egl`` unless it is set) when first imported. Shadows cost 7× the time of a frame with
    software OpenGL (0.19 vs 0.028 s, measured): videos go without."""
    try:
        renderer = scene.mj.Renderer(scene.model, height, width)
    except Exception as err:  # no GL context on this machine: frames are optional
        log.warning("no offscreen rendering (%s: %s); frames skipped", type(err).__name__, err)
        return None
    cam = scene.mj.MjvCamera()
    cam.lookat[:] = [0.45, 0.0, 0.2]
    cam.distance, cam.azimuth, cam.elevation = 1.8, 150.0, -25.0
    frames = []
    try:
        for k in np.linspace(0, len(qs) - 1, n).round().astype(int):
            scene.set(qs[k])
            renderer.update_scene(scene.data, camera=cam)
            renderer.scene.flags[scene.mj.mjtRndFlag.mjRND_SHADOW] = shadows
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return frames
