"""The hand-eye collection procedure against an abstract rig: poses, marker fits, solve, verdict.

The rig (:class:`Rig`) moves the flange and grabs frames; this module decides where to go, turns
each pose's IR and depth frames into a marker pose ``N_i = T_cam_marker`` paired with the
measured flange pose ``M_i = T_base_flange``, replaces poses that fail, and solves
``M_i X = Y N_i`` with :func:`handeye.calibrate`. Every pose tried leaves a
:class:`PoseDiagnostic`, so a failed calibration says which part failed: reach (kinematics),
board detection or marker fit (camera side), or the solve (pose set, consistency of M and N).

Corner ordering: a board with an odd number of inner corners both ways (the default 7 x 5) looks
the same turned 180 deg, and a detector may also report the grid mirrored (starting at another
corner). Each of these four orderings is a symmetry ``S`` of the object points, giving
``T_cam_marker @ S``. The procedure fixes the ordering at the start pose (camera in front of the
printed face, camera mounted upright: ``camera_up_base``) and at every later pose picks the
ordering closest to the prediction ``inv(Y_guess) @ M_i @ X_guess``, so every ``N_i`` refers to
the same physical marker frame.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import asdict, dataclass, field
from typing import Literal, Protocol

import numpy as np

from tmsbot.schemas.geometry import invert, rotation_angle_rad
from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator import handeye, pose_schemes
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.intrinsics import IntrinsicsResult, calibrate_intrinsics

log = logging.getLogger("tmsbot.calibrator")

PoseStatus = Literal["ok", "unreachable", "not_found", "inconsistent"]


class Rig(Protocol):
    """What the procedure needs from a robot with a board on its flange and a fixed camera."""

    async def move_flange(self, T_base_flange: np.ndarray) -> bool:
        """Go to ``T_base_flange`` (4, 4) and wait until settled; False if it could not."""

    async def current_flange(self) -> np.ndarray:
        """(4, 4) measured T_base_flange (robot forward kinematics), metres."""

    async def grab(self, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
        """``n_frames`` frames taken after settling: IR (k, H, W), depth (k, H, W) uint16 mm."""

    def intrinsics(self) -> np.ndarray:
        """(3, 3) camera matrix K of the depth/IR grid, px."""


class CalibrationError(RuntimeError):
    """The procedure could not produce a calibration; the message says why.

    Attributes
    ----------
    diagnostics : list of PoseDiagnostic
        Every pose tried, up to the failure.
    """

    def __init__(self, message: str, diagnostics: list[PoseDiagnostic] | None = None) -> None:
        super().__init__(message)
        self.diagnostics = list(diagnostics or [])


@dataclass
class PoseDiagnostic:
    """What happened at one pose tried.

    Attributes
    ----------
    attempt : int
        Running number of the pose tried (0 = start pose).
    status : "ok", "unreachable", "not_found" or "inconsistent"
    reason : str
        Empty for "ok"; else why the pose was dropped.
    pair_index : int
        Index into M, N of the accepted pair; -1 when dropped.
    rms_mm, reproj_px : float
        Marker fit: 3-D RMS of depth points to the fitted corners (mm), reprojection RMS (px).
    n_valid_depth : int
    ordering : str
        Corner ordering applied ("as_found", "reversed", "rows_flipped", "cols_flipped").
    guess_error_deg : float
        Rotation between the marker pose and the prediction by the first guess (deg).
    target_error_mm : float
        Distance between the goal and the measured flange position (mm).
    """

    attempt: int
    status: PoseStatus
    reason: str = ""
    pair_index: int = -1
    rms_mm: float = float("nan")
    reproj_px: float = float("nan")
    n_valid_depth: int = 0
    ordering: str = ""
    guess_error_deg: float = float("nan")
    target_error_mm: float = float("nan")

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in
                asdict(self).items()}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> PoseDiagnostic:
        return cls(**{k: (float("nan") if v is None else v) for k, v in d.items()})


@dataclass
class Observation:
    """Corners and depth seen at one accepted pose (kept to refit with new intrinsics)."""

    uv: np.ndarray  # (n, 2) px, canonical ordering
    depth_m: np.ndarray  # (n,) m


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


# ---------------------------------------------------------------------------------------------
# corner orderings
# ---------------------------------------------------------------------------------------------


def board_symmetries(board: bd.Checkerboard) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The four corner orderings of a board and the marker-frame symmetry each one means.

    Parameters
    ----------
    board : Checkerboard

    Returns
    -------
    list of (name, perm, S): ``perm`` (n,) int reorders found corners (``uv[perm]``) and
    ``S`` (4, 4) is the rigid symmetry of the object points with
    ``object_points()[perm] == (S @ object_points())`` so the fit on ``uv[perm]`` is
    ``T_cam_marker @ S``.
    """
    idx = np.arange(board.n_corners).reshape(board.rows_inner, board.cols_inner)
    c = board.center()
    out = []
    for name, perm, diag in [
        ("as_found", idx, (1.0, 1.0, 1.0)),
        ("reversed", idx[::-1, ::-1], (-1.0, -1.0, 1.0)),
        ("rows_flipped", idx[::-1, :], (1.0, -1.0, -1.0)),
        ("cols_flipped", idx[:, ::-1], (-1.0, 1.0, -1.0)),
    ]:
        S = np.eye(4)
        S[:3, :3] = np.diag(diag)
        S[:3, 3] = c - S[:3, :3] @ c
        out.append((name, perm.ravel().copy(), S))
    return out


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(rotation_angle_rad(R)))


