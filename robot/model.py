"""The UR3, UR5 and UR10 arms: DH tables, joint limits and the fixed URDF frames (metres, radians).

Frames
------
``base`` is the DH base of Universal Robots' published tables (the controller's base frame) and
``flange`` is the DH frame 6 (``tool0`` of the controller: z out of the flange face). A tool (the
TMS coil) hangs off the flange by ``T_flange_tool``.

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

from tmsbot.schemas.geometry import check_transform, invert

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


# ----------------------------------------------- validation (shared by forward, inverse, nearest)


def check_q(q: object, name: str) -> list[float]:
    v = np.asarray(q, dtype=np.float64)
    if v.shape != (6,):
        raise ValueError(f"{name} must be (6,), got {v.shape}")
    out = v.tolist()
    for i, x in enumerate(out):
        if not math.isfinite(x):
            raise ValueError(f"{name} must be finite, got {x} at [{i}]")
    return out


def check_Q(Q: object, name: str) -> np.ndarray:
    A = np.asarray(Q, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 6:
        raise ValueError(f"{name} must be (n, 6), got {A.shape}")
    if not np.isfinite(A).all():
        i = int(np.argmax(~np.isfinite(A).all(axis=1)))
        raise ValueError(f"{name} must be finite, got {A[i].tolist()} at [{i}]")
    return A


def tool_inverse(T_flange_tool: object | None) -> np.ndarray | None:
    if T_flange_tool is None:
        return None
    return invert(check_transform(T_flange_tool, "T_flange_tool"))


#: Lateral offsets (m) of the physical links from the DH chain, along the shoulder-lift and
#: elbow axes: the upper arm sits ``shoulder`` out along joint 2's axis, the forearm
#: ``shoulder - elbow`` (the ur_description URDFs' shoulder and elbow offsets).
LINK_OFFSETS_M: dict[str, tuple[float, float]] = {
    "ur3": (0.1198, 0.0925),
    "ur5": (0.13585, 0.1197),
    "ur10": (0.220941, 0.1719),
}
