"""Robot-world/hand-eye calibration: solve M_i X = Y N_i for flange->marker and base->camera.

Conventions (frames as in docs/design.md#frames-and-transforms, translations in metres):

- ``M`` (n, 4, 4): ``T_base_flange`` from the robot's kinematics, one per pose.
- ``N`` (n, 4, 4): ``T_cam_marker`` from the marker pose estimate, same poses.
- ``X`` (4, 4): ``T_flange_marker``, the board on the flange.
- ``Y`` (4, 4): ``T_base_cam``, the camera in the robot base.

Both sides of ``M_i X = Y N_i`` are ``T_base_marker``.

``qr24`` is the linear 24-unknown least squares of Ernst et al. (2012), "Non-orthogonal tool/flange
and robot/world calibration", Int. J. Med. Robot. Comput. Assist. Surg. 8(4). ``calibrate`` starts
from it and refines X and Y by maximum likelihood for camera-side noise: the residual of pose i
is the marker pose predicted by ``Y^-1 M_i X`` against the measured ``N_i``, in the camera frame,
where the board fit's error lives (much larger along the optical axis than across the image),
weighted by that error's covariance (the board fit's own where given, else estimated from the
residuals); gross outlier poses are found by their Mahalanobis distance and left out. The
calibration is fitted on every (inlier) pose; the held-out error comes from k-fold refits.
Near-rigid input (rotations printed with a few digits) is projected onto SO(3); inputs that
cannot give a sound answer raise ValueError saying why, rather than returning a bad matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from tmsbot.schemas.geometry import (
    RIGID_TOL,
    check_transforms,
    invert,
    make_transform,
    project_to_so3,
    rotation_from_vector,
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


def _validate_pair(
    M: np.ndarray, N: np.ndarray, min_poses: int = 3
) -> tuple[np.ndarray, np.ndarray, float]:
    M, dev_M = project_near_rigid(M, "M (T_base_flange)")
    N, dev_N = project_near_rigid(N, "N (T_cam_marker)")
    if M.shape != N.shape:
        raise ValueError(f"M and N must have the same shape, got {M.shape} and {N.shape}")
    if len(M) < min_poses:
        raise ValueError(f"need at least {min_poses} poses, got {len(M)}")
    return M, N, max(dev_M, dev_N)


# ---------------------------------------------------------------------------------------------
# QR24
# ---------------------------------------------------------------------------------------------


def qr24(
    M: np.ndarray, N: np.ndarray, *, refit_translation: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Linear least squares solution of M_i X = Y N_i (QR24, Ernst et al. 2012).

    The 12 entries of each of X and Y (rotation blocks not constrained to be orthonormal) are
    solved from the 12 scalar equations per pose, R_M R_X = R_Y R_N and
    R_M t_X + t_M = R_Y t_N + t_Y. Translations are divided by a characteristic length (RMS of
    the input translations) so that translation and rotation unknowns are of order 1 and the
    system is well conditioned whatever the unit. The rotation blocks are then projected onto
    SO(3) (SVD, det +1), as in the paper.

    Parameters
    ----------
    M : (n, 4, 4) float
        T_base_flange, metres.
    N : (n, 4, 4) float
        T_cam_marker, metres.
    refit_translation : bool
        If True, re-solve t_X and t_Y by linear least squares with the projected rotations held
        fixed (the paper keeps the translations of the unconstrained solution). Measured by
        tests/bench/handeye.py: on the seed's +-10 deg poses with 1 mm / 0.3 deg noise the
        paper's translations are ~320 mm off, refitted ones ~5 mm; on +-45 deg poses 24 vs 1.3 mm.

    Returns
    -------
    X : (4, 4) T_flange_marker
    Y : (4, 4) T_base_cam

    Raises
    ------
    ValueError
        Bad shapes, non-finite or non-rigid input, fewer than 3 poses, or a rank-deficient
        system (the pose set does not determine X and Y).
    """
    M, N, _ = _validate_pair(M, N)
    n = len(M)
    RM, tM = M[:, :3, :3], M[:, :3, 3]
    RN, tN = N[:, :3, :3], N[:, :3, 3]
    L = float(np.sqrt(0.5 * (np.mean(np.sum(tM**2, 1)) + np.mean(np.sum(tN**2, 1)))))
    L = L if L > 0 else 1.0
    I3 = np.eye(3)
    # unknowns z = [vec(R_X) (9), vec(R_Y) (9), t_X/L (3), t_Y/L (3)], vec column-major
    # per pose: kron(I3, R_M), -kron(R_N^T, I3), -kron(t_N^T / L, I3), as stacks
    A = np.zeros((n, 12, 24))
    b = np.zeros((n, 12))
    A[:, :9, :9] = np.einsum("ab,nij->naibj", I3, RM).reshape(n, 9, 9)
    A[:, :9, 9:18] = -np.einsum("nba,ij->naibj", RN, I3).reshape(n, 9, 9)
    A[:, 9:, 9:18] = -np.einsum("nb,ij->nibj", tN / L, I3).reshape(n, 3, 9)
    A[:, 9:, 18:21] = RM
    A[:, 9:, 21:24] = -I3
    b[:, 9:] = -tM / L
    A = A.reshape(-1, 24)
    b = b.reshape(-1)
    z, _, rank, sv = np.linalg.lstsq(A, b, rcond=None)
    if rank < 24 or sv[-1] < 1e-10 * sv[0]:
        raise ValueError(
            f"QR24 system is rank deficient (rank {rank} of 24, condition "
            f"{sv[0] / max(sv[-1], 1e-300):.1e}): the poses do not determine X and Y; "
            "rotate the flange about at least two different axes"
        )
    R_X = project_to_so3(z[:9].reshape(3, 3, order="F"))
    R_Y = project_to_so3(z[9:18].reshape(3, 3, order="F"))
    t_X = z[18:21] * L
    t_Y = z[21:24] * L
    if refit_translation:
        # R_M t_X - t_Y = R_Y t_N - t_M, linear in (t_X, t_Y) once the rotations are fixed
        At = np.concatenate([RM, -np.broadcast_to(I3, (n, 3, 3))], axis=2).reshape(-1, 6)
        bt = (np.einsum("ij,nj->ni", R_Y, tN) - tM).reshape(-1)
        sol = np.linalg.lstsq(At, bt, rcond=None)[0]
        t_X, t_Y = sol[:3], sol[3:]
    return make_transform(R_X, t_X), make_transform(R_Y, t_Y)


