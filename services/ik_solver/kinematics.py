"""Forward and closed-form inverse kinematics of the UR3, UR5 and UR10 arms (standard DH, metres).

Frames
------
``base`` is the DH base of Universal Robots' published tables (the controller's base frame) and
``flange`` is the DH frame 6 (``tool0`` of the controller: z out of the flange face). A tool (the
TMS coil) hangs off the flange by ``T_flange_tool``.

The inverse follows the closed form of Hawkins (2013), "Analytic inverse kinematics for the
Universal Robots UR-5/UR-10 arms": two shoulder branches (q1), two wrist branches (q5) and two
elbow branches (q3), eight solutions at most. Two deliberate departures, both for conditioning:
q5 is ``atan2(+-|z1 x z6|, z1 . z6)`` from the rotation instead of ``acos`` of a position term,
and q1 is ``phi + atan2(d4, +-sqrt(r^2 - d4^2))`` instead of ``acos(d4 / r)``.

Singular poses get a defined answer, never arbitrary angles:

* wrist (``|sin q5| < WRIST_SINGULAR_TOL``): joints 4 and 6 are parallel and only ``q4 + q6``
  (or ``q4 - q6``) is fixed, so q6 is set to ``q6_ref`` (0 by default; :func:`nearest` passes the
  current q6) and the others are solved for it; both wrist branches coincide.
* shoulder (wrist point in the plane of joints 1 and 2, ``r = d4``): the two q1 branches
  coincide; the square root is clamped at 0 when ``r`` is short of ``d4`` by at most
  ``REACH_TOL_M``.
* elbow (arm straight, ``|cos q3| = 1``): the two q3 branches coincide, clamped likewise.

:func:`inverse` returns a merged branch once; :func:`inverse_batch` keeps all eight slots and
marks validity, so slot ``4 * shoulder + 2 * wrist + elbow`` always means the same branch.

URDF frames
-----------
The ROS-industrial ``ur5_robot.urdf`` (example-robot-data) puts ``base_link`` rotated by pi about
z from the DH base, and its ``tool0`` coincides with the DH flange; see :data:`T_urdfbase_dhbase`
and :data:`T_dhflange_tool0` (checked against PyBullet in the tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tmsbot.schemas.geometry import check_transform, check_transforms, invert, rigid_rows

__all__ = [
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
    "nearest",
    "nearest_batch",
    "solve_nearest",
    "wrap_angle",
]

_PI = math.pi
_TWO_PI = 2.0 * math.pi

# Inputs are validated by tmsbot.schemas.geometry (RIGID_TOL = 1e-6 on |R^T R - I|): a solution
# maps back to the rigid transform nearest the input, so for an input that is off by up to that
# much, the round trip is only as good as the input.
#: ``|sin q5|`` below which the wrist is treated as singular (q6 := q6_ref). Rounding a pose this
#: close to the singularity onto it moves the flange by at most ~1e-10 rad and ~1e-11 m.
WRIST_SINGULAR_TOL = 1e-10
#: How far (m) a pose may lie beyond the shoulder or elbow reach and still be clamped onto it
#: rather than declared unreachable. The clamped solution is off the goal by at most this much.
REACH_TOL_M = 1e-10

#: ``base_link`` of the ROS-industrial UR URDFs (``ur*_robot.urdf`` in example-robot-data, and the
#: PyBullet body frame when it is loaded) <- DH base: a rotation by pi about z, no translation
#: (the URDF's ``base_link-base_fixed_joint``; its ``base`` link is the DH base). Valid for the
#: UR3, UR5 and UR10 URDFs alike.
T_urdfbase_dhbase = np.array(
    [
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
T_urdfbase_dhbase.setflags(write=False)

#: DH flange (frame 6) <- URDF ``tool0``: the identity. The URDF's ``wrist_3_link`` is *not* the
#: DH frame 6 (it is rotated by +pi/2 about x and sits d6 short of the flange); ``tool0`` is.
#: Hence ``T_urdfbase_tool0(q) = T_urdfbase_dhbase @ forward(q)`` with the same joint angles.
T_dhflange_tool0 = np.eye(4)
T_dhflange_tool0.setflags(write=False)

# sqrt(r^2 - d4^2) (m) and sin q3 below which the two shoulder (elbow) branches are taken as one:
# the merged solution is off the goal by ~_BRANCH_MERGE^2 / d4 < 1e-13 m, and the branches it
# replaces differ by ~1e-6 rad at most, so inverse() returns no near-duplicates.
_BRANCH_MERGE = 1e-7

_ALPHA_UR = (_PI / 2, 0.0, 0.0, _PI / 2, -_PI / 2, 0.0)


@dataclass(frozen=True, eq=False)
class RobotModel:
    """DH parameters and joint limits of one UR arm (standard DH convention, metres, radians).

    Parameters
    ----------
    name : str
        Model name, e.g. ``"ur5"``.
    d, a, alpha : (6,) array_like of float
        DH offsets along z (m), link lengths along x (m) and twists (rad). The closed-form
        inverse needs the UR structure: ``d2 = d3 = 0``, ``a1 = a4 = a5 = a6 = 0``,
        ``alpha = (pi/2, 0, 0, pi/2, -pi/2, 0)``, ``a2 * a3 != 0``.
    joint_limits_rad : (6, 2) array_like of float
        Lower and upper limit of each joint (rad).

    Raises
    ------
    ValueError
        If a shape is wrong or the parameters are not of the UR structure.
    """

    name: str
    d: np.ndarray
    a: np.ndarray
    alpha: np.ndarray
    joint_limits_rad: np.ndarray
    _k: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for attr, shape in (
            ("d", (6,)),
            ("a", (6,)),
            ("alpha", (6,)),
            ("joint_limits_rad", (6, 2)),
        ):
            arr = np.array(getattr(self, attr), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"RobotModel.{attr} must be {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)) and attr != "joint_limits_rad":
                raise ValueError(f"RobotModel.{attr} must be finite")
            arr.setflags(write=False)
            object.__setattr__(self, attr, arr)
        d, a = self.d, self.a
        if (
            d[1] != 0.0
            or d[2] != 0.0
            or a[0] != 0.0
            or np.any(a[3:] != 0.0)
            or not np.allclose(self.alpha, _ALPHA_UR, atol=1e-12)
            or a[1] * a[2] == 0.0
        ):
            raise ValueError(
                f"RobotModel {self.name!r} is not of the UR structure the closed-form inverse "
                "needs (d2 = d3 = 0, a1 = a4 = a5 = a6 = 0, alpha = (pi/2, 0, 0, pi/2, -pi/2, 0))"
            )
        if np.any(self.joint_limits_rad[:, 0] > self.joint_limits_rad[:, 1]):
            raise ValueError("RobotModel.joint_limits_rad must have lower <= upper on every joint")
        d1, a2, a3, d4, d5, d6 = (float(d[0]), float(a[1]), float(a[2]), float(d[3]),
                                  float(d[4]), float(d[5]))  # fmt: skip
        # Constants of the hot loops: d1, a2, a3, d4, d5, d6, a2^2 + a3^2, 2 a2 a3, d4^2,
        # and the slack on r^2 - d4^2 that REACH_TOL_M allows.
        object.__setattr__(
            self,
            "_k",
            (d1, a2, a3, d4, d5, d6, a2 * a2 + a3 * a3, 2.0 * a2 * a3, d4 * d4,
             2.0 * abs(d4) * REACH_TOL_M, REACH_TOL_M * (abs(a2) + abs(a3)) / abs(a2 * a3)),
        )  # fmt: skip


def _ur(name: str, d1: float, a2: float, a3: float, d4: float, d5: float, d6: float) -> RobotModel:
    lim = np.tile([-_TWO_PI, _TWO_PI], (6, 1))  # every UR joint turns +-360 deg
    return RobotModel(name, [d1, 0, 0, d4, d5, d6], [0, a2, a3, 0, 0, 0], _ALPHA_UR, lim)


#: Universal Robots' published DH parameters ("DH parameters for calculations of kinematics and
#: dynamics", CB-series UR3, UR5, UR10).
MODELS: dict[str, RobotModel] = {
    "ur3": _ur("ur3", 0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819),
    "ur5": _ur("ur5", 0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
    "ur10": _ur("ur10", 0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922),
}


def get_model(model: str | RobotModel) -> RobotModel:
    """Return the :class:`RobotModel` for a name (case-insensitive) or the model itself.

    Raises
    ------
    ValueError
        If the name is not one of :data:`MODELS`.
    """
    if isinstance(model, RobotModel):
        return model
    found = MODELS.get(str(model).lower())
    if found is None:
        raise ValueError(f"unknown robot model {model!r}; known: {', '.join(sorted(MODELS))}")
    return found


def wrap_angle(q: np.ndarray | float) -> np.ndarray:
    """Wrap angles (rad) into (-pi, pi], element-wise."""
    x = np.asarray(q, dtype=np.float64)
    # rint instead of mod: several times faster on large arrays, same result after the fix-up.
    w = np.atleast_1d(x - _TWO_PI * np.rint(x * (1.0 / _TWO_PI)))
    w[w <= -_PI] += _TWO_PI
    w[w > _PI] -= _TWO_PI
    return w.reshape(x.shape)


# --------------------------------------------------------------------------- validation


def _check_q(q: object, name: str) -> list[float]:
    v = np.asarray(q, dtype=np.float64)
    if v.shape != (6,):
        raise ValueError(f"{name} must be (6,), got {v.shape}")
    out = v.tolist()
    for i, x in enumerate(out):
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {x} at [{i}]")
    return out


def _check_Q(Q: object, name: str) -> np.ndarray:
    A = np.asarray(Q, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 6:
        raise ValueError(f"{name} must be (n, 6), got {A.shape}")
    if not np.isfinite(A).all():
        i = int(np.argmax(~np.isfinite(A).all(axis=1)))
        raise ValueError(f"{name} must be finite, got {A[i].tolist()} at [{i}]")
    return A


def _tool_inverse(T_flange_tool: object | None) -> np.ndarray | None:
    if T_flange_tool is None:
        return None
    return invert(check_transform(T_flange_tool, "T_flange_tool"))


# --------------------------------------------------------------------------- forward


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
    q1, q2, q3, q4, q5, q6 = _check_q(q, "q")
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
    theta = np.array(_check_q(q, "q"))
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


#: Lateral offsets (m) of the physical links from the DH chain, along the shoulder-lift and
#: elbow axes: the upper arm sits ``shoulder`` out along joint 2's axis, the forearm
#: ``shoulder - elbow`` (the ur_description URDFs' shoulder and elbow offsets).
LINK_OFFSETS_M: dict[str, tuple[float, float]] = {
    "ur3": (0.1198, 0.0925),
    "ur5": (0.13585, 0.1197),
    "ur10": (0.220941, 0.1719),
}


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
    Q = _check_Q(Q, "Q")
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


# --------------------------------------------------------------------------- inverse


def _ik_rows(r: list[float], k: tuple[float, ...], q6_ref: float) -> list[list[float]]:
    """All closed-form solutions for the 12 upper entries of T_base_flange (scalar, wrapped).

    Plain floats and the math module: for one pose this is several times faster than numpy.
    Every angle comes out of atan2 (in [-pi, pi]) or a sum of at most three, so the wrapping
    below is a single conditional step.
    """
    d1, a2, a3, d4, d5, d6, aa, two_a2a3, d4sq, disc_tol, c3_tol = k
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = r
    # Wrist point (origin of frame 5): z1 . p5 = d4 fixes q1 (Hawkins eq. for theta1).
    p5x, p5y, p5z = px - d6 * r02, py - d6 * r12, pz - d6 * r22 - d1
    disc = p5x * p5x + p5y * p5y - d4sq
    if disc <= 0.0:
        if disc < -disc_tol:
            return []
        disc = 0.0
    phi = math.atan2(p5y, p5x)
    sq = math.sqrt(disc)
    if sq < _BRANCH_MERGE:
        sq = 0.0
    shoulders = (
        (phi + math.atan2(d4, sq), phi + math.atan2(d4, -sq))
        if sq
        else (phi + math.atan2(d4, 0.0),)
    )
    sols: list[list[float]] = []
    for q1 in shoulders:
        c1, s1 = math.cos(q1), math.sin(q1)
        if q1 > _PI:
            q1 -= _TWO_PI
        elif q1 <= -_PI:
            q1 += _TWO_PI
        # z1 in flange coordinates is (s5 c6, -s5 s6, c5).
        xz = s1 * r00 - c1 * r10
        yz = s1 * r01 - c1 * r11
        c5 = s1 * r02 - c1 * r12
        s5abs = math.sqrt(xz * xz + yz * yz)
        if s5abs < WRIST_SINGULAR_TOL:
            wrists = ((0.0, math.cos(q6_ref), math.sin(q6_ref)),)
        else:
            c6, s6 = xz / s5abs, -yz / s5abs
            wrists = ((s5abs, c6, s6), (-s5abs, -c6, -s6))
        for s5, c6, s6 in wrists:
            q5 = math.atan2(s5, c5)
            q6 = math.atan2(s6, c6)
            if q5 == -_PI:
                q5 = _PI
            if q6 == -_PI:
                q6 = _PI
            # x5 = c6 x6 - s6 y6, y5 = s6 x6 + c6 y6, x4 = c5 x5 - s5 z6, o4 = p5 + d5 y5.
            x4x = c5 * (c6 * r00 - s6 * r01) - s5 * r02
            x4y = c5 * (c6 * r10 - s6 * r11) - s5 * r12
            x4z = c5 * (c6 * r20 - s6 * r21) - s5 * r22
            o4x = p5x + d5 * (s6 * r00 + c6 * r01)
            o4y = p5y + d5 * (s6 * r10 + c6 * r11)
            Y = p5z + d5 * (s6 * r20 + c6 * r21)
            X = c1 * o4x + s1 * o4y
            q234 = math.atan2(x4z, c1 * x4x + s1 * x4y)
            c3 = (X * X + Y * Y - aa) / two_a2a3
            if c3 >= 1.0 or c3 <= -1.0:
                if abs(c3) - 1.0 > c3_tol:
                    continue
                c3 = 1.0 if c3 > 0.0 else -1.0
            s3p = math.sqrt(1.0 - c3 * c3)
            if s3p < _BRANCH_MERGE:
                s3p = 0.0
            phi2 = math.atan2(Y, X)
            for s3 in (s3p, -s3p) if s3p else (0.0,):
                q3 = math.atan2(s3, c3)
                q2 = phi2 - math.atan2(a3 * s3, a2 + a3 * c3)
                if q2 > _PI:
                    q2 -= _TWO_PI
                elif q2 <= -_PI:
                    q2 += _TWO_PI
                q4 = q234 - q2 - q3
                if q4 > _PI:
                    q4 -= _TWO_PI
                elif q4 <= -_PI:
                    q4 += _TWO_PI
                sols.append([q1, q2, q3, q4, q5, q6])
    return sols


def _flange_rows(T: object, Tinv_tool: np.ndarray | None, name: str) -> list[float]:
    if Tinv_tool is None:
        return rigid_rows(T, name)
    return (check_transform(T, name) @ Tinv_tool).ravel().tolist()[:12]


def inverse(
    T_base_flange: object,
    model: str | RobotModel = "ur5",
    T_flange_tool: object | None = None,
    q6_ref: float = 0.0,
) -> np.ndarray:
    """Every closed-form inverse-kinematics solution for a flange (or tool) pose.

    Parameters
    ----------
    T_base_flange : (4, 4) array_like
        Goal pose of the flange in the DH base (m); the tool pose ``T_base_tool`` when
        ``T_flange_tool`` is given (then ``T_base_flange = T_base_tool @ inv(T_flange_tool)``).
    model : str or RobotModel
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m).
    q6_ref : float
        q6 (rad) to use at a wrist singularity, where only q4 +- q6 is determined.

    Returns
    -------
    (k, 6) ndarray
        Distinct solutions (rad, each wrapped into (-pi, pi]), ``k <= 8``; (0, 6) when the pose is
        out of reach. Each maps back through :func:`forward` to the goal within ~1e-12.

    Raises
    ------
    ValueError
        Unknown model; a transform not (4, 4), not finite, or not rigid (see
        :func:`check_transform`).
    """
    k = get_model(model)._k
    r = _flange_rows(T_base_flange, _tool_inverse(T_flange_tool), "T_base_flange")
    sols = _ik_rows(r, k, float(q6_ref))
    return np.array(sols, dtype=np.float64).reshape(len(sols), 6)


def inverse_batch(
    T_base_flange: object,
    model: str | RobotModel = "ur5",
    T_flange_tool: object | None = None,
    q6_ref: object = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`inverse`: all eight branch slots for many poses.

    Parameters
    ----------
    T_base_flange : (n, 4, 4) array_like
        Goal flange poses in the DH base (m), or tool poses when ``T_flange_tool`` is given.
    model : str or RobotModel
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m), the same for every goal.
    q6_ref : float or (n,) array_like
        q6 (rad) used at a wrist singularity.

    Returns
    -------
    Q : (n, 8, 6) ndarray
        Solutions (rad, wrapped into (-pi, pi]); slot ``4 * shoulder + 2 * wrist + elbow``. NaN
        where invalid. At a singularity two slots hold the same solution.
    valid : (n, 8) ndarray of bool
        Which slots hold a solution.

    Raises
    ------
    ValueError
        Unknown model, or a transform not (n, 4, 4) / not finite / not rigid (the message names
        the first bad index).
    """
    k = get_model(model)._k
    T = check_transforms(T_base_flange, "T_base_flange")
    return _ik_batch(T, k, _tool_inverse(T_flange_tool), q6_ref)


