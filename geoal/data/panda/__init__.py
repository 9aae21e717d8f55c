"""The Franka Emika Panda in MuJoCo (paper Section robot_experiment), simulated: a table, two
target locations, a wall between them, and a scripted demonstrator in place of kinaesthetic
teaching.

    scene.py         the MJCF scene (`Layout`, `Box`) and `PandaScene`: kinematics, contacts
    control.py       `execute`: a joint trajectory through the actuators' dynamics at 1 kHz
    demonstrator.py  inverse kinematics, via-point paths, minimum-jerk demonstrations
    render.py        offscreen frames

MuJoCo is imported only when a `PandaScene` is made.
"""

from geoal.data.panda.control import Executed, execute
from geoal.data.panda.demonstrator import (
    DOWN,
    HOME,
    JointScaling,
    PandaDemo,
    cartesian_path,
    demonstrate,
    reaching_demos,
    reaching_via,
    solve_ik,
    track,
    transition_via,
)
from geoal.data.panda.render import render_frames
from geoal.data.panda.scene import (
    EE_SITE,
    FINGER_OPEN,
    FINGERS,
    JOINTS,
    ROBOT_ROOT,
    TABLE,
    VELOCITY_LIMITS,
    Box,
    Contact,
    Layout,
    PandaScene,
    franka_assets,
    scene_xml,
)

__all__ = [
    "DOWN", "EE_SITE", "FINGERS", "FINGER_OPEN", "HOME", "JOINTS", "ROBOT_ROOT", "TABLE",
    "VELOCITY_LIMITS", "Box", "Contact", "Executed", "JointScaling", "Layout", "PandaDemo",
    "PandaScene", "cartesian_path", "demonstrate", "execute", "franka_assets", "reaching_demos",
    "reaching_via", "render_frames", "scene_xml", "solve_ik", "track", "transition_via",
]
