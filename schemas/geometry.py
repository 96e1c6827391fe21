"""Poses and rigid transforms: the pydantic messages and the one geometry module of tmsbot.

Everything rigid that more than one module needs lives here, as pytransform3d keeps its
``transformations`` and ``rotations`` in one place: validation (:func:`check_transform`,
:func:`check_transforms`), inverse (:func:`invert`), rotation angle, pose error, rotation
vectors and quaternions (for one rotation, or a few, on plain floats: the same results as
``scipy.spatial.transform.Rotation`` to rounding, which does the rest; scipy 1.17 takes ~0.1 ms
to convert one matrix, several times a pose on the hot path). Positions are metres,
angles radians, quaternions (x, y, z, w). ``T_a_b`` maps coordinates in frame b into frame a.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field, field_validator
from scipy.spatial.transform import Rotation

from tmsbot.schemas.base import Header, Message, PositionM

#: A quaternion whose norm is further than this from 1 is rejected, not silently normalised.
QUATERNION_NORM_TOLERANCE = 1e-3

#: Largest |R^T R - I| entry and last-row deviation a rigid transform may have.
RIGID_TOL = 1e-6


class Pose(Message):
    """A rigid pose: position in metres and orientation as a unit quaternion (x, y, z, w)."""

    #: Within ``WORKSPACE_RADIUS_M`` of the frame's origin (schemas/base.py): 1e308 m is no pose.
    position_m: PositionM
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


def rigid_rows(T: object, name: str = "T") -> list[float]:
    """Validate a rigid (4, 4) transform and return its 12 upper entries, row-major.

    Scalar arithmetic on a Python list: several times cheaper than numpy for one matrix, which
    matters where it runs per inverse-kinematics solve.

    Raises
    ------
    ValueError
        If ``T`` is not (4, 4), holds NaN or inf (the message gives the entry), its rotation is
        not orthonormal within :data:`RIGID_TOL` or is a reflection, or its last row is not
        [0, 0, 0, 1]; the message names ``name``.
    """
    A = np.asarray(T, dtype=np.float64)
    if A.shape != (4, 4):
        raise ValueError(f"{name} must be (4, 4), got {A.shape}")
    r = A.ravel().tolist()
    for i, v in enumerate(r):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v} at [{i // 4}, {i % 4}]")
    if max(abs(r[12]), abs(r[13]), abs(r[14]), abs(r[15] - 1.0)) > RIGID_TOL:
        raise ValueError(f"{name} last row must be [0, 0, 0, 1], got {r[12:]}")
    x0, x1, x2, y0, y1, y2, z0, z1, z2 = r[0], r[4], r[8], r[1], r[5], r[9], r[2], r[6], r[10]
    err = max(
        abs(x0 * x0 + x1 * x1 + x2 * x2 - 1.0),
        abs(y0 * y0 + y1 * y1 + y2 * y2 - 1.0),
        abs(z0 * z0 + z1 * z1 + z2 * z2 - 1.0),
        abs(x0 * y0 + x1 * y1 + x2 * y2),
        abs(x0 * z0 + x1 * z1 + x2 * z2),
        abs(y0 * z0 + y1 * z1 + y2 * z2),
    )
    if err > RIGID_TOL:
        raise ValueError(
            f"{name} rotation is not orthonormal: max |R^T R - I| = {err:.3g} > {RIGID_TOL:g}"
        )
    det = x0 * (y1 * z2 - y2 * z1) - x1 * (y0 * z2 - y2 * z0) + x2 * (y0 * z1 - y1 * z0)
    if det < 0.0:
        raise ValueError(f"{name} rotation is a reflection (det = {det:.3g}), not a rotation")
    return r[:12]


def check_transform(T: object, name: str = "T") -> np.ndarray:
    """Validate a rigid transform and return it as a (4, 4) float64 array.

    The one check every pure module uses at its edge (``check_transform(T, "T_cam_head")``).

    Raises
    ------
    ValueError
        As :func:`rigid_rows`: wrong shape, NaN or inf, a rotation that is not orthonormal with
        det +1 (tolerance :data:`RIGID_TOL`), a last row other than (0, 0, 0, 1).
    """
    rigid_rows(T, name)
    return np.asarray(T, dtype=np.float64)


def check_transforms(T: object, name: str = "T") -> np.ndarray:
    """Vectorised :func:`check_transform` for a stack (n, 4, 4); the error names the first bad
    index (``T_base_flange[3] must be finite ...``)."""
    A = np.asarray(T, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be (n, 4, 4), got {A.shape}")
    finite = np.isfinite(A).all(axis=(1, 2))
    x, y, z = A[:, :3, 0], A[:, :3, 1], A[:, :3, 2]
    with np.errstate(invalid="ignore"):
        err = np.maximum.reduce(
            [
                np.abs(np.einsum("ni,ni->n", x, x) - 1.0),
                np.abs(np.einsum("ni,ni->n", y, y) - 1.0),
                np.abs(np.einsum("ni,ni->n", z, z) - 1.0),
                np.abs(np.einsum("ni,ni->n", x, y)),
                np.abs(np.einsum("ni,ni->n", x, z)),
                np.abs(np.einsum("ni,ni->n", y, z)),
            ]
        )
        row = np.abs(A[:, 3, :] - [0.0, 0.0, 0.0, 1.0]).max(axis=1, initial=0.0)
        det = np.einsum("ni,ni->n", x, np.cross(y, z))
        bad = ~finite | (err > RIGID_TOL) | (row > RIGID_TOL) | (det < 0.0)
    if np.any(bad):
        i = int(np.argmax(bad))
        rigid_rows(A[i], f"{name}[{i}]")  # raises with the precise reason
        raise ValueError(f"{name}[{i}] is not a rigid transform")  # pragma: no cover
    return A


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of one rigid (4, 4) transform or a stack (..., 4, 4): ``T_b_a`` from ``T_a_b``.

    Uses R^T and -R^T t, exact for rigid input (no general matrix inverse).
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape == (4, 4):  # one transform: plain matrix products, no einsum set-up
        Rt = T[:3, :3].T
        out = np.zeros((4, 4))
        out[:3, :3] = Rt
        out[:3, 3] = -(Rt @ T[:3, 3])
        out[3, 3] = 1.0
        return out
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform from a (3, 3) rotation and a (3,) translation (metres)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def project_to_so3(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius norm, det +1) to one (3, 3) matrix or a stack (n, 3, 3).

    For matrices that are rotations up to rounding (six printed digits give |R^T R - I| ~1e-6)
    this is the usual repair; it is no substitute for refusing clearly non-rigid input.
    """
    R = np.asarray(R, dtype=np.float64)
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None] if np.ndim(d) else d
    return U @ Vt


