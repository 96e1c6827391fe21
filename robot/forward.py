"""Forward kinematics of a UR arm: joint angles -> the flange, every DH frame, the link lines.

Frames as in :mod:`tmsbot.robot.model`: ``T_base_flange`` in the DH base, metres, radians.
"""

from __future__ import annotations

import math

import numpy as np

from tmsbot.robot.model import LINK_OFFSETS_M, RobotModel, check_Q, check_q, get_model
from tmsbot.schemas.geometry import check_transform


def forward(
    q: object, model: str | RobotModel = "ur5", T_flange_tool: object | None = None
) -> np.ndarray:
    """Forward kinematics: joint angles -> pose of the flange (or tool) in the DH base.

    Parameters
    ----------
    q : (6,) array_like of float
        Joint angles (rad).
    model : str or RobotModel
        ``"ur3"``, ``"ur5"``, ``"ur10"`` or a :class:`RobotModel`.
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m). When given the tool pose is returned.

    Returns
    -------
    (4, 4) ndarray
        ``T_base_flange``, or ``T_base_tool = T_base_flange @ T_flange_tool`` (m).

    Raises
    ------
    ValueError
        Unknown model, ``q`` not (6,) or not finite, ``T_flange_tool`` not rigid.
    """
    k = get_model(model)._k
    q1, q2, q3, q4, q5, q6 = check_q(q, "q")
    T = np.array(_forward_rows(q1, q2, q3, q4, q5, q6, k))
    if T_flange_tool is not None:
        T = T @ check_transform(T_flange_tool, "T_flange_tool")
    return T


def joint_frames(q: object, model: str | RobotModel = "ur5") -> np.ndarray:
    """Every DH frame along the arm: ``(7, 4, 4)`` poses in the base, from the base frame
    (index 0) through joints 1-5 to the flange (index 6 = :func:`forward`), metres.

    For geometry near the arm (self-filtering a camera's view, say: the head tracker calls it
    per depth frame); plain numpy, slower than :func:`forward`. The six link transforms are
    built at once and chained in place. Raises ValueError like :func:`forward`.
    """
    m = get_model(model)
    theta = np.array(check_q(q, "q"))
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(m.alpha), np.sin(m.alpha)
    A = np.zeros((6, 4, 4))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = ct, -st * ca, st * sa, m.a * ct
    A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = st, ct * ca, -ct * sa, m.a * st
    A[:, 2, 1], A[:, 2, 2], A[:, 2, 3], A[:, 3, 3] = sa, ca, m.d, 1.0
    frames = np.empty((7, 4, 4))
    frames[0] = np.eye(4)
    for i in range(6):
        np.matmul(frames[i], A[i], out=frames[i + 1])
    return frames


def link_segments(q: object, model: str = "ur5") -> np.ndarray:
    """Centre lines of the arm's links from the shoulder to the flange: ``(6, 2, 3)`` segment
    end points in the base frame (m): upper arm, elbow housing, forearm, wrist 1, wrist 2,
    wrist 3. With a radius (a UR5's links are 45-60 mm thick) they bound the arm, e.g. to
    take it out of a depth camera's view of the head."""
    name = get_model(model).name
    if name not in LINK_OFFSETS_M:
        raise ValueError(f"no link geometry for {name!r}; known: {sorted(LINK_OFFSETS_M)}")
    shoulder, elbow = LINK_OFFSETS_M[name]
    F = joint_frames(q, model)
    o, z2, z3 = F[:, :3, 3], F[2, :3, 2], F[3, :3, 2]
    forearm = shoulder - elbow
    seg = np.empty((6, 2, 3))
    seg[0, 0] = o[1] + shoulder * z2  # upper arm (z1 = z2: parallel axes)
    seg[0, 1] = seg[1, 0] = o[2] + shoulder * z2  # elbow housing
    seg[1, 1] = seg[2, 0] = o[2] + forearm * z2  # forearm
    seg[2, 1] = seg[3, 0] = o[3] + forearm * z3  # wrist 1
    seg[3, 1], seg[4, 0] = o[4], o[4]  # wrist 2
    seg[4, 1], seg[5, 0] = o[5], o[5]  # wrist 3 to the flange
    seg[5, 1] = o[6]
    return seg