def start_ordering(
    T_cam_marker: np.ndarray,
    T_base_flange: np.ndarray,
    X_guess: np.ndarray,
    board: bd.Checkerboard,
    camera_up_base: np.ndarray,
) -> tuple[int, np.ndarray]:
    """Choose the corner ordering at the start pose and the first guess of T_base_cam.

    Of the orderings that put the camera in front of the printed face (marker z towards the
    camera), the one whose guess ``Y = T_base_flange @ X_guess @ inv(T_cam_marker @ S)`` has the
    image's up direction (-y of the camera) closest to ``camera_up_base`` wins.

    Returns
    -------
    (k, Y_guess): index into :func:`board_symmetries`, (4, 4) T_base_cam.
    """
    up = np.asarray(camera_up_base, dtype=np.float64)
    up = up / np.linalg.norm(up)
    best = None
    for k, (_, _, S) in enumerate(board_symmetries(board)):
        N = T_cam_marker @ S
        cam_in_marker = invert(N)[:3, 3]
        if cam_in_marker[2] <= 0:
            continue
        Y = T_base_flange @ X_guess @ invert(N)
        score = float(-Y[:3, 1] @ up)
        if best is None or score > best[0]:
            best = (score, k, Y)
    if best is None:  # cannot happen for a finite pose: two orderings always face the camera
        raise ValueError("no corner ordering puts the camera in front of the board")
    return best[1], best[2]


# ---------------------------------------------------------------------------------------------
# one pose
# ---------------------------------------------------------------------------------------------


@dataclass
class _Seen:
    uv: np.ndarray
    depth_m: np.ndarray
    pose: bd.MarkerPose


def analyse_frames(
    ir_frames: np.ndarray,
    depth_frames: np.ndarray,
    K: np.ndarray,
    board: bd.Checkerboard,
    settings: CalibratorSettings,
    dist: np.ndarray | None = None,
) -> _Seen | str:
    """Corners in the mean IR image, depth per corner over the frames, the marker pose.

    Parameters
    ----------
    ir_frames : (k, H, W); depth_frames : (k, H, W) uint16 mm; K : (3, 3)

    Returns
    -------
    _Seen, or a string starting with "not_found:" or "inconsistent:" saying why not.
    """
    ir = np.asarray(ir_frames, dtype=np.float64)
    ir = ir.mean(axis=0) if ir.ndim == 3 else ir
    uv = bd.find_corners(ir, board)
    if uv is None:
        return f"not_found: no {board.cols_inner}x{board.rows_inner} corner grid in the IR image"
    depth_m = bd.sample_depth(depth_frames, uv)
    try:
        pose = _fit(uv, depth_m, K, board, settings, dist)
    except ValueError as error:
        return f"inconsistent: {error}"
    return _Seen(uv, depth_m, pose)


def _fit(uv, depth_m, K, board, settings, dist=None) -> bd.MarkerPose:
    return bd.marker_pose_from_corners(
        uv,
        depth_m,
        K,
        board,
        dist=dist,
        method=settings.marker_method,
        sigma_px=settings.sigma_px,
        sigma_depth_m=settings.sigma_depth_m,
        max_rms_m=settings.max_marker_rms_m,
        max_reproj_px=settings.max_reproj_px,
    )


