"""The collect step of the hand-eye procedure: at each pose, go there, grab frames, detect the
board and fit its marker pose, fix the corner ordering against the first guess, and keep the pose
pair ``M_i = T_base_flange``, ``N_i = T_cam_marker`` or say why not.

The rig (:class:`Rig`) moves the flange and grabs frames; every pose tried leaves a
:class:`PoseDiagnostic`, so a failed calibration says which part failed: reach (kinematics),
board detection or marker fit (camera side), or the consistency with the first guess.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import asdict, dataclass
from typing import Literal, Protocol

import numpy as np

from tmsbot.schemas.geometry import invert
from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator import detection, pose_schemes
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.orderings import board_symmetries, nearest_ordering, start_ordering

log = logging.getLogger("tmsbot.calibrator")

PoseStatus = Literal["ok", "unreachable", "not_found", "inconsistent"]


class Rig(Protocol):
    """What the collection needs from a robot with a board on its flange and a fixed camera."""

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


def draw_poses(
    settings: CalibratorSettings,
    T_start: np.ndarray,
    Y_guess: np.ndarray,
    X_guess: np.ndarray,
    board: bd.Checkerboard,
    n: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """``n`` (n, 4, 4) T_base_flange goals of the settings' scheme ("seed" or "spread") around
    the start pose; ValueError when the scheme can draw none."""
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


def summary(diagnostics: list[PoseDiagnostic]) -> str:
    """Counts of the poses tried by status and the first three reasons for a drop."""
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


class PoseCollection:
    """The pose pairs collected on a rig so far, and the steps that add one.

    Attributes
    ----------
    diagnostics : list of PoseDiagnostic, every pose tried.
    M, N : lists of (4, 4) T_base_flange and T_cam_marker (canonical ordering) of the kept poses.
    N_cov : list of (6, 6) or None, each kept fit's covariance in the marker frame used.
    observations : list of Observation, the kept poses' corners (to refit with new intrinsics).
    K : (3, 3) or None, the rig's camera matrix, read at the first frames.
    image_size : (width, height) px.
    Y_guess : (4, 4) first guess of T_base_cam, fixed at the start pose.
    """

    def __init__(self, rig: Rig, settings: CalibratorSettings, board: bd.Checkerboard) -> None:
        self.rig, self.settings, self.board = rig, settings, board
        self.symmetries = board_symmetries(board)
        self.X_guess = settings.X_guess()
        self.diagnostics: list[PoseDiagnostic] = []
        self.M: list[np.ndarray] = []
        self.N: list[np.ndarray] = []
        self.N_cov: list[np.ndarray | None] = []
        self.observations: list[Observation] = []
        self.K: np.ndarray | None = None
        self.image_size = (0, 0)
        self.Y_guess = np.eye(4)

    async def collect_start(self, T_start: np.ndarray) -> None:
        """Measure the start pose, which fixes the corner ordering and ``Y_guess``.

        Raises CalibrationError when the start pose fails (the board must face the camera).
        """
        diag = await self.measure(T_start, first=True)
        if diag.status != "ok":
            raise CalibrationError(
                f"start pose failed: {diag.reason}; the board must face the camera at "
                "the start pose (settings start_joints_rad / start_T_base_flange)",
                self.diagnostics,
            )
        log.info(
            "event=start_pose ordering=%s Y_guess_m=%s",
            diag.ordering,
            np.round(self.Y_guess[:3, 3], 3).tolist(),
        )

    async def collect(self, targets: np.ndarray) -> None:
        """Measure the goals ``targets`` (k, 4, 4) in turn until ``n_poses`` are kept; a failed
        pose is replaced by the next goal. Stops early once ``min_poses`` is out of reach.

        Raises CalibrationError with fewer than ``min_poses`` kept.
        """
        n_want, min_poses = self.settings.n_poses, self.settings.min_poses
        replaced = 0
        for j, T_goal in enumerate(targets):
            if len(self.M) >= n_want:
                break
            if len(self.M) + len(targets) - j < min_poses:
                log.info("event=giving_up reason=too_few_poses_left good=%d", len(self.M))
                break
            d = await self.measure(T_goal)
            if d.status == "ok":
                log.info(
                    "event=pose i=%d n=%d status=ok rms_mm=%.2f reproj_px=%.2f ordering=%s",
                    len(self.M),
                    n_want,
                    d.rms_mm,
                    d.reproj_px,
                    d.ordering,
                )
            else:
                replaced += 1
                log.info(
                    "event=pose i=%d n=%d status=%s replaced=%d/%d reason=%r",
                    len(self.M) + 1,
                    n_want,
                    d.status,
                    replaced,
                    self.settings.max_replacements,
                    d.reason,
                )
        if len(self.M) < min_poses:
            raise CalibrationError(
                f"too few good poses: {len(self.M)} of {n_want} wanted, need at least "
                f"{min_poses} ({len(self.diagnostics)} tried: {summary(self.diagnostics)})",
                self.diagnostics,
            )

    async def measure(self, T_goal: np.ndarray, first: bool = False) -> PoseDiagnostic:
        """One pose: arrive, grab, detect, order, check, keep. Returns its diagnostic (also
        appended to :attr:`diagnostics`); the pair is kept only when its status is "ok"."""
        diag = PoseDiagnostic(attempt=len(self.diagnostics), status="unreachable")
        self.diagnostics.append(diag)
        M = await self._arrive(T_goal, diag)
        if M is None:
            return diag
        ir, depth = await self._grab()
        seen = await asyncio.to_thread(
            detection.analyse_frames, ir, depth, self.K, self.board, self.settings
        )
        if isinstance(seen, str):
            diag.status, diag.reason = seen.split(":", 1)[0], seen  # type: ignore[assignment]
            return diag
        diag.rms_mm = 1000.0 * seen.pose.rms_m
        diag.reproj_px = seen.pose.reproj_rms_px
        diag.n_valid_depth = seen.pose.n_valid_depth
        k = self._order(seen.pose.T_cam_marker, M, first, diag)
        if diag.guess_error_deg > self.settings.max_guess_error_deg:
            diag.status = "inconsistent"
            diag.reason = (
                f"inconsistent: marker rotation {diag.guess_error_deg:.1f} deg from the first "
                f"guess's prediction (> {self.settings.max_guess_error_deg} deg) for every "
                "corner ordering"
            )
            return diag
        self._keep(diag, M, seen, k)
        return diag

    async def _arrive(self, T_goal: np.ndarray, diag: PoseDiagnostic) -> np.ndarray | None:
        """Go to ``T_goal``; the measured (4, 4) T_base_flange, or None if it could not."""
        if not await self.rig.move_flange(T_goal):
            diag.reason = "unreachable: the arm could not go there (no IK solution or timeout)"
            return None
        M = np.asarray(await self.rig.current_flange(), dtype=np.float64)
        diag.target_error_mm = 1000.0 * float(np.linalg.norm(M[:3, 3] - T_goal[:3, 3]))
        return M

    async def _grab(self) -> tuple[np.ndarray, np.ndarray]:
        """``frames_per_pose`` IR and depth frames; the first ones give K and the image size."""
        ir, depth = await self.rig.grab(self.settings.frames_per_pose)
        if self.K is None:
            self.K = np.asarray(self.rig.intrinsics(), dtype=np.float64)
            self.image_size = (int(np.shape(depth)[-1]), int(np.shape(depth)[-2]))
        return ir, depth

    def _order(self, N_found: np.ndarray, M: np.ndarray, first: bool, diag: PoseDiagnostic) -> int:
        """The corner ordering of this pose (the start pose also fixes ``Y_guess``); its name
        and the rotation from the first guess's prediction go into ``diag``."""
        if first:
            k, self.Y_guess = start_ordering(
                N_found, M, self.X_guess, self.board, self.settings.camera_up_base
            )
            err = 0.0
        else:
            N_pred = invert(self.Y_guess) @ M @ self.X_guess
            k, err = nearest_ordering(N_found, N_pred, self.symmetries)
        diag.ordering, diag.guess_error_deg = self.symmetries[k][0], err
        return k

    def _keep(self, diag: PoseDiagnostic, M: np.ndarray, seen: detection.Seen, k: int) -> None:
        _, perm, S = self.symmetries[k]
        N_found = seen.pose.T_cam_marker
        diag.status, diag.pair_index = "ok", len(self.M)
        self.M.append(M)
        self.N.append(N_found @ S)
        cov = seen.pose.cov_cam
        self.N_cov.append(None if cov is None else bd.shift_marker_cov(cov, N_found, S))
        self.observations.append(Observation(uv=seen.uv[perm], depth_m=seen.depth_m[perm]))
