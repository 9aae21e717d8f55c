"""Executing a joint trajectory in MuJoCo's dynamics: PD control with inverse-dynamics
feed-forward through the Panda's actuators at 1 kHz, contacts measured (`execute`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from geoal.data.panda.scene import FINGER_OPEN, PandaScene
from geoal.data.retime import Timed, rms_jerk

log = logging.getLogger(__name__)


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