def _scheme(
    settings: CalibratorSettings,
    T_start: np.ndarray,
    Y_guess: np.ndarray,
    X_guess: np.ndarray,
    board: bd.Checkerboard,
    n: int,
    rng: np.random.Generator,
) -> np.ndarray:
    if settings.scheme == "seed":
        return pose_schemes.seed_scheme(
            T_start,
            n,
            rng,
            max_offset_m=settings.seed_offset_m,
            max_angle_rad=np.radians(settings.seed_angle_deg),
        )
    return pose_schemes.spread_scheme(
        T_start,
        Y_guess,
        n,
        rng,
        max_angle_rad=np.radians(settings.spread_angle_deg),
        board_center_flange_m=X_guess[:3, :3] @ board.center() + X_guess[:3, 3],
        board_normal_flange=X_guess[:3, 2],
        max_offset_m=settings.spread_offset_m,
        max_view_angle_rad=np.radians(settings.spread_view_angle_deg),
        max_spin_rad=np.radians(settings.spread_spin_deg),
    )


def _summary(diagnostics: list[PoseDiagnostic]) -> str:
    counts: dict[str, int] = {}
    for d in diagnostics:
        counts[d.status] = counts.get(d.status, 0) + 1
    parts = [f"{k}={v}" for k, v in sorted(counts.items())]
    reasons = []
    for d in diagnostics:
        if d.status != "ok" and d.reason not in reasons:
            reasons.append(d.reason)
    text = ", ".join(parts)
    if reasons:
        text += "; first reasons: " + " | ".join(reasons[:3])
    return text


