"""One navigation session without a bus or a clock: the plan, the frames paired with their head
poses, the registration in use, its slip monitor and the live error.

The node feeds it (``add_frame``), asks it when to register (``cloud_for_registration``),
hands it the fit (``judge``), the re-fits (``slip_update``) and the measured coil
(``live_error``), and publishes what it returns. The registration lives in the tracker's head
frame H of one ``reference_stamp_ns``: a new reference (the tracker restarted) drops it, and
the next frames register again.
"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import invert
from tmsbot.services.navigator.cloud import HeadCloud, expected_R_head_ras, fuse_frames
from tmsbot.services.navigator.head_model import ScalpSurface
from tmsbot.services.navigator.live_error import CoilErrors, OnTarget, coil_errors
from tmsbot.services.navigator.registration import check_registration
from tmsbot.services.navigator.registration_types import (
    Registration,
    RegistrationRefusedError,
    RegistrationSettings,
)
from tmsbot.services.navigator.slip import SlipEvent, SlipMonitor
from tmsbot.services.navigator.targets import PlannedTarget, T_mri_c_m, target_depth_point


@dataclass(frozen=True)
class Verdict:
    """A registration judged: ``state`` accepted or refused, the registration, why, and the
    predicted TRE (mm) at the cortical target and at the coil centre (inf when not known)."""

    state: str
    registration: Registration | None
    reason: str
    tre_target_mm: float
    tre_coil_mm: float
    reference_stamp_ns: int
    cloud: HeadCloud | None = None


class NavigationSession:
    """The navigator's state (module docstring).

    Parameters
    ----------
    scalp : ScalpSurface
        The MRI head model (RAS, mm).
    target : PlannedTarget
        The checked target the coil goes to.
    depth_mm : float
        Depth of its cortical point below the coil centre (mm).
    max_tre_mm : float
        Largest predicted TRE at the cortical target accepted.
    frames, slip_frames : int
        Frames fused for a registration, for a slip re-fit.
    """

    def __init__(
        self,
        scalp: ScalpSurface,
        target: PlannedTarget,
        depth_mm: float = 20.0,
        max_tre_mm: float = 2.0,
        frames: int = 10,
        slip_frames: int = 5,
        crop_radius_m: float = 0.15,
        max_axes_deg: float = 45.0,
        slip_window: int = 4,
        slip_min_mm: float = 1.5,
        settings: RegistrationSettings | None = None,
    ) -> None:
        self.scalp, self.target = scalp, target
        self.depth_mm = float(depth_mm)
        self.max_tre_mm = float(max_tre_mm)
        self.frames, self.slip_frames = int(frames), int(slip_frames)
        self.crop_radius_m = float(crop_radius_m)
        self.max_axes_deg = float(max_axes_deg)
        self.slip_window, self.slip_min_mm = int(slip_window), float(slip_min_mm)
        self.settings = RegistrationSettings() if settings is None else settings
        self.T_mri_coil = T_mri_c_m(target.matsimnibs)
        self.cortex_mm = target_depth_point(target.matsimnibs, self.depth_mm)
        #: (stamp_ns, points cam (n, 3), T_cam_head, intrinsics), newest last.
        self._pairs: collections.deque = collections.deque(maxlen=max(frames, slip_frames) * 3)
        self.reference_stamp_ns: int | None = None
        self.in_use: Verdict | None = None
        self.slip: SlipMonitor | None = None
        self.slipped: SlipEvent | None = None
        self.on_target = OnTarget()
        #: The room's up (robot base +z) in the camera, once the calibration is known.
        self.up_cam: np.ndarray | None = None
        self._last_refit_stamp_ns = 0

    # ----------------------------------------------------------------- frames in
    def add_frame(
        self,
        stamp_ns: int,
        points_cam_m: np.ndarray,
        T_cam_head: np.ndarray,
        reference_ns: int,
        intrinsics: tuple[float, float, float, float, int, int],
    ) -> bool:
        """A depth frame's points (camera frame, m) with the head pose of the same stamp and
        the camera's ``(fx, fy, cx, cy, width, height)``. True when the head reference changed
        (the registration in use, if any, was dropped)."""
        previous = self.reference_stamp_ns
        changed = reference_ns != previous
        if changed:
            self._pairs.clear()
            self.reference_stamp_ns = reference_ns
            self.in_use, self.slip, self.slipped = None, None, None
            self.on_target.reset()
        self._pairs.append((int(stamp_ns), points_cam_m, np.asarray(T_cam_head), intrinsics))
        return changed and previous is not None

    def set_up_from_calibration(self, T_base_cam: np.ndarray) -> None:
        """The room's up (the robot base's +z) in the camera, for the set-up's expected axes."""
        self.up_cam = np.asarray(T_base_cam, dtype=np.float64)[:3, :3].T @ np.array([0, 0, 1.0])

    def _cloud(self, n: int, after_ns: int = 0) -> HeadCloud | None:
        pairs = [p for p in self._pairs if p[0] > after_ns][-n:]
        if len(pairs) < n:
            return None
        cloud = fuse_frames(
            [p[1] for p in pairs], [p[2] for p in pairs], pairs[-1][3], self.crop_radius_m
        )
        return dataclasses.replace(cloud, newest_stamp_ns=pairs[-1][0])

    def cloud_for_registration(self, after_ns: int = 0) -> HeadCloud | None:
        """The fused cloud of the newest ``frames`` frames newer than ``after_ns``, or None
        while there are fewer."""
        return self._cloud(self.frames, after_ns)

    def newest_stamp_ns(self) -> int:
        return self._pairs[-1][0] if self._pairs else 0

    def expected_axes(self, cloud: HeadCloud) -> np.ndarray | None:
        """(3, 3) RAS axes in H the set-up expects, None before the calibration is known."""
        if self.up_cam is None:
            return None
        up_head = cloud.R_head_cam @ self.up_cam
        return expected_R_head_ras(cloud.viewpoint_m, up_head)

    # ----------------------------------------------------------------- registration
    def judge(self, reg: Registration | None, cloud: HeadCloud, error: str = "") -> Verdict:
        """Accept or refuse a fit made on ``cloud`` (``reg`` None: the fit itself refused,
        ``error`` says why). An accepted one goes into use and starts the slip monitor."""
        ref = int(self.reference_stamp_ns or 0)
        if reg is None:
            return Verdict("refused", None, error, np.inf, np.inf, ref, cloud)
        coil_mm = 1e3 * self.T_mri_coil[:3, 3]
        try:
            tre = check_registration(
                reg,
                np.stack([self.cortex_mm, coil_mm]),
                self.max_tre_mm,
                self.settings,
                R_frame_ras_expected=self.expected_axes(cloud),
                max_axes_deg=self.max_axes_deg,
            )
        except RegistrationRefusedError as exc:
            tre = reg.predicted_tre_mm(np.stack([self.cortex_mm, coil_mm]))
            return Verdict("refused", reg, str(exc), float(tre[0]), float(tre[1]), ref, cloud)
        verdict = Verdict("accepted", reg, "", float(tre[0]), float(tre[1]), ref, cloud)
        self.in_use = verdict
        self.slipped = None
        self.slip = SlipMonitor(
            reg.T_frame_mri,
            verdict.tre_target_mm,
            self.cortex_mm[None, :],
            window=self.slip_window,
            min_slip_mm=self.slip_min_mm,
        )
        self._last_refit_stamp_ns = self.newest_stamp_ns()
        return verdict

    @property
    def T_head_mri(self) -> np.ndarray | None:
        """(4, 4) the registration in use (MRI metres into H), None without one."""
        if self.in_use is None or self.slipped is not None:
            return None
        return self.in_use.registration.T_frame_mri

    def T_head_coil_planned(self) -> np.ndarray | None:
        """(4, 4) ``T_head_mri @ T_mri_coil``: the planned coil in H, None without a
        registration in use."""
        T = self.T_head_mri
        return None if T is None else T @ self.T_mri_coil

    # ----------------------------------------------------------------- slip
    def cloud_for_refit(self) -> HeadCloud | None:
        """Fresh frames (none used by the last re-fit) for a slip re-fit, or None."""
        if self.slip is None or self.slipped is not None:
            return None
        return self._cloud(self.slip_frames, self._last_refit_stamp_ns)

    def slip_update(self, refit: Registration | None, stamp_ns: int) -> SlipEvent | None:
        """A re-fit on fresh frames (None: it failed); the slip event when it confirms one."""
        if self.slip is None or self.slipped is not None:
            return None
        self._last_refit_stamp_ns = max(self._last_refit_stamp_ns, int(stamp_ns))
        if refit is None:
            return None
        tre = float(refit.predicted_tre_mm(self.cortex_mm)[0])
        event = self.slip.update(refit.T_frame_mri, tre, stamp_ns)
        if event is not None:
            self.slipped = event
            self.on_target.reset()
        return event

    # ----------------------------------------------------------------- live error
    def live_error(
        self, T_base_cam: np.ndarray, T_cam_head: np.ndarray, T_base_coil: np.ndarray
    ) -> tuple[CoilErrors, bool] | None:
        """The measured coil against the plan and the on-target flag, None without a
        registration in use."""
        planned = self.T_head_coil_planned()
        if planned is None:
            return None
        T_head_coil = invert(T_base_cam @ T_cam_head) @ T_base_coil
        errors = coil_errors(planned, T_head_coil, self.depth_mm)
        return errors, self.on_target.update(errors)
