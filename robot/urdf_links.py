"""The URDF's link frames of a UR arm computed from the DH model, to draw the arm's meshes.

Each link of the ROS-industrial ``ur_description`` URDFs is rigid with one DH frame (the body
that joint i turns), so ``T_base_link(q) = joint_frames(q)[i] @ T_frame_link`` with a constant
``T_frame_link`` per link: no second forward kinematics, the URDF's joint chain is not read.
The constants are the links' poses at q = 0, written from the DH parameters and the URDF's
lateral shoulder and elbow offsets (:data:`~tmsbot.robot.model.LINK_OFFSETS_M`). In the DH base
at q = 0 every URDF link frame is ``Rz(pi)`` (the URDF's ``base_link``) times the link's own
rotation, at the positions below (a2, a3 < 0 on UR arms). The tests hold every link against
PyBullet's URDF model.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from tmsbot.robot.forward import joint_frames
from tmsbot.robot.model import LINK_OFFSETS_M, RobotModel, T_urdfbase_dhbase, get_model
from tmsbot.schemas.geometry import invert, make_transform

#: The DH frame (0 = base ... 6 = flange) each URDF link moves with.
URDF_LINK_FRAME: dict[str, int] = {
    "base": 0,
    "base_link": 0,
    "shoulder_link": 1,
    "upper_arm_link": 2,
    "forearm_link": 3,
    "wrist_1_link": 4,
    "wrist_2_link": 5,
    "wrist_3_link": 6,
    "ee_link": 6,
    "tool0": 6,
}


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _links_at_zero(m: RobotModel) -> dict[str, np.ndarray]:
    """``{link: T_base_link}`` (4, 4) at q = 0 in the DH base (m)."""
    d1, a2, a3, d4, d5, d6 = (float(m.d[0]), float(m.a[1]), float(m.a[2]), float(m.d[3]),
                              float(m.d[4]), float(m.d[5]))  # fmt: skip
    shoulder, elbow = LINK_OFFSETS_M[m.name]
    R_base = invert(T_urdfbase_dhbase)[:3, :3]  # the URDF's base_link: Rz(pi) from the DH base
    R_arm = R_base @ _rot("y", math.pi / 2)  # upper arm and forearm: the URDF's +pi/2 about y
    R_wrist = R_base @ _rot("y", math.pi)  # wrists 1-3: a second +pi/2 about y
    wrist_x, flange_y = a2 + a3, -(d4 + d6)
    poses = {
        "base": (np.eye(3), (0.0, 0.0, 0.0)),
        "base_link": (R_base, (0.0, 0.0, 0.0)),
        "shoulder_link": (R_base, (0.0, 0.0, d1)),
        "upper_arm_link": (R_arm, (0.0, -shoulder, d1)),
        "forearm_link": (R_arm, (a2, -(shoulder - elbow), d1)),
        "wrist_1_link": (R_wrist, (wrist_x, -(shoulder - elbow), d1)),
        "wrist_2_link": (R_wrist, (wrist_x, -d4, d1)),
        "wrist_3_link": (R_wrist, (wrist_x, -d4, d1 - d5)),
        "ee_link": (R_wrist @ _rot("z", math.pi / 2), (wrist_x, flange_y, d1 - d5)),
        "tool0": (R_wrist @ _rot("x", -math.pi / 2), (wrist_x, flange_y, d1 - d5)),
    }
    return {link: make_transform(R, np.array(p)) for link, (R, p) in poses.items()}


@functools.cache
def _frame_to_link(name: str) -> dict[str, np.ndarray]:
    m = get_model(name)
    if m.name not in LINK_OFFSETS_M:
        raise ValueError(f"no URDF link geometry for {m.name!r}; known: {sorted(LINK_OFFSETS_M)}")
    F0 = joint_frames(np.zeros(6), m)
    T = {link: invert(F0[URDF_LINK_FRAME[link]]) @ T0 for link, T0 in _links_at_zero(m).items()}
    for value in T.values():
        value.setflags(write=False)
    return T


def urdf_link_frames(q: object, model: str | RobotModel = "ur5") -> dict[str, np.ndarray]:
    """Every URDF link frame of the arm at joint angles ``q``, in the DH base.

    Parameters
    ----------
    q : (6,) array_like of float
        Joint angles (rad), the controller's (the URDF's joints turn by the same angles).
    model : str or RobotModel
        ``"ur3"``, ``"ur5"`` or ``"ur10"`` (a model with URDF link offsets).

    Returns
    -------
    dict of str to (4, 4) ndarray
        ``{link: T_base_link}`` (m) for the links of :data:`URDF_LINK_FRAME`; ``tool0`` is
        :func:`~tmsbot.robot.forward.forward` (the flange).

    Raises
    ------
    ValueError
        Unknown model, no link offsets for it, ``q`` not (6,) or not finite.
    """
    m = get_model(model)
    F = joint_frames(q, m)
    return {link: F[URDF_LINK_FRAME[link]] @ T for link, T in _frame_to_link(m.name).items()}
