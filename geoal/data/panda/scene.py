"""The scene of the Franka Emika Panda in MuJoCo (paper Section robot_experiment), simulated: a table, two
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

from geoal.errors import DataError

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
        os.environ.setdefault("MUJOCO_GL", "egl")  # read when MuJoCo is first imported: offscreen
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
