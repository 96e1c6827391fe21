"""Head tracking state machine: localise, build the reference, register every frame, judge loss.

Pure: ``HeadTracker.update(depth_mm, stamp_ns)`` takes a frame and its stamp and returns a
TrackResult; no clock, no bus. States:

- ``INITIALISING``: a head is seen; still frames are being averaged into the reference model,
  which defines the tracked head frame H_track once for the whole session (see reference.py).
- ``TRACKING``: the head cloud, cropped around the constant-velocity prediction, is registered
  to the fused reference model M (never to the previous frame), then fused into it
  (reference.FusedReference: noise averages out, surface turned into view is added, regions
  that move against the skull are discounted). H_track stays what the initial reference
  defined: every ``fusion.anchor_every`` frames the initial reference's points are registered
  to the model, giving ``T_model_head``, and the pose reported is
  ``T_cam_head = T_cam_model @ T_model_head``, so a model that creeps does not move H_track.
- ``LOST``: no head, too few head points, a poor fit, or an impossible jump. Every LOST frame
  re-localises the head and tries to re-register it to the SAME reference from several rotation
  hypotheses, so after recovery the pose is again of H_track, not of a new frame.

A camera that moved (camera_motion.py: the still room registered to its reference image) is
flagged on every result (``TrackResult.camera_moved``, ``T_cam_cam0``) whatever the state:
the head poses it reports are then in a camera that is no longer where the calibration put it.

The tracker is the state machine over two parts: the live points it registers
(live_points.py) and the model it keeps current (model_upkeep.py); known objects in view
are blanked or dropped by exclusions.py.

Frames that are empty, all invalid or show no head give LOST (or keep INITIALISING from
restarting), never an exception; only malformed inputs (not a 2-D uint16 image, stamps going
backwards is tolerated) raise ValueError.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from tmsbot.schemas.geometry import rotation_angle_rad, rotation_vector

from .camera_motion import CameraMotionMonitor, CameraMotionSettings
from .cloud import check_depth
from .exclusions import mask_exclusions
from .live_points import LivePoints
from .localise import HeadBox, LocaliseSettings, localise_head
from .model_upkeep import ModelUpkeep
from .reference import (
    FusedReference,
    FusionSettings,
    ReferenceBuilder,
    ReferenceModel,
    ReferenceSettings,
)
from .register import HeadRegistrar, RegisterSettings, Registration, se3_exp
from .segment import MotionSegmenter, SegmentSettings
from .smooth import PoseFilter, SmoothingSettings

INITIALISING = "INITIALISING"
TRACKING = "TRACKING"
LOST = "LOST"


#: The tracker's own motion prediction spans at most this gap (ns); past it, the last pose.
PREDICT_MAX_GAP_NS = 200_000_000


@dataclass(frozen=True)
class TrackerSettings:
    """Tracker parameters (lengths metres, angles radians, speeds per second).

    Attributes
    ----------
    localise, reference, register, fusion : settings of the stages.
    segment : SegmentSettings
        Head/body segmentation (segment.py): the reference keeps the skull and face only (no
        neck, shoulders, headrest, wall), refined while tracking by which pixels stay still
        while the head moves; live points on that still background or below the jaw are
        dropped before registration.
    camera_motion : CameraMotionSettings
        The watch for a camera that moved (camera_motion.py).
    smoothing : SmoothingSettings
        The constant-velocity Kalman filter of the registered poses (smooth.py): the pose
        reported, predicted from and fused with is the filtered one.
    stride : int
        Pixel stride of the live cloud (1 = every pixel; accuracy grows with point count).
    crop_margin_m : float
        Live points farther than ``reference.radius_m + crop_margin_m`` from the predicted
        H_track origin are dropped (background, shoulders).
    min_points : int
        Fewer live head points than this is LOST.
    min_fitness : float
        Fitness (fraction of live points within ``register.inlier_m`` of the reference)
        below this is LOST. Lower than 1 because surface turned into view since the reference
        has no partner.
    max_rmse_m : float
        Point-to-plane RMS residual above this is LOST.
    max_speed_m_s, max_angular_speed_rad_s : float
        A pose change faster than this between consecutive frames is an impossible jump.
    reacquire_yaw_deg, reacquire_pitch_deg : tuple of float
        Rotation hypotheses (about H_track's vertical and horizontal camera axes, applied to
        the last good and the reference rotation) tried when re-acquiring a lost head.
    reacquire_min_fitness : float
        Fitness a re-acquisition must reach (stricter than ``min_fitness``).
    reacquire_coarse_points : int
        The rotation hypotheses are scored on at most this many live points (an even
        subsample); the best is refined on all of them.
    reacquire_max_duty : float
        Re-acquisition takes at most this share of the time while it keeps failing: after a
        failed attempt that computed ``c`` seconds, frames stamped less than ``c / duty``
        seconds after it are LOST without one ("re-acquisition paced"). An attempt on
        every frame took a whole core while the head was hidden behind the calibration board
        (0.2-0.8 s an attempt on a busy machine, at 30 Hz) and starved the event loop.
    first_pose_is_reference : bool
        The frame that completes the reference reports the reference's pose (the mean over
        its still frames) rather than its own registration.
    """

    localise: LocaliseSettings = field(default_factory=LocaliseSettings)
    reference: ReferenceSettings = field(default_factory=ReferenceSettings)
    register: RegisterSettings = field(default_factory=RegisterSettings)
    fusion: FusionSettings = field(default_factory=FusionSettings)
    segment: SegmentSettings = field(default_factory=SegmentSettings)
    camera_motion: CameraMotionSettings = field(default_factory=CameraMotionSettings)
    smoothing: SmoothingSettings = field(default_factory=SmoothingSettings)
    stride: int = 1
    crop_margin_m: float = 0.015
    min_points: int = 600
    min_fitness: float = 0.45
    max_rmse_m: float = 0.003
    max_speed_m_s: float = 0.5
    max_angular_speed_rad_s: float = np.radians(180.0)
    reacquire_yaw_deg: tuple[float, ...] = (0.0, -25.0, 25.0)
    reacquire_pitch_deg: tuple[float, ...] = (0.0, -15.0, 15.0)
    reacquire_min_fitness: float = 0.55
    reacquire_coarse_points: int = 1500
    reacquire_max_duty: float = 0.25
    first_pose_is_reference: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.reacquire_max_duty <= 1.0:
            raise ValueError(f"reacquire_max_duty must be in (0, 1], got {self.reacquire_max_duty}")
        if self.reacquire_coarse_points < 10:
            raise ValueError(
                f"reacquire_coarse_points must be >= 10, got {self.reacquire_coarse_points}"
            )


@dataclass(frozen=True)
class TrackResult:
    """Outcome of one frame.

    Attributes
    ----------
    state : str
        ``"INITIALISING"``, ``"TRACKING"`` or ``"LOST"``.
    T_cam_head : (4, 4) float64 or None
        Pose of H_track in the camera; None unless TRACKING.
    fitness : float
        Registration fitness (0 when none ran).
    inlier_rmse_m : float
        Registration point-to-plane RMS residual, metres (inf when none ran).
    n_points : int
        Live head points used.
    reason : str
        Why the state is what it is (``"ok"``, ``"no head"``, ``"few points"``, ...).
    camera_moved : bool
        The static scene is displaced against its reference: the camera moved since the
        reference was built (and has not come back). Head poses are then of a moved camera.
    T_cam_cam0 : (4, 4) float64 or None
        The camera's displacement: the reference-time camera in the current one (identity
        while it has not moved), None before the static scene is known.
    velocity_cam : (6,) float64 or None
        The pose filter's velocity of H_track (rad/s about the camera axes, a left
        perturbation of R_cam_head, then m/s of its origin in the camera); None unless
        TRACKING with the filter on.
    """

    state: str
    T_cam_head: np.ndarray | None
    fitness: float
    inlier_rmse_m: float
    n_points: int
    reason: str
    camera_moved: bool = False
    T_cam_cam0: np.ndarray | None = None
    velocity_cam: np.ndarray | None = None


class HeadTracker(LivePoints, ModelUpkeep):
    """Tracks one head through depth frames.

    Parameters
    ----------
    intrinsics : object
        Anything with ``fx, fy, cx, cy`` (pixels), e.g. ``tmsbot.sim.kinect.Intrinsics``.
    settings : TrackerSettings, optional
    """

    def __init__(self, intrinsics, settings: TrackerSettings | None = None) -> None:
        self.s = settings or TrackerSettings()
        self.k = (float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx),
                  float(intrinsics.cy))  # fmt: skip
        self._builder = ReferenceBuilder(*self.k, self.s.reference, self.s.segment)
        self.reference: ReferenceModel | None = None
        self.model: FusedReference | None = None
        self._registrar: HeadRegistrar | None = None
        self._anchor_points: np.ndarray | None = None  # initial reference points, H_track
        self._anchor_px: np.ndarray | None = None  # their reference-grid pixels (flat index)
        #: Still background depth on the reference grid (m, 0 unknown), see segment.py.
        self._background: np.ndarray | None = None
        self._segmenter: MotionSegmenter | None = None
        #: Reference-grid pixels found not to be head while tracking (segment.MotionSegmenter).
        self.not_head: np.ndarray | None = None
        #: Pose of H_track in the fused model's frame M (identity until the model moves).
        self.T_model_head = np.eye(4)
        self._T_head_model = np.eye(4)
        self._tracked = 0  # frames tracked since the reference
        #: (points, T_cam_head, depth_mm) of the last accepted frame, fused by
        #: :meth:`fuse_pending` (the frame's image is read again there: segmentation)
        self._pending_fusion: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.state = INITIALISING
        self._last: tuple[int, np.ndarray] | None = None  # (stamp_ns, T_cam_head)
        self._prev: tuple[int, np.ndarray] | None = None
        self._good_R: np.ndarray | None = None
        self._filter = PoseFilter(self.s.smoothing)
        #: Frame stamp (ns) before which no re-acquisition is tried (reacquire_max_duty).
        self._reacquire_after_ns: int | None = None
        cm = self.s.camera_motion
        self._camera = CameraMotionMonitor(self.k, cm) if cm.enabled else None
        #: (depth_mm, exclude) of the last frame, checked for camera motion by fuse_pending
        self._pending_camera: tuple[np.ndarray, tuple] | None = None

    # ------------------------------------------------------------------ helpers
    def _result(self, state, T=None, reg: Registration | None = None, n=0, reason="ok"):
        self.state = state
        cam = self._camera
        filtered = self.s.smoothing.enabled and self._filter.T_cam_head is not None
        return TrackResult(
            state,
            None if T is None else T.copy(),
            0.0 if reg is None else reg.fitness,
            float("inf") if reg is None else reg.inlier_rmse_m,
            n if reg is None else reg.n_points,
            reason,
            cam is not None and cam.moved,
            cam.T_cam_cam0.copy() if cam is not None and cam.ready else None,
            self._filter.velocity.copy() if state == TRACKING and filtered else None,
        )

    def _lose(self, reason: str, reg: Registration | None = None, n: int = 0) -> TrackResult:
        self._last = self._prev = None
        self._filter.reset()
        return self._result(LOST, None, reg, n, reason)

    def _predict(self, stamp_ns: int) -> np.ndarray:
        """Constant-velocity prediction of T_cam_head at ``stamp_ns`` (camera-frame twist).

        Only across a short gap (``PREDICT_MAX_GAP_NS``): after a camera that stalled for
        seconds, the last frame-to-frame step (a few tenths of a millimetre of noise) scaled by
        the gap put registration's start centimetres off, and it converged beside the head.
        """
        t1, T1 = self._last
        if self.s.smoothing.enabled:
            T = self._filter.predict(stamp_ns)
            return T1 if T is None else T
        if self._prev is None:
            return T1
        t0, T0 = self._prev
        dt0, dt1 = t1 - t0, stamp_ns - t1
        if dt0 <= 0 or dt1 <= 0 or dt1 > PREDICT_MAX_GAP_NS or dt0 > PREDICT_MAX_GAP_NS:
            return T1
        a = dt1 / dt0
        w = rotation_vector(T1[:3, :3] @ T0[:3, :3].T) * a
        D = se3_exp(np.concatenate([w, np.zeros(3)]))
        T = np.eye(4)
        T[:3, :3] = D[:3, :3] @ T1[:3, :3]
        T[:3, 3] = T1[:3, 3] + a * (T1[:3, 3] - T0[:3, 3])
        return T

    def _accept(
        self, stamp_ns: int, T: np.ndarray, reg: Registration, p=None, depth_mm=None
    ) -> TrackResult:
        T = self._filter.update(T, stamp_ns, reg.cov_head)
        if p is not None:
            self._pending_fusion = (p, T, depth_mm)
        self._prev = self._last
        self._last = (stamp_ns, T)
        self._good_R = T[:3, :3].copy()
        return self._result(TRACKING, T, reg)

    def _fit_ok(self, reg: Registration, min_fitness: float) -> str | None:
        if reg.fitness < min_fitness:
            return "poor fit"
        if reg.inlier_rmse_m > self.s.max_rmse_m:
            return "high residual"
        return None

    # ------------------------------------------------------------------ states
    def _initialise(self, depth_mm: np.ndarray, stamp_ns: int) -> TrackResult:
        box = localise_head(depth_mm, *self.k, self.s.localise)
        if box is None:
            self._builder.reset()
            return self._result(LOST, reason="no head")
        ready = self._builder.add(depth_mm, box)
        if self._camera is not None:
            # The same still frames as the head's reference (a restart restarts both).
            if self._builder.n == 1:
                self._camera.reset()
            self._camera.add_reference_frame(depth_mm)
        if not ready:
            return self._result(INITIALISING, n=self._builder.n, reason="building reference")
        try:
            self.reference = self._builder.build()
        except ValueError as exc:
            self._builder.reset()
            return self._result(LOST, reason=f"reference failed: {exc}")
        if self._camera is not None:
            self._camera.build(self.reference.T_cam_head0[:3, 3], self.reference.radius_m)
        self._registrar = HeadRegistrar(self.reference, self.s.register)
        ref = self.reference
        if self.s.fusion.enabled:
            self.model = FusedReference(ref, self.s.fusion)
            # Every other point is plenty to pin six degrees of freedom (~1 ms per anchor).
            self._anchor_points = ref.points_head[::2].copy()
            fx, fy, cx, cy = self.k
            q = self._anchor_points + ref.T_cam_head0[:3, 3]
            iu = np.rint(fx * q[:, 0] / q[:, 2] + cx).astype(np.intp) - ref.origin_px[0]
            iv = np.rint(fy * q[:, 1] / q[:, 2] + cy).astype(np.intp) - ref.origin_px[1]
            w = ref.depth_grid_m.shape[1]
            self._anchor_px = np.clip(iv * w + iu, 0, ref.depth_grid_m.size - 1)
        if ref.background_grid_m is not None:
            self._background = ref.background_grid_m.copy()
            self._segmenter = MotionSegmenter(
                ref.origin_px, ref.depth_grid_m.shape, ref.intrinsics, self.s.segment
            )
        res = self._track(depth_mm, stamp_ns, self.reference.T_cam_head0.copy(), check_jump=False)
        if res.state == TRACKING and self.s.first_pose_is_reference:
            # The frame that completes the reference shows the head where its still frames
            # did: their mean pose (T_cam_head0, H_track's definition) is a better estimate of
            # it than this one frame registered alone (noise / sqrt(n_frames)).
            T0 = self.reference.T_cam_head0.copy()
            self._last = (stamp_ns, T0)
            self._filter.reset()
            self._filter.update(T0, stamp_ns)
            res = replace(res, T_cam_head=T0.copy())
        return res

    def _track(
        self,
        depth_mm: np.ndarray,
        stamp_ns: int,
        T_pred: np.ndarray,
        check_jump: bool = True,
        exclude: tuple = (),
    ) -> TrackResult:
        ref = self.reference
        r = ref.radius_m + self.s.crop_margin_m
        p = self._cloud_near(depth_mm, T_pred[:3, 3], r, exclude)
        p = self._head_points(p, T_pred[:3, 3], T_pred)
        if p.shape[0] < self.s.min_points:
            return self._lose("few points", n=p.shape[0])
        reg = self._register(p, T_pred)
        bad = self._fit_ok(reg, self.s.min_fitness)
        if bad:
            return self._lose(bad, reg)
        T = reg.T_cam_head
        if check_jump and self._last is not None:
            t1, T1 = self._last
            dt = (stamp_ns - t1) * 1e-9
            if dt > 0:
                v = np.linalg.norm(T[:3, 3] - T1[:3, 3]) / dt
                w = rotation_angle_rad(T[:3, :3] @ T1[:3, :3].T) / dt
                if v > self.s.max_speed_m_s or w > self.s.max_angular_speed_rad_s:
                    return self._lose("impossible jump", reg)
        return self._accept(stamp_ns, T, reg, p, depth_mm)

    def _reacquire(self, depth_mm: np.ndarray, stamp_ns: int) -> TrackResult:
        box: HeadBox | None = localise_head(depth_mm, *self.k, self.s.localise)
        if box is None:
            return self._result(LOST, reason="no head")
        ref = self._registrar.ref
        centre = box.centre_cam(*self.k)
        p = self._cloud_near(depth_mm, centre, ref.radius_m + 0.05)
        p = self._head_points(p, centre, None)
        if p.shape[0] < self.s.min_points:
            return self._result(LOST, n=p.shape[0], reason="few points")
        p_mean = p.mean(axis=0).astype(np.float64)
        step = -(-p.shape[0] // self.s.reacquire_coarse_points)  # ceil: an even subsample
        p_coarse = p[::step]
        bases = [np.eye(3)] if self._good_R is None else [self._good_R, np.eye(3)]
        best: Registration | None = None
        for R0 in bases:
            for yaw in self.s.reacquire_yaw_deg:
                for pitch in self.s.reacquire_pitch_deg:
                    dR = se3_exp(np.radians([pitch, yaw, 0.0] + [0.0, 0.0, 0.0]))[:3, :3]
                    R = dR @ R0
                    T0 = np.eye(4)
                    T0[:3, :3] = R
                    # Match the live cloud's centroid to the reference's (at the H origin).
                    T0[:3, 3] = p_mean
                    coarse = self._register(
                        p_coarse, T0, max_corr_m=0.04, tukey_k_m=0.02, max_iterations=15
                    )
                    if best is None or coarse.fitness > best.fitness:
                        best = coarse
        fine = self._register(p, best.T_cam_head, max_iterations=30)
        if self._fit_ok(fine, self.s.reacquire_min_fitness):
            return self._result(LOST, reg=fine, reason="re-acquisition failed")
        # Re-track from the re-acquired pose with the normal crop, so the gate is consistent.
        return self._track(depth_mm, stamp_ns, fine.T_cam_head, check_jump=False)

    # ------------------------------------------------------------------ public
    def update(self, depth_mm: np.ndarray, stamp_ns: int, exclude: tuple = ()) -> TrackResult:
        """Process one depth frame.

        Parameters
        ----------
        depth_mm : (H, W) uint16
            Depth in millimetres, 0 = invalid.
        stamp_ns : int
            Measurement time of the frame, nanoseconds.
        exclude : tuple of Exclusion and CapsuleExclusion
            Boxes and capsules whose pixels are blanked before anything else (localisation,
            reference, registration): the coil and the arm. Near the scalp the coil's points
            pull the fit, and since the coil follows the tracked pose that pull feeds back
            into the loop; an arm link beside the head can end up in the reference model.

        Returns
        -------
        TrackResult

        Raises
        ------
        ValueError
            When ``depth_mm`` is not a 2-D uint16 array.
        """
        t0 = time.perf_counter()
        check_depth(depth_mm)
        stamp_ns = int(stamp_ns)
        self.fuse_pending()
        # Checked after the pose is out (fuse_pending), as fusion is; exclusions: arm, coil.
        self._pending_camera = (depth_mm, tuple(exclude))
        cam = self._camera
        if cam is not None and cam.ready and not cam.moved and self.reference is not None:
            # A knock is flagged on the very frame whose pose it moves (a cheap fit, judged on
            # the instant threshold only): the coil is held before it follows.
            centre = None if self._last is None else self._last[1][:3, 3]
            cam.quick_check(depth_mm, centre, self.reference.radius_m, tuple(exclude))
        if self.reference is not None and self._last is not None:
            # Tracking reads only the head's crop: drop the excluded points from those ~3k
            # points rather than blank the image (0.1 instead of 0.8 ms a frame; same points).
            T_pred = self._predict(stamp_ns)
            return self._track(depth_mm, stamp_ns, T_pred, exclude=tuple(exclude))
        depth_mm = mask_exclusions(depth_mm, self.k, tuple(exclude), self._head_region())
        if self.reference is None:
            return self._initialise(depth_mm, stamp_ns)
        if self._reacquire_after_ns is not None and stamp_ns < self._reacquire_after_ns:
            return self._result(LOST, reason="re-acquisition paced")
        res = self._reacquire(depth_mm, stamp_ns)
        if res.state == TRACKING:
            self._reacquire_after_ns = None
        else:
            interval_s = (time.perf_counter() - t0) / self.s.reacquire_max_duty
            self._reacquire_after_ns = stamp_ns + int(interval_s * 1e9)
        return res
