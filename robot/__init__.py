"""The robot model room: UR3/UR5/UR10 DH tables, joint limits, forward and inverse kinematics.

One model of the arm for the whole stack (the ik-solver node, the robot driver, the head
tracker's arm mask, the calibrator, the recorder's drawing): :mod:`.model` (DH tables, limits,
the fixed URDF frames), :mod:`.forward`, :mod:`.inverse` (closed form), :mod:`.nearest` (the
solution nearest the current joints), :mod:`.urdf_links` (the URDF's link frames for drawing,
from the same DH model) and :mod:`.description` (where the URDF files lie). The public names
are re-exported here, so ``from tmsbot import robot; robot.forward(q, "ur5")``.
"""

from tmsbot.robot.forward import forward, forward_batch, joint_frames, link_segments
from tmsbot.robot.inverse import inverse, inverse_batch
from tmsbot.robot.model import (
    LINK_OFFSETS_M,
    MODELS,
    REACH_TOL_M,
    WRIST_SINGULAR_TOL,
    RobotModel,
    T_dhflange_tool0,
    T_urdfbase_dhbase,
    get_model,
    wrap_angle,
)
from tmsbot.robot.nearest import nearest, nearest_batch, solve_nearest
from tmsbot.robot.urdf_links import urdf_link_frames

__all__ = [
    "LINK_OFFSETS_M",
    "MODELS",
    "REACH_TOL_M",
    "T_dhflange_tool0",
    "T_urdfbase_dhbase",
    "WRIST_SINGULAR_TOL",
    "RobotModel",
    "forward",
    "forward_batch",
    "get_model",
    "inverse",
    "inverse_batch",
    "joint_frames",
    "link_segments",
    "nearest",
    "nearest_batch",
    "solve_nearest",
    "urdf_link_frames",
    "wrap_angle",
]