def rotation_angle_rad(R: np.ndarray) -> float | np.ndarray:
    """Angle (rad, in [0, pi]) of one (3, 3) rotation (a float) or a stack (..., 3, 3) (array).

    atan2 of the sine and cosine stays accurate near 0, where arccos of the trace loses half the
    digits (1e-8 rad reads as 0 from the trace alone).
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (3, 3):  # one rotation: the same formula on floats, ~10x faster than numpy
        r = R.ravel().tolist()
        a, b, c = r[7] - r[5], r[2] - r[6], r[3] - r[1]
        return math.atan2(0.5 * math.sqrt(a * a + b * b + c * c), 0.5 * (r[0] + r[4] + r[8] - 1.0))
    s = 0.5 * np.linalg.norm(
        np.stack(
            [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
            axis=-1,
        ),
        axis=-1,
    )
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    angle = np.arctan2(s, c)
    return float(angle) if angle.ndim == 0 else angle


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float] | tuple[np.ndarray, ...]:
    """Distance (m) and rotation angle (rad) between two poses of the same frame.

    Parameters
    ----------
    T_a, T_b : (4, 4) or (n, 4, 4)
        ``T_parent_x`` twice (e.g. estimated and true ``T_cam_head``).

    Returns
    -------
    (distance_m, angle_rad)
        ``|t_a - t_b|`` and the angle of ``R_b^T R_a``: floats for single poses, (n,) arrays
        for stacks.
    """
    T_a = np.asarray(T_a, dtype=np.float64)
    T_b = np.asarray(T_b, dtype=np.float64)
    d = np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
    angle = rotation_angle_rad(np.swapaxes(T_b[..., :3, :3], -1, -2) @ T_a[..., :3, :3])
    return (float(d), float(angle)) if np.ndim(d) == 0 else (d, angle)


#: Largest |R R^T - I| entry for which the fast conversions below take a matrix as a rotation
#: as it is. scipy's ``Rotation.from_matrix`` (1.17) projects a matrix onto SO(3) (an SVD) only
#: when it is further from orthogonal than 1e-12; below that both give the same result to
#: rounding, and anything else (further off, non-finite, a reflection) is left to scipy.
_ORTHOGONAL_TOL = 1e-12
#: Rotation angles (rad) above which the rotation vector is left to scipy: near pi the
#: antisymmetric part (2 sin(angle) times the axis) loses the axis.
_LOG_MAX_ANGLE_RAD = 3.0


def _orthonormal_rows(r: list[float]) -> bool:
    """Whether a row-major (3, 3) rotation (9 floats) is orthonormal within
    :data:`_ORTHOGONAL_TOL` with det +1 (False for NaN too)."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2 = r
    tol = _ORTHOGONAL_TOL
    return (
        abs(x0 * x0 + x1 * x1 + x2 * x2 - 1.0) <= tol
        and abs(y0 * y0 + y1 * y1 + y2 * y2 - 1.0) <= tol
        and abs(z0 * z0 + z1 * z1 + z2 * z2 - 1.0) <= tol
        and abs(x0 * y0 + x1 * y1 + x2 * y2) <= tol
        and abs(x0 * z0 + x1 * z1 + x2 * z2) <= tol
        and abs(y0 * z0 + y1 * z1 + y2 * z2) <= tol
        and x0 * (y1 * z2 - y2 * z1) - x1 * (y0 * z2 - y2 * z0) + x2 * (y0 * z1 - y1 * z0) > 0.0
    )