def _wrap_inplace(x: np.ndarray) -> np.ndarray:
    """Wrap into (-pi, pi] in place: x - 2 pi ceil((x - pi) / 2 pi), no large temporaries."""
    t = x - _PI
    t *= 1.0 / _TWO_PI
    np.ceil(t, out=t)
    t *= -_TWO_PI
    x += t
    x[x <= -_PI] += _TWO_PI  # only rounding at the boundary lands here
    return x


def _ik_batch(
    T: np.ndarray, k: tuple[float, ...], Tinv_tool: np.ndarray | None, q6_ref: object
) -> tuple[np.ndarray, np.ndarray]:
    """The same algebra as :func:`_ik_rows` on arrays: axis order (shoulder, wrist, elbow, n)."""
    d1, a2, a3, d4, d5, d6, aa, two_a2a3, d4sq, disc_tol, c3_tol = k
    if Tinv_tool is not None:
        T = T @ Tinv_tool
    n = T.shape[0]
    r00, r01, r02, px, r10, r11, r12, py, r20, r21, r22, pz = T.reshape(n, 16)[:, :12].T.copy()
    p5x, p5y, p5z = px - d6 * r02, py - d6 * r12, pz - d6 * r22 - d1
    disc = p5x * p5x + p5y * p5y - d4sq
    ok1 = disc >= -disc_tol
    sq = np.sqrt(np.maximum(disc, 0.0))
    sq[sq < _BRANCH_MERGE] = 0.0
    phi = np.arctan2(p5y, p5x)
    a = np.arctan2(d4, sq)
    q1 = np.empty((2, n))
    q1[0] = phi + a
    q1[1] = phi - a + math.copysign(_PI, d4)  # atan2(d4, -sq) = sign(d4) pi - atan2(d4, sq)
    c1, s1 = np.cos(q1), np.sin(q1)

    # Wrist, "+" branch (s5 >= 0) as (2, n); the "-" branch is (-q5, q6 + pi, q234 + pi, -y5).
    xz = s1 * r00 - c1 * r10
    yz = s1 * r01 - c1 * r11
    c5 = s1 * r02 - c1 * r12
    s5 = np.sqrt(xz * xz + yz * yz)
    sing = s5 < WRIST_SINGULAR_TOL
    any_sing = bool(sing.any())
    if any_sing:
        s5[sing] = 1.0
    c6 = xz / s5
    s6 = yz / s5
    np.negative(s6, out=s6)
    if any_sing:
        ref = np.broadcast_to(np.asarray(q6_ref, dtype=np.float64), (n,))
        ref = np.broadcast_to(ref, (2, n))[sing]
        s5[sing] = 0.0
        c6[sing] = np.cos(ref)
        s6[sing] = np.sin(ref)
    q5 = np.arctan2(s5, c5)
    q6 = np.arctan2(s6, c6)
    x4x = c5 * (c6 * r00 - s6 * r01) - s5 * r02
    x4y = c5 * (c6 * r10 - s6 * r11) - s5 * r12
    x4z = c5 * (c6 * r20 - s6 * r21) - s5 * r22
    q234 = np.arctan2(x4z, c1 * x4x + s1 * x4y)
    X0 = c1 * p5x + s1 * p5y
    Xd = d5 * (c1 * (s6 * r00 + c6 * r01) + s1 * (s6 * r10 + c6 * r11))
    Yd = d5 * (s6 * r20 + c6 * r21)
    X = np.empty((2, 2, n))
    Y = np.empty((2, 2, n))
    np.add(X0, Xd, out=X[:, 0])
    np.subtract(X0, Xd, out=X[:, 1])
    np.add(p5z, Yd, out=Y[:, 0])
    np.subtract(p5z, Yd, out=Y[:, 1])

    # Elbow, from the planar two-link problem in frame 1 (2, 2, n).
    c3 = X * X
    c3 += Y * Y
    c3 -= aa
    c3 *= 1.0 / two_a2a3
    ok3 = np.abs(c3) <= 1.0 + c3_tol
    np.clip(c3, -1.0, 1.0, out=c3)
    s3 = c3 * c3
    np.subtract(1.0, s3, out=s3)
    np.sqrt(s3, out=s3)
    s3[s3 < _BRANCH_MERGE] = 0.0
    q3 = np.arctan2(s3, c3)
    phi2 = np.arctan2(Y, X)
    s3 *= a3
    c3 *= a3
    c3 += a2
    beta = np.arctan2(s3, c3)  # atan2(a3 s3, a2 + a3 c3); the "-" elbow negates it

    out = np.empty((6, 2, 2, 2, n))
    out[0] = q1[:, None, None, :]
    np.subtract(phi2, beta, out=out[1, :, :, 0])
    np.add(phi2, beta, out=out[1, :, :, 1])
    out[2, :, :, 0] = q3
    np.negative(q3, out=out[2, :, :, 1])
    out[3, :, 0] = q234[:, None, :]
    out[3, :, 1] = (q234 + _PI)[:, None, :]
    out[3] -= out[1]
    out[3] -= out[2]
    out[4, :, 0] = q5[:, None, :]
    out[4, :, 1] = -q5[:, None, :]
    out[5, :, 0] = q6[:, None, :]
    out[5, :, 1] = (q6 + _PI)[:, None, :]
    valid = np.broadcast_to(ok1 & ok3[:, :, None, :], (2, 2, 2, n)).copy()
    if any_sing:
        # At a wrist singularity both wrist slots hold the q6 = q6_ref solution.
        for i in range(2):
            cols = sing[i]
            out[:, i, 1, :, cols] = out[:, i, 0, :, cols]
            valid[i, 1, :, cols] = valid[i, 0, :, cols]
    _wrap_inplace(out)
    out = out.reshape(6, 8, n)
    valid = valid.reshape(8, n)
    out[:, ~valid] = np.nan
    return np.ascontiguousarray(out.transpose(2, 1, 0)), np.ascontiguousarray(valid.T)


