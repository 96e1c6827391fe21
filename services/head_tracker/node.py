"""head-tracker wiring: ``camera/depth`` in, one ``head_tracker/pose`` per frame tracked out.

Latest frame wins: the depth subscription keeps only the newest frame, so frames that arrive
while one is tracked are skipped, never queued (counted from gaps in the camera's seq). A frame
older than ``max_frame_age_ms`` when taken up is dropped (``stale``), never tracked. The pose
keeps the frame's stamps (``stamp_ns`` and ``source_stamp_ns``), so latency chains hop by hop.
``operator/request`` ``rebuild_reference`` starts a new reference on the next frame.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

import numpy as np

from tmsbot.robot import link_segments
from tmsbot.schemas import (
    CalibrationResult,
    CameraIntrinsics,
    DepthFrame,
    HeadPose,
    JointState,
    OperatorRequest,
    Pose,
    Transform,
    now_ns,
)
from tmsbot.schemas.geometry import invert, rotation_angle_rad
from tmsbot.services.head_tracker.config import HeadTrackerSettings
from tmsbot.services.head_tracker.exclusions import CapsuleExclusion, Exclusion
from tmsbot.services.head_tracker.tracker import TRACKING, HeadTracker
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.head_tracker")


def depth_mm_of(frame: DepthFrame) -> np.ndarray:
    """(H, W) uint16 millimetres of a depth frame: a view for ``16UC1``, converted for ``32FC1``."""
    if frame.encoding == "16UC1":
        return frame.to_array()
    if frame.encoding == "32FC1":
        m = np.nan_to_num(frame.to_array(), nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(np.rint(m * 1000.0), 0, 65535).astype(np.uint16)
    raise ValueError(f"depth encoding must be 16UC1 or 32FC1, got {frame.encoding}")


def _finite_or_zero(x: float) -> float:
    return float(x) if math.isfinite(x) and x >= 0 else 0.0


def _velocity(result, state: str) -> tuple[float, ...] | None:
    """HeadPose.velocity_cam of a TRACKING result (None without one, or one no head has)."""
    from tmsbot.schemas.tracking import MAX_HEAD_M_S, MAX_HEAD_RAD_S

    v = None if result is None or state != "TRACKING" else result.velocity_cam
    if v is None or not np.all(np.isfinite(v)):
        return None
    if np.abs(v[:3]).max() > MAX_HEAD_RAD_S or np.abs(v[3:]).max() > MAX_HEAD_M_S:
        return None
    return tuple(float(x) for x in v)


def _camera_motion(result) -> dict:
    """The HeadPose fields of the tracker's camera watch (TrackResult.camera_moved and the
    camera's displacement ``T_cam_cam0``: shift in mm, turn in degrees)."""
    if result is None or result.T_cam_cam0 is None:
        return {"camera_moved": bool(result is not None and result.camera_moved)}
    T = result.T_cam_cam0
    return {
        "camera_moved": bool(result.camera_moved),
        "camera_shift_mm": min(_finite_or_zero(1e3 * float(np.linalg.norm(T[:3, 3]))), 1e4),
        "camera_turn_deg": min(
            _finite_or_zero(float(np.degrees(rotation_angle_rad(T[:3, :3])))), 180.0
        ),  # fmt: skip
    }


