"""Where a pulse landed: poses interpolated to the pulse's time and the error to the plan in
the navigators' terms. Pure: stamped poses in, arrays and a small dataclass out.

Error terms (as Brainsight names them in its sample export, with the coil's +z axis pointing
into the head): ``distance_mm`` coil centre to target centre (*Dist. to Target*);
``target_error_mm`` the target centre's distance from the line along the coil's axis
(*Target Error*); ``angular_error_deg`` the tilt between the coil's and the target's axes
(*Angular Error*); ``twist_error_deg`` the rotation about the axis (*Twist Error*, signed);
``rotation_deg`` the whole rotation between the two frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import (
    quaternion_from_rotation,
    rotation_angle_rad,
    rotation_from_vector,
    rotation_vector,
)


@dataclass(frozen=True)
class NavError:
    distance_mm: float
    target_error_mm: float
    angular_error_deg: float
    twist_error_deg: float
    rotation_deg: float


def navigator_error(T_head_coil: np.ndarray, T_head_target: np.ndarray) -> NavError:
    """The coil's error to its target, both (4, 4) in the same frame (metres).

    Returns
    -------
    NavError
        Millimetres and degrees (see the module docstring for each term).
    """
    p_c, p_t = T_head_coil[:3, 3], T_head_target[:3, 3]
    z_c, z_t = T_head_coil[:3, 2], T_head_target[:3, 2]
    d = p_t - p_c
    off_axis = d - float(d @ z_c) * z_c
    R_rel = T_head_target[:3, :3].T @ T_head_coil[:3, :3]
    qx, qy, qz, qw = quaternion_from_rotation(R_rel)
    # Swing-twist about z: the twist is the rotation left about the axis once the tilt is out.
    twist_rad = 2.0 * math.atan2(qz, qw)
    twist_rad = (twist_rad + math.pi) % (2.0 * math.pi) - math.pi
    cos_tilt = max(-1.0, min(1.0, float(z_c @ z_t)))
    return NavError(
        distance_mm=float(np.linalg.norm(d)) * 1e3,
        target_error_mm=float(np.linalg.norm(off_axis)) * 1e3,
        angular_error_deg=math.degrees(math.acos(cos_tilt)),
        twist_error_deg=math.degrees(twist_rad),
        rotation_deg=math.degrees(rotation_angle_rad(R_rel)),
    )


def interpolate_pose(stamps_ns: np.ndarray, T: np.ndarray, t_ns: int) -> tuple[np.ndarray, int]:
    """The pose at ``t_ns`` from stamped samples: linear in position, geodesic in rotation.

    Parameters
    ----------
    stamps_ns : (n,) int
        Ascending sample stamps, n >= 1.
    T : (n, 4, 4)
        The samples (rigid transforms).
    t_ns : int
        When the pose is wanted.

    Returns
    -------
    (T_at (4, 4), gap_ns)
        ``gap_ns`` is 0 when ``t_ns`` lies between two samples (interpolated); otherwise the
        signed distance to the nearest sample, whose pose is returned (never extrapolated).
    """
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    if stamps_ns.ndim != 1 or stamps_ns.size == 0 or T.shape != (stamps_ns.size, 4, 4):
        raise ValueError(
            f"stamps_ns must be (n,) with n >= 1 and T (n, 4, 4), got {stamps_ns.shape} and "
            f"{T.shape}"
        )
    if t_ns <= stamps_ns[0]:
        return T[0].copy(), int(t_ns - stamps_ns[0])
    if t_ns >= stamps_ns[-1]:
        return T[-1].copy(), int(t_ns - stamps_ns[-1])
    j = int(np.searchsorted(stamps_ns, t_ns, side="right"))
    i = j - 1
    s = (t_ns - stamps_ns[i]) / (stamps_ns[j] - stamps_ns[i])
    out = np.eye(4)
    out[:3, 3] = (1.0 - s) * T[i, :3, 3] + s * T[j, :3, 3]
    w = rotation_vector(T[i, :3, :3].T @ T[j, :3, :3])
    out[:3, :3] = T[i, :3, :3] @ rotation_from_vector(s * w)
    return out, 0