# --------------------------------------------------------------------------- nearest


def _limits_rows(joint_limits: object | None, m: RobotModel) -> list[list[float]]:
    if joint_limits is None:
        return m.joint_limits_rad.tolist()
    L = np.asarray(joint_limits, dtype=np.float64)
    if L.shape != (6, 2):
        raise ValueError(f"joint_limits must be (6, 2), got {L.shape}")
    rows = L.tolist()
    # On floats (NaN is the one value unequal to itself): numpy's checks cost more per solve.
    if any(lo != lo or hi != hi or lo > hi for lo, hi in rows):
        raise ValueError("joint_limits must be [lower, upper] rows with lower <= upper, no NaN")
    return rows


def _weights_list(weights: object | None) -> list[float] | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (6,):
        raise ValueError(f"weights must be (6,), got {w.shape}")
    out = w.tolist()
    if not all(math.isfinite(x) and x >= 0.0 for x in out):
        raise ValueError(f"weights must be finite and >= 0, got {out}")
    return out


def nearest(
    T_base_flange: object,
    q_current: object,
    model: str | RobotModel = "ur5",
    weights: object | None = None,
    joint_limits: object | None = None,
    T_flange_tool: object | None = None,
) -> np.ndarray | None:
    """The inverse-kinematics solution closest to the current joint angles.

    The seed's rule: every solution angle is moved by a whole number of turns to the value
    nearest the current angle (for ``|q_current| <= 2 pi`` this is the choice among 0, +2 pi and
    -2 pi); if that value is outside the joint limits it is moved by whole turns towards the
    range, and the solution is dropped if no such value is inside. Of the rest, the one with the
    least ``sum(weights * |q - q_current|)`` wins (ties: lowest branch slot). At a wrist
    singularity q6 is kept at the current q6.

    Parameters
    ----------
    T_base_flange : (4, 4) array_like
        Goal flange pose in the DH base (m), or tool pose when ``T_flange_tool`` is given.
    q_current : (6,) array_like of float
        Current joint angles (rad), not wrapped.
    model : str or RobotModel
    weights : (6,) array_like of float, optional
        Non-negative per-joint weights of the distance; all ones by default.
    joint_limits : (6, 2) array_like of float, optional
        [lower, upper] per joint (rad); the model's limits (+-2 pi for UR arms) by default. Use
        ``[-inf, inf]`` rows for none.
    T_flange_tool : (4, 4) array_like, optional
        Tool pose in the flange frame (m).

    Returns
    -------
    (6,) ndarray or None
        Joint angles (rad, continuous with ``q_current``, not wrapped), or None when the pose is
        out of reach or every solution violates the limits.

    Raises
    ------
    ValueError
        Bad model, transform, ``q_current``, ``weights`` or ``joint_limits``.
    """
    return solve_nearest(T_base_flange, q_current, model, weights, joint_limits, T_flange_tool)[0]