def _forward_rows(q1, q2, q3, q4, q5, q6, k) -> list[list[float]]:
    d1, a2, a3, d4, d5, d6 = k[:6]
    c1, s1 = math.cos(q1), math.sin(q1)
    q23 = q2 + q3
    q234 = q23 + q4
    c2, s2 = math.cos(q2), math.sin(q2)
    c23, s23 = math.cos(q23), math.sin(q23)
    c234, s234 = math.cos(q234), math.sin(q234)
    c5, s5 = math.cos(q5), math.sin(q5)
    c6, s6 = math.cos(q6), math.sin(q6)
    # Axes in frame-1 coordinates (u along x1, v along y1 = base z, w along z1); joints 2-4 turn
    # about z1, so frame 4 is Rz(q234) Rx(pi/2) there.
    x5u, x5v, x5w = c5 * c234, c5 * s234, s5
    y5u, y5v = -s234, c234
    x6u, x6v, x6w = c6 * x5u + s6 * y5u, c6 * x5v + s6 * y5v, c6 * x5w
    y6u, y6v, y6w = -s6 * x5u + c6 * y5u, -s6 * x5v + c6 * y5v, -s6 * x5w
    z6u, z6v, z6w = -s5 * c234, -s5 * s234, c5
    pu = a2 * c2 + a3 * c23 + d5 * s234 + d6 * z6u
    pv = d1 + a2 * s2 + a3 * s23 - d5 * c234 + d6 * z6v
    pw = d4 + d6 * z6w
    # Frame 1 -> base: (u, v, w) -> (u c1 + w s1, u s1 - w c1, v).
    return [
        [x6u * c1 + x6w * s1, y6u * c1 + y6w * s1, z6u * c1 + z6w * s1, pu * c1 + pw * s1],
        [x6u * s1 - x6w * c1, y6u * s1 - y6w * c1, z6u * s1 - z6w * c1, pu * s1 - pw * c1],
        [x6v, y6v, z6v, pv],
        [0.0, 0.0, 0.0, 1.0],
    ]


def forward_batch(
    Q: object, model: str | RobotModel = "ur5", T_flange_tool: object | None = None
) -> np.ndarray:
    """Vectorised :func:`forward` for many joint vectors.

    Parameters
    ----------
    Q : (n, 6) array_like of float
        Joint angles (rad).
    model : str or RobotModel
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m).

    Returns
    -------
    (n, 4, 4) ndarray
        ``T_base_flange`` (or ``T_base_tool``) for every row of ``Q`` (m).
    """
    d1, a2, a3, d4, d5, d6 = get_model(model)._k[:6]
    Q = check_Q(Q, "Q")
    n = Q.shape[0]
    q1, q2, q5, q6 = Q[:, 0], Q[:, 1], Q[:, 4], Q[:, 5]
    q23 = q2 + Q[:, 2]
    q234 = q23 + Q[:, 3]
    c1, s1 = np.cos(q1), np.sin(q1)
    c2, s2 = np.cos(q2), np.sin(q2)
    c23, s23 = np.cos(q23), np.sin(q23)
    c234, s234 = np.cos(q234), np.sin(q234)
    c5, s5 = np.cos(q5), np.sin(q5)
    c6, s6 = np.cos(q6), np.sin(q6)
    x5u, x5v = c5 * c234, c5 * s234
    x6u = c6 * x5u - s6 * s234
    x6v = c6 * x5v + s6 * c234
    x6w = c6 * s5
    y6u = -s6 * x5u - c6 * s234
    y6v = -s6 * x5v + c6 * c234
    y6w = -s6 * s5
    z6u, z6v = -s5 * c234, -s5 * s234
    pu = a2 * c2 + a3 * c23 + d5 * s234 + d6 * z6u
    pv = d1 + a2 * s2 + a3 * s23 - d5 * c234 + d6 * z6v
    pw = d4 + d6 * c5
    T = np.empty((n, 4, 4))
    T[:, 0, 0] = x6u * c1 + x6w * s1
    T[:, 0, 1] = y6u * c1 + y6w * s1
    T[:, 0, 2] = z6u * c1 + c5 * s1
    T[:, 0, 3] = pu * c1 + pw * s1
    T[:, 1, 0] = x6u * s1 - x6w * c1
    T[:, 1, 1] = y6u * s1 - y6w * c1
    T[:, 1, 2] = z6u * s1 - c5 * c1
    T[:, 1, 3] = pu * s1 - pw * c1
    T[:, 2, 0] = x6v
    T[:, 2, 1] = y6v
    T[:, 2, 2] = z6v
    T[:, 2, 3] = pv
    T[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
    if T_flange_tool is not None:
        T = T @ check_transform(T_flange_tool, "T_flange_tool")
    return T
