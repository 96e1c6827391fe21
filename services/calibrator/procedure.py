"""The hand-eye calibration procedure against an abstract rig, as named steps: collect the pose
pairs (:mod:`collection`: go, grab, detect, order, check), calibrate the intrinsics from the same
views if asked, solve ``M_i X = Y N_i`` with :func:`handeye.calibrate`, and give the verdict.

Each step's failure raises :class:`CalibrationError` with every pose tried, so a failed
calibration says which part failed: reach (kinematics), board detection or marker fit (camera
side), or the solve (pose set, consistency of M and N). The corner orderings that make every
``N_i`` refer to the same marker frame are in :mod:`orderings`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator import handeye
from tmsbot.services.calibrator.collection import (
    CalibrationError,
    PoseCollection,
    PoseDiagnostic,
    Rig,
    draw_poses,
)
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.detection import fit_marker
from tmsbot.services.calibrator.intrinsics import IntrinsicsResult, calibrate_intrinsics

log = logging.getLogger("tmsbot.calibrator")

#: The procedure's types, importable from here as before the collection had its own module.
__all__ = [
    "CalibrationError",
    "CalibrationOutcome",
    "PoseDiagnostic",
    "Rig",
    "collect_and_calibrate",
    "solve_pairs",
]


@dataclass
class CalibrationOutcome:
    """Result of :func:`collect_and_calibrate`.

    Attributes
    ----------
    result : handeye.HandEyeResult
    M : (n, 4, 4) T_base_flange of the accepted poses.
    N : (n, 4, 4) T_cam_marker of the same poses.
    diagnostics : list of PoseDiagnostic, every pose tried.
    K : (3, 3) camera matrix used for the marker poses.
    dist : (5,) distortion used (zeros unless intrinsics were calibrated).
    image_size : (width, height) px.
    intrinsics : IntrinsicsResult or None, when intrinsics were calibrated.
    warning : str or None, from :func:`handeye.warn_narrow`.
    Y_guess : (4, 4) first guess of T_base_cam from the start pose.
    N_cov : (n, 6, 6) or None, the board fits' covariances the solve weighed N with.
    """

    result: handeye.HandEyeResult
    M: np.ndarray
    N: np.ndarray
    diagnostics: list[PoseDiagnostic]
    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    intrinsics: IntrinsicsResult | None = None
    warning: str | None = None
    Y_guess: np.ndarray = field(default_factory=lambda: np.eye(4))
    N_cov: np.ndarray | None = None

    def pairs(self, settings: CalibratorSettings):
        """The data of this calibration as :class:`result_file.PosePairs`."""
        from tmsbot.services.calibrator.result_file import PosePairs

        return PosePairs(
            M=self.M,
            N=self.N,
            diagnostics=[d.to_dict() for d in self.diagnostics],
            K=self.K,
            dist=self.dist,
            board={
                "cols_inner": settings.board_cols_inner,
                "rows_inner": settings.board_rows_inner,
                "square_m": settings.board_square_m,
            },
            N_cov=self.N_cov,
        )

    def camera_intrinsics(self, camera_id: str):
        """CameraIntrinsics of the calibrated intrinsics, or None when none were calibrated."""
        if self.intrinsics is None:
            return None
        from tmsbot.schemas import CameraIntrinsics

        K, d = self.intrinsics.K, self.intrinsics.dist
        return CameraIntrinsics(
            width=self.image_size[0],
            height=self.image_size[1],
            fx=float(K[0, 0]),
            fy=float(K[1, 1]),
            cx=float(K[0, 2]),
            cy=float(K[1, 2]),
            distortion=tuple(float(x) for x in np.pad(d, (0, 5))[:5]),
            camera_id=camera_id or "unknown",
        )


async def collect_and_calibrate(
    rig: Rig,
    settings: CalibratorSettings,
    rng: np.random.Generator,
    *,
    intrinsics: bool = False,
) -> CalibrationOutcome:
    """Collect pose pairs on the rig and solve the hand-eye calibration.

    Goes to the start pose, fixes the corner ordering and the first guess of T_base_cam there,
    draws the scheme's poses (``settings.scheme``: "spread" or the seed's "seed"), and at each
    pose waits for the arm to settle, grabs ``frames_per_pose`` frames, finds the corners in the
    mean IR image, averages depth per corner over the frames and fits the marker pose. A pose
    that cannot be reached, where the board is not found or whose fit is inconsistent is
    replaced by the next draw, at most ``max_replacements`` times. With ``intrinsics`` the IR
    views are also used for Zhang's calibration and every marker pose is refitted with the new
    camera matrix and distortion before the solve.

    Parameters
    ----------
    rig : Rig
    settings : CalibratorSettings
    rng : np.random.Generator
        Draws the poses and seeds the train/test split.
    intrinsics : bool
        Calibrate the intrinsics from the collected views first.

    Returns
    -------
    CalibrationOutcome

    Raises
    ------
    CalibrationError
        Start pose unreachable or board not seen there, fewer than ``min_poses`` good poses,
        or a solve that rejects the data (reason from handeye.calibrate).
    """
    board = bd.Checkerboard(
        settings.board_cols_inner, settings.board_rows_inner, settings.board_square_m
    )
    T_start = start_pose(settings)
    poses = PoseCollection(rig, settings, board)
    log.info("event=calibration_start scheme=%s n_poses=%d", settings.scheme, settings.n_poses)
    await poses.collect_start(T_start)
    n_draws = settings.n_poses - 1 + settings.max_replacements
    try:
        targets = draw_poses(settings, T_start, poses.Y_guess, poses.X_guess, board, n_draws, rng)
    except ValueError as error:
        raise CalibrationError(f"no poses to collect: {error}", poses.diagnostics) from error
    await poses.collect(targets)

    K, dist, intr = np.asarray(poses.K), np.zeros(5), None
    N_list, covs = poses.N, poses.N_cov
    if intrinsics:
        intr, N_list, covs = refit_with_intrinsics(poses, board, settings)
        K, dist = intr.K, intr.dist
    M, N = np.stack(poses.M), np.stack(N_list)
    # the board fit's own uncertainty weighs each pose as its noise is (camera frame)
    N_cov = (
        np.stack(covs)
        if settings.use_board_cov and covs and all(c is not None for c in covs)
        else None
    )
    result, warning = solve(M, N, N_cov, settings, rng, poses.diagnostics)
    return CalibrationOutcome(
        result=result,
        M=M,
        N=N,
        diagnostics=poses.diagnostics,
        K=np.asarray(K),
        dist=np.asarray(dist, dtype=np.float64),
        image_size=poses.image_size,
        intrinsics=intr,
        warning=warning,
        Y_guess=poses.Y_guess,
        N_cov=N_cov,
    )


def start_pose(settings: CalibratorSettings) -> np.ndarray:
    """(4, 4) T_base_flange of the start pose: as set, else the start joints' forward kinematics."""
    if settings.start_T_base_flange is not None:
        return np.array(settings.start_T_base_flange, dtype=np.float64)
    from tmsbot.robot import forward

    return forward(np.asarray(settings.start_joints_rad), settings.model)