def solve_nearest(
    T_base_flange: object,
    q_current: object,
    model: str | RobotModel = "ur5",
    weights: object | None = None,
    joint_limits: object | None = None,
    T_flange_tool: object | None = None,
) -> tuple[np.ndarray | None, int]:
    """:func:`nearest`, and how many closed-form solutions the pose has, from one solve.

    Returns
    -------
    (q, n_solutions)
        ``q`` as :func:`nearest` returns it (None: out of reach or every solution outside the
        limits); ``n_solutions`` as ``len(inverse(...))``, 0 when the pose is out of reach.
        The ik-solver answers "unreachable" and "limits" apart without solving twice.

    Raises
    ------
    ValueError
        As :func:`nearest`.
    """
    m = get_model(model)
    cur = _check_q(q_current, "q_current")
    r = _flange_rows(T_base_flange, _tool_inverse(T_flange_tool), "T_base_flange")
    w = _weights_list(weights)
    lim = _limits_rows(joint_limits, m)
    best: list[float] | None = None
    best_cost = math.inf
    solutions = _ik_rows(r, m._k, cur[5])
    joints = tuple(zip(cur, lim, w if w is not None else (1.0,) * 6, strict=True))
    for s in solutions:
        cost = 0.0
        cand = []
        for sj, (c, (lo, hi), wj) in zip(s, joints, strict=True):
            v = sj - c
            # The wrap below (as wrap_angle) adds no turn for |v| < 3 < pi: skip its ceil.
            v = c + v if -3.0 < v < 3.0 else c + v - _TWO_PI * math.ceil((v - _PI) / _TWO_PI)
            if v > hi:
                v -= _TWO_PI * math.ceil((v - hi) / _TWO_PI)
                if v < lo:
                    break
            elif v < lo:
                v += _TWO_PI * math.ceil((lo - v) / _TWO_PI)
                if v > hi:
                    break
            cost += wj * abs(v - c)
            if cost >= best_cost:
                break  # the weights are >= 0: this one can no longer be the least
            cand.append(v)
        else:
            best_cost, best = cost, cand
    return (None if best is None else np.array(best)), len(solutions)


