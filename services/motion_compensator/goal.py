"""The compensator's chain of transforms: teaching a target in the head frame and the coil goal.

``T_base_coil = T_base_cam @ T_cam_head @ T_head_coil`` (docs/design.md#frames-and-transforms);
teaching inverts it at the moment of the teach request:
``T_head_coil = inv(T_base_cam @ T_cam_head) @ T_base_coil``.
"""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import (
    check_transform,
    invert,
    quaternion_from_rotation,
    rotation_from_quaternion,
)

__all__ = ["coil_goal", "pose_from_vector", "teach_target", "vector_from_pose"]


def teach_target(T_base_cam: np.ndarray, T_cam_head: np.ndarray, T_base_coil: np.ndarray):
    """The target ``T_head_coil`` (4, 4) that puts the coil at ``T_base_coil`` for this head pose.

    Parameters
    ----------
    T_base_cam, T_cam_head, T_base_coil : (4, 4) array_like
        Calibration, head pose at the teach stamp and coil pose to hold (metres).

    Raises
    ------
    ValueError
        If any input is not a rigid (4, 4) transform.
    """
    T_base_head = check_transform(T_base_cam, "T_base_cam") @ check_transform(
        T_cam_head, "T_cam_head"
    )
    return invert(T_base_head) @ check_transform(T_base_coil, "T_base_coil")


def coil_goal(T_base_cam: np.ndarray, T_cam_head: np.ndarray, T_head_coil: np.ndarray):
    """``T_base_coil`` (4, 4) = ``T_base_cam @ T_cam_head @ T_head_coil`` (metres).

    Raises
    ------
    ValueError
        If any input is not a rigid (4, 4) transform.
    """
    return (
        check_transform(T_base_cam, "T_base_cam")
        @ check_transform(T_cam_head, "T_cam_head")
        @ check_transform(T_head_coil, "T_head_coil")
    )


def pose_from_vector(values: object, name: str = "pose") -> np.ndarray:
    """(4, 4) transform from 7 numbers ``(x, y, z, qx, qy, qz, qw)`` (metres, unit quaternion).

    Raises
    ------
    ValueError
        If there are not 7 finite numbers or the quaternion norm is off 1 by more than 1e-3.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (7,):
        raise ValueError(f"{name} must be 7 numbers (x, y, z, qx, qy, qz, qw), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    norm = np.linalg.norm(v[3:])
    if abs(norm - 1.0) > 1e-3:
        raise ValueError(f"{name} quaternion must have norm 1, got {norm:.6g}")
    T = np.eye(4)
    T[:3, :3] = rotation_from_quaternion(v[3:] / norm)
    T[:3, 3] = v[:3]
    return T


def vector_from_pose(T: np.ndarray) -> tuple[float, ...]:
    """Inverse of :func:`pose_from_vector`: 7 numbers ``(x, y, z, qx, qy, qz, qw)``."""
    T = check_transform(T)
    return tuple(float(x) for x in (*T[:3, 3], *quaternion_from_rotation(T[:3, :3])))