class HeadTrackerService(Service):
    name = "head-tracker"
    Settings = HeadTrackerSettings

    def __init__(self, settings: HeadTrackerSettings, bus) -> None:
        super().__init__(settings, bus)
        self.tracker_settings = settings.tracker_settings()
        self.tracker: HeadTracker | None = None
        self._k: tuple | None = None  # intrinsics the tracker was made for
        self._last_seq: int | None = None
        self._reference = None  # the tracker's reference model the published H belongs to
        self._reference_stamp_ns = 0
        self.counts = {
            "frames": 0,
            "tracking": 0,
            "initialising": 0,
            "lost": 0,
            "stale": 0,
            "skipped": 0,
            "no_intrinsics": 0,
            "rejected": 0,
            "errors": 0,
            "resets": 0,
        }
        self.state = "none"
        self.last_compute_ns = 0
        self._logged: set[str] = set()
        self.depth_sub = bus.subscribe("camera/depth", DepthFrame)
        self.intrinsics_sub = bus.subscribe("camera/intrinsics", CameraIntrinsics)
        self.request_sub = bus.subscribe("operator/request", OperatorRequest)
        self.coil_sub = bus.subscribe("robot_driver/coil_pose", Transform, wake=False)
        self.joints_sub = bus.subscribe("robot_driver/joint_state", JointState, wake=False)
        self.calibration_sub = bus.subscribe("calibrator/result", CalibrationResult)
        self.T_cam_base: np.ndarray | None = None
        self.pub = bus.publisher("head_tracker/pose", HeadPose)
        box = np.asarray(settings.coil_box_m, dtype=np.float32)
        self._coil_lower, self._coil_upper = box[0::2], box[1::2]

    async def run(self) -> None:
        await asyncio.gather(
            self._track_frames(), self._serve_requests(), self._follow_calibration()
        )

    async def _follow_calibration(self) -> None:
        """T_base_cam from the calibrator: its queryable at start, then its stream."""
        s = self.settings
        if not s.exclude_coil:
            return
        result = await self.bus.fetch_latest(
            "calibrator/result", CalibrationResult, s.calibration_query_timeout_s
        )
        if result is not None:
            self.on_calibration(result)
        async for result in self.calibration_sub:
            self.on_calibration(result)

    def on_calibration(self, result: CalibrationResult) -> None:
        T = result.T_base_cam.to_matrix()
        self.T_cam_base = invert(T)

    def exclusions(self) -> tuple[Exclusion | CapsuleExclusion, ...]:
        """The coil's box and the arm's link capsules in the camera, once the coil pose and the
        calibration are known (the arm's once a joint state is too); () before."""
        coil = self.coil_sub.peek()
        if not self.settings.exclude_coil or coil is None or self.T_cam_base is None:
            return ()
        if coil.header.frame_id != "base":
            return ()
        T_cam_coil = self.T_cam_base @ coil.pose.to_matrix()
        boxes: list = [Exclusion(T_cam_coil, self._coil_lower, self._coil_upper)]
        joints = self.joints_sub.peek()
        if joints is not None and self.settings.arm_link_radius_m > 0:
            # Every link from the upper arm to the flange: an IK branch can put any of them
            # beside the head.
            ends = link_segments(joints.position_rad, joints.model)
            cam = ends @ self.T_cam_base[:3, :3].T + self.T_cam_base[:3, 3]
            r = self.settings.arm_link_radius_m
            boxes += [CapsuleExclusion(a, b, r) for a, b in cam]
        return tuple(boxes)

    async def _track_frames(self) -> None:
        async for frame in self.depth_sub:
            pose = self.pose_for(frame, now_ns())
            if pose is not None:
                self.pub.put(pose)
            if self.tracker is not None:  # off the latency path: after the pose is out
                self.tracker.fuse_pending()

    async def _serve_requests(self) -> None:
        async for request in self.request_sub:
            self.on_request(request)

    def on_request(self, request: OperatorRequest) -> None:
        """``rebuild_reference``: drop the tracker; a new one builds a new reference."""
        if request.action == "rebuild_reference":
            self.tracker = None
            self.counts["resets"] += 1
            log.info("event=rebuild_reference detail=%r", request.detail)

    # ------------------------------------------------------------------ per frame
    def _note(self, kind: str, why: str) -> None:
        self.last_error = why
        if kind not in self._logged:
            self._logged.add(kind)
            log.warning("event=frame_%s detail=%s (further ones counted only)", kind, why)

    def _tracker_for(self, intrinsics: CameraIntrinsics) -> HeadTracker:
        k = (intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy,
             intrinsics.cx, intrinsics.cy)  # fmt: skip
        if self.tracker is None or k != self._k:
            if self.tracker is not None:
                log.info("event=intrinsics_changed new=%s: tracker restarted", k)
            self.tracker = HeadTracker(intrinsics, self.tracker_settings)
            self._k = k
        return self.tracker

    def pose_for(self, frame: DepthFrame, t_now_ns: int) -> HeadPose | None:
        """Track one frame taken up at ``t_now_ns``; None when it is dropped (stale, unusable)."""
        seq = frame.header.seq
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.counts["skipped"] += seq - self._last_seq - 1
        self._last_seq = seq
        age_ms = (t_now_ns - frame.header.stamp_ns) / 1e6
        if age_ms > self.settings.max_frame_age_ms:
            self.counts["stale"] += 1
            self._note("stale", f"frame seq={seq} {age_ms:.0f} ms old")
            return None
        intrinsics = frame.intrinsics or self.intrinsics_sub.peek()
        if intrinsics is None:
            self.counts["no_intrinsics"] += 1
            self._note("no_intrinsics", "depth frame without intrinsics, none on camera/intrinsics")
            return None
        if (intrinsics.width, intrinsics.height) != (frame.width, frame.height):
            self.counts["rejected"] += 1
            self._note("rejected", f"intrinsics {intrinsics.width}x{intrinsics.height} "
                       f"for a {frame.width}x{frame.height} frame")  # fmt: skip
            return None
        try:
            depth_mm = depth_mm_of(frame)
        except ValueError as error:
            self.counts["rejected"] += 1
            self._note("rejected", str(error))
            return None
        self.counts["frames"] += 1
        tracker = self._tracker_for(intrinsics)
        t0 = time.perf_counter_ns()
        try:
            result = tracker.update(depth_mm, frame.header.stamp_ns, self.exclusions())
            T = None if result.state != TRACKING else Pose.from_matrix(result.T_cam_head)
            state, reason = result.state, result.reason
        except Exception as error:  # noqa: BLE001 - a service never dies of one bad frame
            self.counts["errors"] += 1
            self._note("error", f"{type(error).__name__}: {error}")
            self.tracker = None  # its state may be half updated: start again
            result, T, state, reason = None, None, "LOST", f"tracker error: {type(error).__name__}"
        compute_ns = time.perf_counter_ns() - t0
        self.last_compute_ns = compute_ns
        reference = None if self.tracker is None else self.tracker.reference
        if reference is not self._reference:
            self._reference = reference
            self._reference_stamp_ns = 0 if reference is None else frame.header.stamp_ns
        self.state = state
        self.counts[state.lower()] += 1
        return HeadPose(
            header=self.pub.header(
                stamp_ns=frame.header.stamp_ns,
                frame_id="cam",
                source_stamp_ns=frame.header.source_stamp_ns or frame.header.stamp_ns,
            ),
            state=state,
            T_cam_head=T,
            reference_stamp_ns=self._reference_stamp_ns,
            fitness=0.0 if result is None else _finite_or_zero(result.fitness),
            inlier_rmse_m=0.0 if result is None else _finite_or_zero(result.inlier_rmse_m),
            n_points=0 if result is None else int(result.n_points),
            reason=reason[:256],
            compute_ns=compute_ns,
            velocity_cam=_velocity(result, state),
            **_camera_motion(result),
        )

    def detail(self) -> dict[str, str]:
        d = {k: str(v) for k, v in self.counts.items()}
        return d | {"state": self.state, "compute_ms": f"{self.last_compute_ns / 1e6:.2f}"}