def nearest_batch(
    T_base_flange: object,
    q_current: object,
    model: str | RobotModel = "ur5",
    weights: object | None = None,
    joint_limits: object | None = None,
    T_flange_tool: object | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`nearest` for many goals.

    Parameters
    ----------
    T_base_flange : (n, 4, 4) array_like
        Goal poses (m).
    q_current : (6,) or (n, 6) array_like of float
        Current joint angles (rad), one for all goals or one per goal.
    model, weights, joint_limits, T_flange_tool
        As in :func:`nearest`.

    Returns
    -------
    q : (n, 6) ndarray
        Chosen joint angles (rad); NaN rows where nothing was found.
    found : (n,) ndarray of bool
    """
    m = get_model(model)
    T = check_transforms(T_base_flange, "T_base_flange")
    n = T.shape[0]
    cur = np.asarray(q_current, dtype=np.float64)
    if cur.shape == (6,):
        cur = np.broadcast_to(cur, (n, 6))
    cur = _check_Q(cur, "q_current")
    if cur.shape[0] != n:
        raise ValueError(f"q_current must be (6,) or ({n}, 6), got {cur.shape}")
    w = _weights_list(weights)
    lim = np.asarray(_limits_rows(joint_limits, m))
    Q, valid = _ik_batch(T, m._k, _tool_inverse(T_flange_tool), cur[:, 5])
    c = cur[:, None, :]
    V = _wrap_inplace(Q - c)
    V += c
    lo, hi = lim[:, 0], lim[:, 1]
    over = hi < V
    if over.any():
        V = np.where(over, V - _TWO_PI * np.ceil((V - hi) / _TWO_PI), V)
    under = lo > V
    if under.any():
        V = np.where(under, V + _TWO_PI * np.ceil((lo - V) / _TWO_PI), V)
    inside = np.all((lo <= V) & (hi >= V), axis=2)
    ok = valid & inside
    D = np.abs(V - c)
    cost = D.sum(axis=2) if w is None else D @ np.asarray(w)
    cost = np.where(ok, cost, np.inf)
    i = np.argmin(cost, axis=1)
    found = ok[np.arange(n), i]
    q = np.where(found[:, None], V[np.arange(n), i], np.nan)
    return q, found