def _log_rows(r: list[float]) -> list[float] | None:
    """Rotation vector (3 floats, rad) of one orthonormal rotation given as 9 row-major floats,
    or None when it is not orthonormal or turns by more than :data:`_LOG_MAX_ANGLE_RAD`.

    ``angle = atan2(|a| / 2, (trace - 1) / 2)`` with ``a`` the axial vector of ``R - R^T``
    (``2 sin(angle)`` times the unit axis), and the rotation vector ``a * angle / |a|``.
    """
    if not _orthonormal_rows(r):
        return None
    a, b, c = r[7] - r[5], r[2] - r[6], r[3] - r[1]
    s = math.sqrt(a * a + b * b + c * c)
    angle = math.atan2(s, r[0] + r[4] + r[8] - 1.0)
    if angle > _LOG_MAX_ANGLE_RAD:
        return None
    k = angle / s if s > 0.0 else 0.5
    return [k * a, k * b, k * c]


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle, rad) of (3, 3) or (n, 3, 3) rotations: (3,) or (n, 3).

    The log map on floats for rotations orthonormal within 1e-12 and turning by at most
    3 rad (the same result as ``Rotation.from_matrix(R).as_rotvec()`` to rounding, ~20x
    faster: scipy took ~0.1 ms for one matrix); anything else goes to scipy.
    """
    A = np.asarray(R, dtype=np.float64)
    if A.shape == (3, 3):
        w = _log_rows(A.ravel().tolist())
        if w is not None:
            return np.array(w)
    elif A.ndim == 3 and A.shape[1:] == (3, 3) and 0 < A.shape[0] <= 16:
        rows = A.reshape(-1, 9).tolist()
        out = [_log_rows(r) for r in rows]
        if None not in out:
            return np.array(out)
    return Rotation.from_matrix(A).as_rotvec()


def _exp_rows(x: float, y: float, z: float) -> list[list[float]]:
    """Rotation matrix (3 rows) of the rotation vector (x, y, z) (rad), Rodrigues' formula
    ``I + A K + B K^2`` with ``A = sin(t) / t``, ``B = (1 - cos t) / t^2`` (as 2 sin^2(t/2) /
    t^2: no cancellation) and their series below 1e-6 rad."""
    tt = x * x + y * y + z * z
    t = math.sqrt(tt)
    if t < 1e-6:
        A, B = 1.0 - tt / 6.0, 0.5 - tt / 24.0
    else:
        A = math.sin(t) / t
        h = math.sin(0.5 * t) / t
        B = 2.0 * h * h
    Bxy, Bxz, Byz = B * x * y, B * x * z, B * y * z
    return [
        [1.0 + B * (x * x - tt), Bxy - A * z, Bxz + A * y],
        [Bxy + A * z, 1.0 + B * (y * y - tt), Byz - A * x],
        [Bxz - A * y, Byz + A * x, 1.0 + B * (z * z - tt)],
    ]


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (3, 3) or (n, 3, 3) from rotation vectors (3,) or (n, 3) in radians.

    One finite vector by Rodrigues' formula on floats (the same matrix as scipy's
    ``Rotation.from_rotvec(w).as_matrix()`` to rounding, ~5x faster); anything else by scipy.
    """
    v = np.asarray(w, dtype=np.float64)
    if v.shape == (3,):
        x, y, z = v.tolist()
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            return np.array(_exp_rows(x, y, z))
    return Rotation.from_rotvec(w).as_matrix()


