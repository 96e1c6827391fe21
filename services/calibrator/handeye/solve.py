"""The hand-eye calibration itself: the input checked, QR24 as the start, the maximum-likelihood
refinement on every pose, the covariance of X and Y from its Jacobian, the k-fold held-out error,
and the verdict whether the pose set is too narrow for the accuracy asked for (frames and
conventions in the package's docstring, :mod:`tmsbot.services.calibrator.handeye`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.services.calibrator.handeye.checks import (
    PoseSpread,
    check_pose_set,
    validate_pair,
)
from tmsbot.services.calibrator.handeye.noise import check_N_cov
from tmsbot.services.calibrator.handeye.qr24 import qr24
from tmsbot.services.calibrator.handeye.refine import refine
from tmsbot.services.calibrator.handeye.residuals import pose_errors, rss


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
    M, N, deviation = validate_pair(M, N)
    n = len(M)
    if folds < 0:
        raise ValueError(f"folds must be >= 0, got {folds}")
    C = check_N_cov(N_cov, n)
    spread, mism_med, axis_med = check_pose_set(
        M, N, min_axis_spread_deg, max_screw_mismatch_deg, max_axis_mismatch_deg
    )

    X_qr, Y_qr = qr24(M, N)
    X0, Y0 = qr24(M, N, refit_translation=True)
    sol = refine(M, N, C, X0, Y0)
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
                fold = refine(M[train], N[train], Cf, Xf0, Yf0)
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