# ---------------------------------------------------------------------------------------------
# maximum likelihood refinement
# ---------------------------------------------------------------------------------------------

#: A pose whose squared Mahalanobis distance (6 dof) exceeds this is an outlier: the chi-square
#: 0.999 quantile, so on Gaussian noise one inlier pose in a thousand is lost.
OUTLIER_CHI2 = float(chi2.ppf(0.999, 6))

# floors that keep whitening finite on noiseless data: 1 nm and 1 nrad
_VAR_FLOOR = np.array([1e-12] * 3 + [1e-18] * 3)


@dataclass(frozen=True)
class HandEyeResult:
    """Outcome of :func:`calibrate`.

    Attributes
    ----------
    X : (4, 4) T_flange_marker, metres.
    Y : (4, 4) T_base_cam, metres.
    X_qr24, Y_qr24 : (4, 4)
        The linear QR24 solution (on every pose) the refinement started from.
    inlier : (n,) bool
        Poses the calibration is fitted on: all but those whose marker pose disagrees with the
        fit by more than :data:`OUTLIER_CHI2` (squared Mahalanobis distance, 6 dof).
    fit_err_mm, fit_err_deg : (n,) float
        Per-pose residual of M_i X against Y N_i (both T_base_marker) for the returned X, Y:
        translation distance in mm and rotation angle of (Y N_i)^-1 M_i X in degrees.
    fit_rms_mm, fit_rms_deg : float
        RMS of the above over the inliers.
    heldout_err_mm, heldout_err_deg : (n,) float
        The same residual for each pose against the calibration fitted without it (k-fold);
        NaN where no fold could be fitted, all NaN when ``folds`` is 0.
    heldout_rms_mm, heldout_rms_deg : float
        RMS of the above over the inliers (NaN when ``folds`` is 0): what to expect of the
        calibration on a pose it has not seen, marker noise included.
    folds : int
        Folds of the held-out figure (0: none).
    rss : float
        The seed project's figure over the inliers: sum of the squared Frobenius norm of the 3x4
        block M_i X - Y N_i, translations in metres (it mixes units; for comparison only).
    sigma_X, sigma_Y : (6,) float
        Predicted 1-sigma uncertainty: translation x, y, z in mm (in the parent frame: flange
        for X, base for Y), then rotation about the local x, y, z axes in degrees (a right
        perturbation X = X_true @ exp(w)). From (J^T J)^-1, J the Jacobian of the whitened
        residuals at the solution; honest when the noise model is (the benchmark checks it).
    cov : (12, 12) float
        That covariance, parameter order [t_X mm, w_X rad, t_Y mm, w_Y rad].
    noise_cov : (6, 6) float
        Covariance of one marker pose's error in the camera frame, order [t mm, w rad], the
        translation and rotation of ``N_i`` against ``Y^-1 M_i X``: estimated from the inlier
        residuals (with shrinkage), or the mean of the scaled ``N_cov``.
    noise_family : str
        The covariance family the residuals chose (BIC): "isotropic" (one variance for
        translation, one for rotation), "diagonal" (one per camera axis), "blocks", "full"; or
        "given" when ``N_cov`` was passed.
    noise_scale : float
        Factor applied to the given ``N_cov`` standard deviations (the data's verdict on the
        board fit's reported uncertainty); 1.0 when the covariance was estimated.
    spread : PoseSpread
        Rotation spread of all poses.
    screw_mismatch_deg, axis_mismatch_deg : float
        Medians of :func:`screw_mismatch` and :func:`rotation_axis_mismatch`.
    max_rigidity_deviation : float
        Largest |R^T R - I| entry of the input before it was projected onto SO(3).
    optimizer_status : int
        scipy least_squares status of the final pass.
    """

    X: np.ndarray
    Y: np.ndarray
    X_qr24: np.ndarray
    Y_qr24: np.ndarray
    inlier: np.ndarray
    fit_err_mm: np.ndarray
    fit_err_deg: np.ndarray
    fit_rms_mm: float
    fit_rms_deg: float
    heldout_err_mm: np.ndarray
    heldout_err_deg: np.ndarray
    heldout_rms_mm: float
    heldout_rms_deg: float
    folds: int
    rss: float
    sigma_X: np.ndarray
    sigma_Y: np.ndarray
    cov: np.ndarray
    noise_cov: np.ndarray
    noise_family: str
    noise_scale: float
    spread: PoseSpread
    screw_mismatch_deg: float
    axis_mismatch_deg: float
    max_rigidity_deviation: float
    optimizer_status: int

    @property
    def n_outliers(self) -> int:
        return int(np.sum(~self.inlier))