def refit_with_intrinsics(
    poses: PoseCollection, board: bd.Checkerboard, settings: CalibratorSettings
) -> tuple[IntrinsicsResult, list[np.ndarray], list[np.ndarray | None]]:
    """Zhang's calibration on the kept poses' corners, every marker pose refitted with it.

    Returns
    -------
    (intrinsics, N, N_cov): the calibration, (4, 4) T_cam_marker and (6, 6) covariance per pose.

    Raises CalibrationError when a pose's fit is inconsistent with the new intrinsics.
    """
    import cv2

    # Views from one stand-off distance cannot separate k3 and tangential terms from the
    # focal length and centre. Measured in simulation (32 spread poses, ideal pinhole):
    # all five terms -> fx 0.4 % off, base->camera 1.6 mm / 0.26 deg; these flags -> fx
    # 0.35 % off, 1.7 mm / 0.10 deg; the camera's own K -> 0.18 mm / 0.01 deg. Prefer the
    # camera's K when it is trustworthy; calibrate intrinsics from dedicated views.
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    obs = poses.observations
    intr = calibrate_intrinsics([o.uv for o in obs], board, poses.image_size, flags=flags)
    log.info("event=intrinsics rms_px=%.3f views=%d", intr.rms_px, len(obs))
    refit: list[np.ndarray] = []
    covs: list[np.ndarray | None] = []
    for i, o in enumerate(obs):
        try:
            pose = fit_marker(o.uv, o.depth_m, intr.K, board, settings, intr.dist)
        except ValueError as error:
            raise CalibrationError(
                f"marker pose {i} inconsistent with the new intrinsics: {error}",
                poses.diagnostics,
            ) from error
        refit.append(pose.T_cam_marker)
        covs.append(pose.cov_cam)
    return intr, refit, covs


def solve(
    M: np.ndarray,
    N: np.ndarray,
    N_cov: np.ndarray | None,
    settings: CalibratorSettings,
    rng: np.random.Generator,
    diagnostics: list[PoseDiagnostic],
) -> tuple[handeye.HandEyeResult, str | None]:
    """The solve and its verdict: :func:`handeye.calibrate` on (n, 4, 4) ``M``, ``N`` and the
    :func:`handeye.warn_narrow` message (or None). Raises CalibrationError when it rejects them."""
    try:
        result = handeye.calibrate(
            M,
            N,
            N_cov=N_cov,
            folds=settings.holdout_folds,
            rng_seed=int(rng.integers(0, 2**31 - 1)),
        )
    except ValueError as error:
        raise CalibrationError(
            f"hand-eye solve rejected {len(M)} poses: {error}", diagnostics
        ) from error
    warning = handeye.warn_narrow(result, settings.want_mm, settings.want_deg)
    log.info(
        "event=calibration_done poses=%d outliers=%d tried=%d heldout_rms_mm=%.3f "
        "heldout_rms_deg=%.3f sigma_mm=%.3f sigma_deg=%.4f warning=%r",
        len(M),
        result.n_outliers,
        len(diagnostics),
        result.heldout_rms_mm,
        result.heldout_rms_deg,
        float(np.linalg.norm(result.sigma_Y[:3])),
        float(np.linalg.norm(result.sigma_Y[3:])),
        warning,
    )
    return result, warning


def solve_pairs(
    M: np.ndarray,
    N: np.ndarray,
    settings: CalibratorSettings,
    rng_seed: int = 0,
    N_cov: np.ndarray | None = None,
) -> tuple[handeye.HandEyeResult, str | None]:
    """Solve recorded pose pairs offline: (result, warn_narrow message or None).

    ``N_cov`` (n, 6, 6) is the marker poses' covariance when the pairs carry it (see
    :func:`handeye.calibrate`).

    Raises ValueError from :func:`handeye.calibrate` when the pairs cannot give an answer.
    """
    result = handeye.calibrate(M, N, N_cov=N_cov, folds=settings.holdout_folds, rng_seed=rng_seed)
    return result, handeye.warn_narrow(result, settings.want_mm, settings.want_deg)
