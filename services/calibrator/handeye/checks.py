"""Checks of hand-eye input: near-rigid stacks projected onto SE(3), the pose set's rotation
spread, and whether M and N can be the two sides of ``M_i X = Y N_i`` at all (relative rotation
angles and axes)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import (
    RIGID_TOL,
    check_transforms,
    project_to_so3,
    rotation_vector,
)

#: Largest |R^T R - I| entry (and bottom-row deviation) still taken as a rounded rotation and
#: projected onto SO(3). Six printed digits give ~1e-6, four ~1e-4; a scaled or sheared matrix,
#: a wrong matrix layout or a reflection is far beyond it and is refused.
NEAR_RIGID_TOL = 1e-3


# ---------------------------------------------------------------------------------------------
# input: near-rigid stacks
# ---------------------------------------------------------------------------------------------


def project_near_rigid(T: np.ndarray, name: str) -> tuple[np.ndarray, float]:
    """Project a stack of near-rigid transforms onto SE(3); refuse clearly non-rigid ones.

    Parameters
    ----------
    T : (n, 4, 4) array
    name : str
        Used in the error messages, e.g. ``"M (T_base_flange)"``.

    Returns
    -------
    T_rigid : (n, 4, 4) float64
        Rotation blocks replaced by their nearest rotation (:func:`project_to_so3`), bottom row
        exactly [0, 0, 0, 1]; translations unchanged.
    max_deviation : float
        Largest |R^T R - I| entry or bottom-row deviation over the stack before projection.

    Raises
    ------
    ValueError
        Wrong shape, NaN or inf, or a pose whose deviation exceeds :data:`NEAR_RIGID_TOL` or whose
        rotation is a reflection (det < 0); the message names the poses and the figures.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be (n, 4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        bad = np.unique(np.nonzero(~np.isfinite(T))[0])
        raise ValueError(f"{name} has NaN or inf entries (poses {bad.tolist()[:10]})")
    R = T[:, :3, :3]
    bottom = np.abs(T[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1, initial=0.0)
    ortho = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2), initial=0.0)
    det = np.linalg.det(R) if len(R) else np.zeros(0)
    bad = np.nonzero((bottom > NEAR_RIGID_TOL) | (ortho > NEAR_RIGID_TOL) | (det < 0))[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name} is not rigid at poses {bad.tolist()[:10]}: pose {i} has "
            f"|R^T R - I|max={ortho[i]:.2e}, det(R)={det[i]:.6f}, bottom row {T[i, 3].tolist()}; "
            f"wanted orthonormal R with det +1 and bottom row [0, 0, 0, 1] (deviations up to "
            f"{NEAR_RIGID_TOL:g}, as printed digits give, are projected onto SO(3))"
        )
    deviation = float(max(ortho.max(initial=0.0), bottom.max(initial=0.0)))
    if deviation > RIGID_TOL:
        T = T.copy()
        T[:, :3, :3] = project_to_so3(R)
        T[:, 3] = [0.0, 0.0, 0.0, 1.0]
    return check_transforms(T, name), deviation


# ---------------------------------------------------------------------------------------------
# pose-set figures
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseSpread:
    """How much the flange rotations of a pose set vary.

    Attributes
    ----------
    rotation_spread_deg : float
        RMS angle of the flange rotations about their chordal mean rotation.
    axis_spread_deg : float
        Second singular value of the stacked relative rotation vectors (about the mean), divided
        by sqrt(n), in degrees: the RMS rotation in the second best covered direction. It is 0
        when every relative rotation is about one axis, which leaves the problem unsolvable
        (a rotation about that axis is free), and small when the set is nearly so.
    singular_values_deg : (3,) float
        All three, same scaling, largest first.
    """

    rotation_spread_deg: float
    axis_spread_deg: float
    singular_values_deg: tuple[float, float, float]