def pose_errors(
    M: np.ndarray, N: np.ndarray, X: np.ndarray, Y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose disagreement of M_i X and Y N_i.

    Parameters
    ----------
    M, N : (n, 4, 4); X, Y : (4, 4)

    Returns
    -------
    err_mm : (n,) translation distance in mm.
    err_deg : (n,) rotation angle of (Y N_i)^-1 M_i X in degrees.
    """
    A = M @ X
    B = Y @ N
    err_mm = 1000.0 * np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1)
    dR = np.swapaxes(B[:, :3, :3], 1, 2) @ A[:, :3, :3]
    err_deg = np.degrees(np.linalg.norm(rotation_vector(dR), axis=1)) if len(M) else np.zeros(0)
    return err_mm, err_deg


def camera_residuals(M: np.ndarray, N: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Predicted minus measured marker pose, per pose, in the camera frame.

    With ``P_i = Y^-1 M_i X`` (the T_cam_marker that X and Y predict) the residual is
    ``[1000 (t_P - t_N), rotvec(R_P R_N^T)]``: mm, then rad, both along the camera's axes (z the
    optical axis). A measurement ``t_N = t + dt``, ``R_N = exp(dw) R`` gives ``-[dt, dw]``.

    Parameters
    ----------
    M, N : (n, 4, 4); X, Y : (4, 4)

    Returns
    -------
    (n, 6) float
    """
    P = invert(Y)[None] @ M @ X[None]
    e_t = 1000.0 * (P[:, :3, 3] - N[:, :3, 3])
    if not len(M):
        return np.zeros((0, 6))
    e_r = rotation_vector(P[:, :3, :3] @ np.swapaxes(N[:, :3, :3], 1, 2))
    return np.concatenate([e_t, e_r], axis=1)


def rss(M: np.ndarray, N: np.ndarray, X: np.ndarray, Y: np.ndarray) -> float:
    """The seed's RSS: sum_i ||(M_i X - Y N_i)[:3, :4]||_F^2, translations in metres."""
    D = (M @ X - Y @ N)[:, :3, :]
    return float(np.sum(D**2))


def _apply(p: np.ndarray, X0: np.ndarray, Y0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # p = [t_X mm, w_X rad, t_Y mm, w_Y rad]; right perturbation of the rotations
    X = make_transform(X0[:3, :3] @ rotation_from_vector(p[3:6]), X0[:3, 3] + p[0:3] / 1000.0)
    Y = make_transform(Y0[:3, :3] @ rotation_from_vector(p[9:12]), Y0[:3, 3] + p[6:9] / 1000.0)
    return X, Y


def _robust_std(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _whitener(C: np.ndarray) -> np.ndarray:
    """(n, 6, 6) W with W^T W = C^-1 for covariances C (n, 6, 6)."""
    C = C + np.diag(_VAR_FLOOR)
    return np.linalg.inv(np.linalg.cholesky(C))


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def _so3_jacobian(phi: np.ndarray, inverse_left: bool) -> np.ndarray:
    """(n, 3) rotation vectors -> (n, 3, 3): the right Jacobian J_r, or the inverse left one.

    J_r(phi) maps a small change of phi to the body-frame change of exp(phi); J_l^-1(phi) maps a
    small left perturbation exp(d) exp(phi) to the change of its rotation vector (Barfoot,
    State Estimation for Robotics, 2017, eqs. 7.77a and 7.79a).
    """
    th = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = _skew(phi)
    K2 = K @ K
    small = th < 1e-6
    t = np.where(small, 1.0, th)
    eye = np.eye(3)
    if inverse_left:
        c = np.where(small, 1.0 / 12.0, 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t)))
        return eye - 0.5 * K + c * K2
    a = np.where(small, 0.5, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0, (t - np.sin(t)) / t**3)
    return eye - a * K + b * K2


def _residuals_and_jacobian(
    p: np.ndarray, M: np.ndarray, N: np.ndarray, X0: np.ndarray, Y0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame residuals (n, 6) at ``_apply(p, X0, Y0)`` and their Jacobian (n, 6, 12).

    With P = Y^-1 M X: d t_P = R_Y^T R_M dt_X - R_Y^T dt_Y + [t_P]x w_Y (w_Y right perturbation
    of R_Y), and the rotation residual phi = log(R_P R_N^T) moves by J_l^-1(phi) (R0 w_X - w_Y),
    R0 = R_Y^T R_M R_X; the parameters' own exp() adds J_r(p_w).
    """
    X, Y = _apply(p, X0, Y0)
    e = camera_residuals(M, N, X, Y)
    n = len(M)
    RYt = Y[:3, :3].T
    RYtRM = RYt[None] @ M[:, :3, :3]
    t_P = np.einsum("nij,j->ni", RYtRM, X[:3, 3]) + (M[:, :3, 3] - Y[:3, 3]) @ RYt.T
    R0 = RYtRM @ X[:3, :3]
    Jl_inv = _so3_jacobian(e[:, 3:], inverse_left=True)
    J = np.zeros((n, 6, 12))
    J[:, :3, 0:3] = RYtRM
    J[:, :3, 6:9] = -RYt
    J[:, :3, 9:12] = 1000.0 * _skew(t_P)
    J[:, 3:, 3:6] = Jl_inv @ R0
    J[:, 3:, 9:12] = -Jl_inv
    J[:, :, 3:6] = J[:, :, 3:6] @ _so3_jacobian(p[None, 3:6], inverse_left=False)
    J[:, :, 9:12] = J[:, :, 9:12] @ _so3_jacobian(p[None, 9:12], inverse_left=False)
    return e, J


#: Noise-covariance families tried on the residuals, with their free parameters: one variance
#: per block (isotropic translation and rotation), one per camera axis, full 3x3 blocks, full
#: 6x6. The family with the least BIC is kept, so isotropic noise is not weighed by sampling
#: noise in a 21-parameter estimate, while a real camera's anisotropy is found.
_COV_FAMILIES = {"isotropic": 2, "diagonal": 6, "blocks": 12, "full": 21}


def _pooled_cov(e: np.ndarray) -> tuple[np.ndarray, str]:
    """Noise covariance (6, 6) from inlier residuals e (k, 6), and the family chosen (BIC)."""
    k = len(e)
    S = e.T @ e / max(k - 2.0, 1.0)  # 12 parameters take 2 poses' worth of the 6 k residuals
    S = S + np.diag(_VAR_FLOOR)
    cands = {
        "isotropic": np.diag([np.trace(S[:3, :3]) / 3.0] * 3 + [np.trace(S[3:, 3:]) / 3.0] * 3),
        "diagonal": np.diag(np.diag(S)),
        "blocks": np.block([[S[:3, :3], np.zeros((3, 3))], [np.zeros((3, 3)), S[3:, 3:]]]),
        "full": S,
    }
    k_eff = max(k - 2.0, 1.0)
    best, best_bic = "isotropic", np.inf
    for name, C in cands.items():
        if _COV_FAMILIES[name] >= 6 * k_eff / 2:  # not enough residuals to estimate it
            continue
        sign, logdet = np.linalg.slogdet(C)
        # -2 log-likelihood at the family's estimate: k (log det C + tr(C^-1 S)) + p log k
        bic = k_eff * (logdet + np.trace(np.linalg.solve(C, S))) + _COV_FAMILIES[name] * np.log(
            k_eff
        )
        if sign > 0 and bic < best_bic:
            best, best_bic = name, bic
    return cands[best], best


def _fit(M, N, X0, Y0, W, loss="linear", f_scale=1.0):
    """Minimise sum |W_i e_i|^2 (or a robust loss of it) over X, Y from X0, Y0.

    Returns (X, Y, status, J) with J (6k, 12) the whitened Jacobian at the solution.
    """
    cache: dict = {}

    def eval_(p, X_ref, Y_ref):
        key = p.tobytes()
        if key not in cache:
            cache.clear()
            e, J = _residuals_and_jacobian(p, M, N, X_ref, Y_ref)
            cache[key] = (
                np.einsum("nij,nj->ni", W, e).ravel(),
                np.einsum("nij,njk->nik", W, J).reshape(-1, 12),
            )
        return cache[key]

    X, Y, status = X0, Y0, 0
    for _ in range(6):  # re-linearise at the solution: the perturbation is only locally exact
        r = least_squares(
            lambda p, X_ref, Y_ref: eval_(p, X_ref, Y_ref)[0],
            np.zeros(12),
            jac=lambda p, X_ref, Y_ref: eval_(p, X_ref, Y_ref)[1],
            args=(X, Y),
            method="lm" if loss == "linear" else "trf",
            loss=loss,
            f_scale=f_scale,
            x_scale=np.array([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3] * 2),
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
            max_nfev=500,
        )
        X, Y, status = *_apply(r.x, X, Y), r.status
        cache.clear()
        if (
            np.abs(r.x[[0, 1, 2, 6, 7, 8]]).max() < 1e-7
            and np.abs(r.x[[3, 4, 5, 9, 10, 11]]).max() < 1e-10
        ):
            break
    return X, Y, status, eval_(np.zeros(12), X, Y)[1]


def _solve(M, N, N_cov, X0, Y0) -> dict:
    """The maximum-likelihood fit from (X0, Y0); a dict of X, Y, inlier (n,) bool, noise_cov
    (6, 6), noise_family, scale (of N_cov's sigmas), status, J (whitened Jacobian, inliers)."""
    n = len(M)

    def scaled(C, e, mask):
        d2 = np.sum(np.einsum("nij,nj->ni", _whitener(C), e) ** 2, axis=1)
        return float(np.sum(d2[mask]) / max(6 * mask.sum() - 12, 1))

    e = camera_residuals(M, N, X0, Y0)
    if N_cov is None:
        s_t = max(_robust_std(e[:, :3].ravel()), 1e-6)
        s_r = max(_robust_std(e[:, 3:].ravel()), 1e-9)
        C = np.broadcast_to(np.diag([s_t**2] * 3 + [s_r**2] * 3), (n, 6, 6))
    else:
        d2 = np.sum(np.einsum("nij,nj->ni", _whitener(N_cov), e) ** 2, axis=1)
        C = N_cov * (np.median(d2) / chi2.median(6))
    # robust start: outliers (a wrong board detection) must not steer the first fit
    X, Y, status, J = _fit(M, N, X0, Y0, _whitener(C), loss="soft_l1", f_scale=2.0)
    e = camera_residuals(M, N, X, Y)
    if N_cov is None:  # per-axis median absolute deviation: robust to the outliers still in
        s = np.array([max(_robust_std(e[:, j]), f) for j, f in enumerate(np.sqrt(_VAR_FLOOR))])
        C = np.broadcast_to(np.diag(s**2), (n, 6, 6))
    inlier = np.zeros(n, bool)
    family, scale = "given", 1.0
    for _ in range(10):
        d2 = np.sum(np.einsum("nij,nj->ni", _whitener(C), e) ** 2, axis=1)
        new = d2 <= OUTLIER_CHI2
        if new.sum() < max(3, (n + 1) // 2):  # never leave out the majority
            new = d2 <= np.sort(d2)[max(3, (n + 1) // 2) - 1]
        if np.array_equal(new, inlier):
            break
        inlier = new
        X, Y, status, J = _fit(M[inlier], N[inlier], X, Y, _whitener(C[inlier]))
        e = camera_residuals(M, N, X, Y)
        if N_cov is None:
            C1, family = _pooled_cov(e[inlier])
            C = np.broadcast_to(C1, (n, 6, 6))
        else:
            scale = scaled(N_cov, e, inlier)
            C = N_cov * scale
    X, Y, status, J = _fit(M[inlier], N[inlier], X, Y, _whitener(C[inlier]))
    return {
        "X": X,
        "Y": Y,
        "inlier": inlier,
        "noise_cov": np.mean(C, axis=0),
        "noise_family": family,
        "scale": float(np.sqrt(scale)),
        "status": status,
        "J": J,
    }


def _check_N_cov(N_cov: np.ndarray | None, n: int) -> np.ndarray | None:
    if N_cov is None:
        return None
    C = np.asarray(N_cov, dtype=np.float64)
    if C.shape == (6, 6):
        C = np.broadcast_to(C, (n, 6, 6))
    if C.shape != (n, 6, 6):
        raise ValueError(f"N_cov must be (6, 6) or ({n}, 6, 6), got {C.shape}")
    if not np.all(np.isfinite(C)):
        raise ValueError("N_cov has NaN or inf entries")
    if np.abs(C - np.swapaxes(C, 1, 2)).max() > 1e-9 * np.abs(C).max():
        raise ValueError("N_cov must be symmetric")
    eig = np.linalg.eigvalsh(C)
    if np.any(eig[:, 0] <= 0):
        i = int(np.argmax(eig[:, 0] <= 0))
        raise ValueError(f"N_cov[{i}] is not positive definite (least eigenvalue {eig[i, 0]:.3g})")
    return C


def calibrate(
    M: np.ndarray,
    N: np.ndarray,
    *,
    N_cov: np.ndarray | None = None,
    folds: int = 5,
    rng_seed: int = 0,
    min_axis_spread_deg: float = 0.5,
    max_screw_mismatch_deg: float = 3.0,
    max_axis_mismatch_deg: float = 3.0,
) -> HandEyeResult:
    """Hand-eye calibration: QR24, then maximum likelihood in the camera frame, on every pose.

    1. Near-rigid input is projected onto SO(3); the pose set is checked (rotation about at
       least two axes) and M against N (relative rotation angles and axes must agree, which
       they do not for mis-paired poses, a flipped corner ordering or a stack given in the
       other direction).
    2. QR24 with refitted translations gives the start.
    3. A robust fit (soft-L1) with a per-block isotropic weight from the residuals' median
       absolute deviation; then, until the inlier set settles: poses beyond
       :data:`OUTLIER_CHI2` are left out, the camera-frame noise covariance is re-estimated
       from the inliers (or the given ``N_cov`` rescaled), and X, Y refitted by weighted least
       squares (Gauss-Newton/Levenberg-Marquardt, re-linearised to convergence).
    4. The covariance of X, Y from the final Jacobian; the held-out error by ``folds``-fold
       refits of steps 2-3 (the returned X, Y always use every inlier pose).

    Parameters
    ----------
    M : (n, 4, 4) T_base_flange, metres.
    N : (n, 4, 4) T_cam_marker, metres.
    N_cov : (n, 6, 6) or (6, 6) or None
        Covariance of each marker pose's error, camera frame, order [t mm, w rad] with
        ``t_N = t + dt``, ``R_N = exp(dw) R`` (as :attr:`board.MarkerPose.cov_cam`). Its shape
        per pose is trusted and its scale fitted to the data. None estimates one pooled
        covariance from the residuals.
    folds : int
        k of the k-fold held-out figure; 0 skips it (faster). Capped at n.
    rng_seed : int
        Seed of the fold assignment.
    min_axis_spread_deg : float
        Reject pose sets whose :class:`PoseSpread` ``axis_spread_deg`` is below this.
    max_screw_mismatch_deg, max_axis_mismatch_deg : float
        Reject data whose median :func:`screw_mismatch` or :func:`rotation_axis_mismatch`
        exceeds these.

    Returns
    -------
    HandEyeResult

    Raises
    ------
    ValueError
        Bad shapes, NaN, clearly non-rigid matrices, fewer than 3 poses, relative rotations all
        about one axis (or none), M and N inconsistent (the message says which check failed and
        what usually causes it), or a bad ``N_cov``.
    """
    M, N, deviation = _validate_pair(M, N)
    n = len(M)
    if folds < 0:
        raise ValueError(f"folds must be >= 0, got {folds}")
    C = _check_N_cov(N_cov, n)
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

    X_qr, Y_qr = qr24(M, N)
    X0, Y0 = qr24(M, N, refit_translation=True)
    sol = _solve(M, N, C, X0, Y0)
    X, Y, inlier = sol["X"], sol["Y"], sol["inlier"]
    cov = np.linalg.pinv(sol["J"].T @ sol["J"])
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    sig_X = np.concatenate([sig[0:3], np.degrees(sig[3:6])])
    sig_Y = np.concatenate([sig[6:9], np.degrees(sig[9:12])])

    fit_mm, fit_deg = pose_errors(M, N, X, Y)
    ho_mm, ho_deg = np.full(n, np.nan), np.full(n, np.nan)
    k = min(int(folds), n)
    if k >= 2:
        groups = np.array_split(np.random.default_rng(rng_seed).permutation(n), k)
        for g in groups:
            train = np.setdiff1d(np.arange(n), g)
            try:
                Xf0, Yf0 = qr24(M[train], N[train], refit_translation=True)
                Cf = None if C is None else C[train]
                fold = _solve(M[train], N[train], Cf, Xf0, Yf0)
            except (ValueError, np.linalg.LinAlgError):
                continue  # a fold too narrow to solve: its poses stay NaN
            ho_mm[g], ho_deg[g] = pose_errors(M[g], N[g], fold["X"], fold["Y"])

    def rms(x):
        x = x[inlier & np.isfinite(x)]
        return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")

    return HandEyeResult(
        X=X,
        Y=Y,
        X_qr24=X_qr,
        Y_qr24=Y_qr,
        inlier=inlier,
        fit_err_mm=fit_mm,
        fit_err_deg=fit_deg,
        fit_rms_mm=rms(fit_mm),
        fit_rms_deg=rms(fit_deg),
        heldout_err_mm=ho_mm,
        heldout_err_deg=ho_deg,
        heldout_rms_mm=rms(ho_mm),
        heldout_rms_deg=rms(ho_deg),
        folds=k if k >= 2 else 0,
        rss=rss(M[inlier], N[inlier], X, Y),
        sigma_X=sig_X,
        sigma_Y=sig_Y,
        cov=cov,
        noise_cov=sol["noise_cov"],
        noise_family=sol["noise_family"],
        noise_scale=sol["scale"],
        spread=spread,
        screw_mismatch_deg=mism_med,
        axis_mismatch_deg=axis_med,
        max_rigidity_deviation=deviation,
        optimizer_status=int(sol["status"]),
    )


def warn_narrow(result: HandEyeResult, wanted_mm: float, wanted_deg: float) -> str | None:
    """Say when the pose set is too narrow for the base->camera accuracy asked for.

    Compares the predicted 1-sigma of Y (norm of the three translation sigmas, norm of the three
    rotation sigmas) with the wanted figures.

    Parameters
    ----------
    result : HandEyeResult
    wanted_mm, wanted_deg : float
        Wanted 1-sigma accuracy of T_base_cam.

    Returns
    -------
    str or None
        A message naming the predicted and wanted figures and the pose spread, or None when the
        prediction meets both.
    """
    s_mm = float(np.linalg.norm(result.sigma_Y[:3]))
    s_deg = float(np.linalg.norm(result.sigma_Y[3:]))
    if s_mm <= wanted_mm and s_deg <= wanted_deg:
        return None
    return (
        f"pose set too narrow: predicted base->camera 1-sigma {s_mm:.2f} mm / {s_deg:.3f} deg, "
        f"wanted {wanted_mm} mm / {wanted_deg} deg; rotation spread "
        f"{result.spread.rotation_spread_deg:.1f} deg (axis spread "
        f"{result.spread.axis_spread_deg:.1f} deg) over {int(result.inlier.sum())} poses. "
        "Spread the flange rotations (e.g. pose_schemes.spread_scheme, +-45 deg) or add poses"
    )


# ---------------------------------------------------------------------------------------------
# OpenCV peer (benchmark only)
# ---------------------------------------------------------------------------------------------


def _cv_lists(T: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A stack (n, 4, 4) as OpenCV's hand-eye functions take it: rotations (3, 3), t (3, 1)."""
    return [A[:3, :3] for A in T], [A[:3, 3].reshape(3, 1) for A in T]


def opencv_robot_world(
    M: np.ndarray, N: np.ndarray, method: str = "SHAH"
) -> tuple[np.ndarray, np.ndarray]:
    """Solve M_i X = Y N_i with cv2.calibrateRobotWorldHandEye (peer for the benchmark).

    OpenCV solves A_i X' = Z B_i with A = cTw (world2cam), X' = wTb (base2world),
    Z = cTg (gripper2cam), B = gTb (base2gripper), for a camera on the gripper looking at a
    fixed pattern. Inverting ours gives N_i^-1 Y^-1 = X^-1 M_i^-1, so its "camera" is our marker,
    its "world" our camera and its "gripper" our flange: A = N^-1 (T_marker_cam),
    B = M^-1 (T_flange_base), and its outputs are wTb = T_cam_base = Y^-1 and
    cTg = T_marker_flange = X^-1.

    Parameters
    ----------
    M, N : (n, 4, 4); method : "SHAH" or "LI"

    Returns
    -------
    X : (4, 4) T_flange_marker; Y : (4, 4) T_base_cam
    """
    import cv2

    M, N, _ = _validate_pair(M, N)
    flag = {
        "SHAH": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
        "LI": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
    }[method.upper()]
    R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
        *_cv_lists(invert(N)), *_cv_lists(invert(M)), method=flag
    )
    Y = invert(make_transform(np.asarray(R_b2w), np.asarray(t_b2w).ravel()))
    X = invert(make_transform(np.asarray(R_g2c), np.asarray(t_g2c).ravel()))
    return X, Y


def opencv_hand_eye(
    M: np.ndarray, N: np.ndarray, method: str = "TSAI"
) -> tuple[np.ndarray, np.ndarray]:
    """Solve M_i X = Y N_i with cv2.calibrateHandEye on the relative motions (benchmark peer).

    calibrateHandEye is written for a camera on the gripper: T_base_gripper_i T_gripper_cam
    T_cam_target_i = T_base_target for every i. Ours is the eye-to-hand case, M_i^-1 Y N_i = X,
    which is that equation with its "base" our flange and its "gripper" our base: it gets
    ``gripper2base = M^-1`` (T_flange_base) and ``target2cam = N``, and returns
    ``cam2gripper = Y``. It does not give X; X is then the mean of M_i^-1 Y N_i (chordal mean
    rotation, mean translation), the least-squares X for that Y.

    Parameters
    ----------
    M, N : (n, 4, 4); method : "TSAI", "PARK", "HORAUD", "ANDREFF" or "DANIILIDIS"

    Returns
    -------
    X : (4, 4) T_flange_marker; Y : (4, 4) T_base_cam
    """
    import cv2

    M, N, _ = _validate_pair(M, N)
    flag = {
        "TSAI": cv2.CALIB_HAND_EYE_TSAI,
        "PARK": cv2.CALIB_HAND_EYE_PARK,
        "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
        "ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
        "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
    }[method.upper()]
    G = invert(M)
    R_c2g, t_c2g = cv2.calibrateHandEye(*_cv_lists(G), *_cv_lists(N), method=flag)
    Y = make_transform(project_to_so3(np.asarray(R_c2g)), np.asarray(t_c2g).ravel())
    Xs = G @ Y[None] @ N
    X = make_transform(project_to_so3(Xs[:, :3, :3].sum(axis=0)), Xs[:, :3, 3].mean(axis=0))
    return X, Y