# ---------------------------------------------------------------------------------------------
# the procedure
# ---------------------------------------------------------------------------------------------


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
    from tmsbot.robot import forward

    board = bd.Checkerboard(
        settings.board_cols_inner, settings.board_rows_inner, settings.board_square_m
    )
    symmetries = board_symmetries(board)
    X_guess = settings.X_guess()
    if settings.start_T_base_flange is not None:
        T_start = np.array(settings.start_T_base_flange, dtype=np.float64)
    else:
        T_start = forward(np.asarray(settings.start_joints_rad), settings.model)

    diagnostics: list[PoseDiagnostic] = []
    Ms: list[np.ndarray] = []
    Ns: list[np.ndarray] = []
    covs: list[np.ndarray | None] = []
    obs: list[Observation] = []
    K: np.ndarray | None = None
    image_size = (0, 0)
    Y_guess = np.eye(4)

    async def measure(attempt: int, T_goal: np.ndarray, first: bool) -> None:
        nonlocal K, image_size, Y_guess
        diag = PoseDiagnostic(attempt=attempt, status="unreachable")
        diagnostics.append(diag)
        if not await rig.move_flange(T_goal):
            diag.reason = "unreachable: the arm could not go there (no IK solution or timeout)"
            return
        M = np.asarray(await rig.current_flange(), dtype=np.float64)
        diag.target_error_mm = 1000.0 * float(np.linalg.norm(M[:3, 3] - T_goal[:3, 3]))
        ir, depth = await rig.grab(settings.frames_per_pose)
        if K is None:
            K = np.asarray(rig.intrinsics(), dtype=np.float64)
            image_size = (int(np.shape(depth)[-1]), int(np.shape(depth)[-2]))
        seen = await asyncio.to_thread(analyse_frames, ir, depth, K, board, settings)
        if isinstance(seen, str):
            diag.status, diag.reason = seen.split(":", 1)[0], seen  # type: ignore[assignment]
            return
        diag.rms_mm = 1000.0 * seen.pose.rms_m
        diag.reproj_px = seen.pose.reproj_rms_px
        diag.n_valid_depth = seen.pose.n_valid_depth
        N_found = seen.pose.T_cam_marker
        if first:
            k, Y_guess = start_ordering(N_found, M, X_guess, board, settings.camera_up_base)
            err = 0.0
        else:
            N_pred = invert(Y_guess) @ M @ X_guess
            errs = [_angle_deg(N_pred[:3, :3].T @ (N_found @ S)[:3, :3]) for _, _, S in symmetries]
            k = int(np.argmin(errs))
            err = errs[k]
        name, perm, S = symmetries[k]
        diag.ordering, diag.guess_error_deg = name, err
        if err > settings.max_guess_error_deg:
            diag.status = "inconsistent"
            diag.reason = (
                f"inconsistent: marker rotation {err:.1f} deg from the first guess's prediction "
                f"(> {settings.max_guess_error_deg} deg) for every corner ordering"
            )
            return
        diag.status, diag.pair_index = "ok", len(Ms)
        Ms.append(M)
        Ns.append(N_found @ S)
        covs.append(
            None
            if seen.pose.cov_cam is None
            else bd.shift_marker_cov(seen.pose.cov_cam, N_found, S)
        )
        obs.append(Observation(uv=seen.uv[perm], depth_m=seen.depth_m[perm]))

    log.info("event=calibration_start scheme=%s n_poses=%d", settings.scheme, settings.n_poses)
    await measure(0, T_start, first=True)
    if diagnostics[0].status != "ok":
        raise CalibrationError(
            f"start pose failed: {diagnostics[0].reason}; the board must face the camera at "
            "the start pose (settings start_joints_rad / start_T_base_flange)",
            diagnostics,
        )
    log.info(
        "event=start_pose ordering=%s Y_guess_m=%s",
        diagnostics[0].ordering,
        np.round(Y_guess[:3, 3], 3).tolist(),
    )
    n_want = settings.n_poses
    try:
        targets = _scheme(
            settings, T_start, Y_guess, X_guess, board, n_want - 1 + settings.max_replacements, rng
        )
    except ValueError as error:
        raise CalibrationError(f"no poses to collect: {error}", diagnostics) from error
    replaced = 0
    for j, T_goal in enumerate(targets):
        if len(Ms) >= n_want:
            break
        if len(Ms) + len(targets) - j < settings.min_poses:
            log.info("event=giving_up reason=too_few_poses_left good=%d", len(Ms))
            break
        await measure(len(diagnostics), T_goal, first=False)
        d = diagnostics[-1]
        if d.status == "ok":
            log.info(
                "event=pose i=%d n=%d status=ok rms_mm=%.2f reproj_px=%.2f ordering=%s",
                len(Ms),
                n_want,
                d.rms_mm,
                d.reproj_px,
                d.ordering,
            )
        else:
            replaced += 1
            log.info(
                "event=pose i=%d n=%d status=%s replaced=%d/%d reason=%r",
                len(Ms) + 1,
                n_want,
                d.status,
                replaced,
                settings.max_replacements,
                d.reason,
            )
    if len(Ms) < settings.min_poses:
        raise CalibrationError(
            f"too few good poses: {len(Ms)} of {n_want} wanted, need at least "
            f"{settings.min_poses} ({len(diagnostics)} tried: {_summary(diagnostics)})",
            diagnostics,
        )

    dist = np.zeros(5)
    intr: IntrinsicsResult | None = None
    if intrinsics:
        import cv2

        # Views from one stand-off distance cannot separate k3 and tangential terms from the
        # focal length and centre. Measured in simulation (32 spread poses, ideal pinhole):
        # all five terms -> fx 0.4 % off, base->camera 1.6 mm / 0.26 deg; these flags -> fx
        # 0.35 % off, 1.7 mm / 0.10 deg; the camera's own K -> 0.18 mm / 0.01 deg. Prefer the
        # camera's K when it is trustworthy; calibrate intrinsics from dedicated views.
        flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
        intr = calibrate_intrinsics([o.uv for o in obs], board, image_size, flags=flags)
        K, dist = intr.K, intr.dist
        log.info("event=intrinsics rms_px=%.3f views=%d", intr.rms_px, len(obs))
        refit = []
        covs = []
        for i, o in enumerate(obs):
            try:
                pose = _fit(o.uv, o.depth_m, K, board, settings, dist)
                refit.append(pose.T_cam_marker)
                covs.append(pose.cov_cam)
            except ValueError as error:
                raise CalibrationError(
                    f"marker pose {i} inconsistent with the new intrinsics: {error}", diagnostics
                ) from error
        Ns = refit

    M = np.stack(Ms)
    N = np.stack(Ns)
    # the board fit's own uncertainty weighs each pose as its noise is (camera frame)
    N_cov = (
        np.stack(covs)
        if settings.use_board_cov and covs and all(c is not None for c in covs)
        else None
    )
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
    return CalibrationOutcome(
        result=result,
        M=M,
        N=N,
        diagnostics=diagnostics,
        K=np.asarray(K),
        dist=np.asarray(dist, dtype=np.float64),
        image_size=image_size,
        intrinsics=intr,
        warning=warning,
        Y_guess=Y_guess,
        N_cov=N_cov,
    )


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
