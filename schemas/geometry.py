"""Poses and transforms: metres and unit quaternions (x, y, z, w), validated at decode time."""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field, field_validator

from tmsbot.schemas.base import Header, Message, Vector3

#: A quaternion whose norm is further than this from 1 is rejected, not silently normalised.
QUATERNION_NORM_TOLERANCE = 1e-3


class Pose(Message):
    """A rigid pose: position in metres and orientation as a unit quaternion (x, y, z, w)."""

    position_m: Vector3
    orientation_xyzw: tuple[float, float, float, float]

    @field_validator("orientation_xyzw")
    @classmethod
    def _unit_quaternion(cls, q: tuple[float, float, float, float]):
        if not all(math.isfinite(x) for x in q):
            raise ValueError(f"orientation_xyzw must be finite, got {q}")
        norm = math.sqrt(sum(x * x for x in q))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise ValueError(
                f"orientation_xyzw must be a unit quaternion (norm 1 +- "
                f"{QUATERNION_NORM_TOLERANCE}), got norm {norm:.6g}"
            )
        return tuple(x / norm for x in q)

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Pose:
        """Build from a (4, 4) homogeneous transform (rotation must be orthonormal)."""
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T must be (4, 4), got {T.shape}")
        return cls(
            position_m=tuple(T[:3, 3].tolist()),
            orientation_xyzw=tuple(quaternion_from_rotation(T[:3, :3]).tolist()),
        )

    def to_matrix(self) -> np.ndarray:
        """Return the (4, 4) float64 homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = rotation_from_quaternion(np.asarray(self.orientation_xyzw))
        T[:3, 3] = self.position_m
        return T


class Transform(Message):
    """``T_parent_child``: maps coordinates in ``child_frame`` into ``parent_frame``."""

    header: Header
    parent_frame: str = Field(min_length=1, max_length=64)
    child_frame: str = Field(min_length=1, max_length=64)
    pose: Pose


def check_transform(T: object, name: str = "T") -> np.ndarray:
    """Validate a rigid transform and return it as a (4, 4) float64 array.

    The one check every pure module uses at its edge (``check_transform(T, "T_cam_head")``).

    Raises
    ------
    ValueError
        If ``T`` is not (4, 4), not finite, its rotation is not orthonormal with det +1
        (tolerance 1e-6), or its last row is not (0, 0, 0, 1); the message names ``name``.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite")
    R = T[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError(f"{name} rotation must be orthonormal with det +1")
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-12:
        raise ValueError(f"{name} last row must be (0, 0, 0, 1), got {T[3]}")
    return T


def rotation_from_quaternion(q_xyzw: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (x, y, z, w) -> (3, 3) rotation matrix."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float) / np.linalg.norm(q_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) unit quaternion (x, y, z, w) with w >= 0.

    Raises
    ------
    ValueError
        If R is not (3, 3), not finite, or not orthonormal with det +1 (tolerance 1e-6).
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"R must be (3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError("R must be finite")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError("R must be a rotation (orthonormal, det +1)")
    # Shepperd's method: pick the largest diagonal term for numerical stability.
    trace = np.trace(R)
    if trace > 0:
        s = math.sqrt(trace + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q