def pose_spread(M: np.ndarray) -> PoseSpread:
    """Rotation spread of a set of flange poses.

    Parameters
    ----------
    M : (n, 4, 4) T_base_flange.

    Returns
    -------
    PoseSpread
    """
    R = M[:, :3, :3]
    R_mean = project_to_so3(R.sum(axis=0))
    v = rotation_vector(R_mean.T[None] @ R)
    s = np.linalg.svd(v, compute_uv=False) / np.sqrt(len(v))
    s = np.pad(s, (0, 3 - len(s)))
    return PoseSpread(
        rotation_spread_deg=float(np.degrees(np.sqrt(np.mean(np.sum(v**2, axis=1))))),
        axis_spread_deg=float(np.degrees(s[1])),
        singular_values_deg=tuple(float(x) for x in np.degrees(s)),
    )


def _references(n: int) -> list[int]:
    # three reference poses spread over the set: one outlier pose cannot fail a check alone
    return sorted({0, n // 3, (2 * n) // 3})


def _relative_rotations(M: np.ndarray, N: np.ndarray, ref: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotation vectors (k, 3) of M_ref^-1 M_i and N_ref^-1 N_i, i != ref (rad)."""
    others = np.delete(np.arange(len(M)), ref)
    RA = M[ref, :3, :3].T[None] @ M[others, :3, :3]
    RB = N[ref, :3, :3].T[None] @ N[others, :3, :3]
    if not len(others):
        return np.zeros((0, 3)), np.zeros((0, 3))
    return rotation_vector(RA), rotation_vector(RB)


def screw_mismatch(M: np.ndarray, N: np.ndarray, min_angle_deg: float = 2.0) -> np.ndarray:
    """Per-pose mismatch of the rotation angle of the relative motions of M and N, degrees.

    From M_i X = Y N_i follows (M_r^-1 M_i) X = X (N_r^-1 N_i): the two relative motions are
    conjugate, so their rotation angles must be equal whatever X and Y are. A large mismatch
    means the data cannot satisfy the model: poses mis-paired, the marker pose of the wrong
    board corner ordering, or M not a flange pose. It does not see a stack given in the other
    direction (T_flange_base for T_base_flange): inverting keeps every angle; see
    :func:`rotation_axis_mismatch` for that.

    Parameters
    ----------
    M, N : (n, 4, 4)
    min_angle_deg : float
        Relative motions whose flange rotation is smaller are skipped (their angle difference
        says little); returns an empty array when none is left.

    Returns
    -------
    (k,) float, |angle(M_r^-1 M_i) - angle(N_r^-1 N_i)| in degrees, for the reference pose r
    (of three spread over the set) whose median mismatch is least.
    """
    best = np.zeros(0)
    for ref in _references(len(M)):
        a, b = _relative_rotations(M, N, ref)
        a, b = np.degrees(np.linalg.norm(a, axis=1)), np.degrees(np.linalg.norm(b, axis=1))
        d = np.abs(a - b)[a >= min_angle_deg]
        if d.size and (not best.size or np.median(d) < np.median(best)):
            best = d
    return best


def rotation_axis_mismatch(M: np.ndarray, N: np.ndarray, min_angle_deg: float = 2.0) -> np.ndarray:
    """Per-pose disagreement of the relative rotation axes of M and N after the best R_X, degrees.

    (M_r^-1 M_i) X = X (N_r^-1 N_i) gives a_i = R_X b_i for the rotation vectors a_i, b_i of the
    two relative motions, with one rotation R_X for every i (Park and Martin 1994). R_X is fitted
    (Kabsch) and |a_i - R_X b_i| returned. If either stack is given in the other direction
    (T_flange_base, T_marker_cam), a_i is instead -R_r a'_i: a reflection of the axes, which no
    rotation matches, so the mismatch is of the order of the relative angles themselves.

    Parameters
    ----------
    M, N : (n, 4, 4)
    min_angle_deg : float
        Relative motions with a smaller flange rotation are skipped.

    Returns
    -------
    (k,) float degrees, for the reference pose r (of three spread over the set) whose median
    mismatch is least; empty when no motion is left.
    """
    best = np.zeros(0)
    for ref in _references(len(M)):
        a, b = _relative_rotations(M, N, ref)
        keep = np.degrees(np.linalg.norm(a, axis=1)) >= min_angle_deg
        a, b = a[keep], b[keep]
        if len(a) < 2:
            continue
        U, _, Vt = np.linalg.svd(a.T @ b)
        R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        d = np.degrees(np.linalg.norm(a - b @ R.T, axis=1))
        if not best.size or np.median(d) < np.median(best):
            best = d
    return best


def validate_pair(
    M: np.ndarray, N: np.ndarray, min_poses: int = 3
) -> tuple[np.ndarray, np.ndarray, float]:
    """M, N (n, 4, 4) projected onto SE(3) (:func:`project_near_rigid`), checked to pair up
    (same shape, at least ``min_poses``), and the larger rigidity deviation of the two."""
    M, dev_M = project_near_rigid(M, "M (T_base_flange)")
    N, dev_N = project_near_rigid(N, "N (T_cam_marker)")
    if M.shape != N.shape:
        raise ValueError(f"M and N must have the same shape, got {M.shape} and {N.shape}")
    if len(M) < min_poses:
        raise ValueError(f"need at least {min_poses} poses, got {len(M)}")
    return M, N, max(dev_M, dev_N)


def check_pose_set(
    M: np.ndarray,
    N: np.ndarray,
    min_axis_spread_deg: float = 0.5,
    max_screw_mismatch_deg: float = 3.0,
    max_axis_mismatch_deg: float = 3.0,
) -> tuple[PoseSpread, float, float]:
    """Check that a (validated) pose set can determine X and Y: rotations about two axes at
    least, and M and N consistent (relative rotation angles, then axes, agree).

    Parameters
    ----------
    M, N : (n, 4, 4) as :func:`validate_pair` returns them.
    min_axis_spread_deg, max_screw_mismatch_deg, max_axis_mismatch_deg : float
        As :func:`calibrate` takes them.

    Returns
    -------
    (spread, screw_mismatch_deg, axis_mismatch_deg): :func:`pose_spread` of M and the medians
    of :func:`screw_mismatch` and :func:`rotation_axis_mismatch` (0 when there are none).

    Raises
    ------
    ValueError
        Saying which check failed and what usually causes it.
    """
    spread = pose_spread(M)
    if spread.axis_spread_deg < min_axis_spread_deg:
        raise ValueError(
            "relative rotations are all about one axis (or absent): axis spread "
            f"{spread.axis_spread_deg:.3f} deg < {min_axis_spread_deg} deg (rotation spread "
            f"{spread.rotation_spread_deg:.2f} deg); a rotation about that axis is not "
            "determined. Rotate the flange about at least two different axes"
        )
    mism = screw_mismatch(M, N)
    mism_med = float(np.median(mism)) if mism.size else 0.0
    if mism_med > max_screw_mismatch_deg:
        raise ValueError(
            f"M and N are inconsistent: relative rotation angles of flange and marker differ "
            f"by {mism_med:.2f} deg (median) > {max_screw_mismatch_deg} deg, which no X, Y can "
            "explain. Check that M is T_base_flange and N is T_cam_marker, that poses are "
            "paired in order, and that the board corner ordering did not flip"
        )
    axis = rotation_axis_mismatch(M, N)
    axis_med = float(np.median(axis)) if axis.size else 0.0
    if axis_med > max_axis_mismatch_deg:
        raise ValueError(
            f"M and N are inconsistent: the axes of their relative rotations disagree by "
            f"{axis_med:.2f} deg (median) > {max_axis_mismatch_deg} deg after the best "
            "rotation, though the angles agree: one stack is given in the other direction. "
            "M must be T_base_flange (the flange in the base) and N T_cam_marker (the marker in "
            "the camera); invert the one that is not (tmsbot calibrate solve --invert-robot / "
            "--invert-camera)"
        )
    return spread, mism_med, axis_med