def rotation_from_quaternion(q_xyzw: np.ndarray) -> np.ndarray:
    """(4,) quaternion (x, y, z, w), normalised here -> (3, 3) rotation matrix.

    One finite, non-zero quaternion on floats (scipy's ``as_matrix`` formula, ~5x faster than
    the scipy call); anything else by scipy (which raises for a zero norm).
    """
    q = np.asarray(q_xyzw, dtype=float)
    if q.shape == (4,):
        x, y, z, w = q.tolist()
        nn = x * x + y * y + z * z + w * w
        if 0.0 < nn < math.inf:
            n = math.sqrt(nn)
            x, y, z, w = x / n, y / n, z / n, w / n
            x2, y2, z2, w2 = x * x, y * y, z * z, w * w
            xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
            return np.array(
                [
                    [x2 - y2 - z2 + w2, 2.0 * (xy - zw), 2.0 * (xz + yw)],
                    [2.0 * (xy + zw), -x2 + y2 - z2 + w2, 2.0 * (yz - xw)],
                    [2.0 * (xz - yw), 2.0 * (yz + xw), -x2 - y2 + z2 + w2],
                ]
            )
    return Rotation.from_quat(q).as_matrix()


def _quaternion_rows(r: list[float]) -> list[float]:
    """Unit quaternion (x, y, z, w) of an orthonormal rotation (9 row-major floats): scipy's
    method (the first largest of m00, m11, m22 and the trace picks the formula), normalised."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = r
    tr = m00 + m11 + m22
    if m00 >= m11 and m00 >= m22 and m00 >= tr:
        q = [1.0 - tr + 2.0 * m00, m10 + m01, m20 + m02, m21 - m12]
    elif m11 >= m22 and m11 >= tr:
        q = [m10 + m01, 1.0 - tr + 2.0 * m11, m21 + m12, m02 - m20]
    elif m22 >= tr:
        q = [m20 + m02, m21 + m12, 1.0 - tr + 2.0 * m22, m10 - m01]
    else:
        q = [m21 - m12, m02 - m20, m10 - m01, 1.0 + tr]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [q[0] / n, q[1] / n, q[2] / n, q[3] / n]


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
    r = R.ravel().tolist()
    if _orthonormal_rows(r):  # the usual case (False for NaN): no scipy call (~0.1 ms)
        q = _quaternion_rows(r)
        return np.array(q if q[3] >= 0 else [-q[0], -q[1], -q[2], -q[3]])
    if not np.all(np.isfinite(R)):
        raise ValueError("R must be finite")
    if np.abs(R @ R.T - np.eye(3)).max() > RIGID_TOL or np.linalg.det(R) < 0:
        raise ValueError("R must be a rotation (orthonormal, det +1)")
    q = Rotation.from_matrix(R).as_quat()
    return q if q[3] >= 0 else -q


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


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera pose ``T_world_cam`` (OpenCV: z forward, y down) at ``eye`` looking at ``target``.

    Parameters
    ----------
    eye, target, up : (3,) array_like
        Metres, world frame; ``up`` maps to image-up (-y).

    Returns
    -------
    (4, 4) ndarray
        ``T_world_cam``: z from ``eye`` toward ``target``, x = z x up, y = z x x.

    Raises
    ------
    ValueError
        If ``eye`` and ``target`` coincide or ``up`` is parallel to the viewing direction.
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("eye and target must differ")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("up must not be parallel to the viewing direction")
    x /= np.linalg.norm(x)
    return make_transform(np.column_stack([x, np.cross(z, x), z]), eye)
