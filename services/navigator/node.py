"""navigator wiring: the plan in (files), depth frames and head poses, the calibration and the
coil pose in; the plan, the registration, the live error and slip events out.

At start the head model and the targets are loaded and checked (a refused target: the node
says why on its heartbeat and publishes nothing to act on). Depth frames are paired with the
head pose of the same stamp; once ``register_frames`` pairs of one head reference are in, the
MRI face is registered to their fused cloud without a human (``registration.register_face``,
then ``check_registration``) and the verdict goes out on ``navigator/registration`` (accepted:
``T_head_mri``; refused: why, retried after ``retry_s``). While one is in use, re-fits on
fresh frames feed the slip monitor; a slip is a ``navigator/safety`` event and a ``slipped``
registration (no target until registered again: an operator ``register`` request, or a new
head reference). The live error goes out at ``error_rate_hz``. Fits run in a worker thread.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import time

import numpy as np

from tmsbot.schemas import (
    CalibrationResult,
    DepthFrame,
    HeadPose,
    OperatorRequest,
    Pose,
    SafetyEvent,
    Transform,
    now_ns,
)
from tmsbot.schemas.navigation import (
    NavigationError,
    NavigationPlan,
    NavigationRegistration,
    PlannedCoil,
    ScalpMesh,
)
from tmsbot.services.navigator.cloud import back_project
from tmsbot.services.navigator.config import NavigatorSettings
from tmsbot.services.navigator.session import NavigationSession, Verdict
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.navigator")

PLAN_REPUBLISH_S = 1.0
#: The drawn scalp goes with every this many plans (5 s).
SCALP_REPUBLISH_EVERY = 5


def load_plan(s: NavigatorSettings):
    """(scalp, checked targets, index of the active one) from the settings' files.

    Raises
    ------
    ValueError
        No head model or target file, a file that cannot be read, a refused target, an
        unknown ``target_name``.
    """
    from tmsbot.services.navigator.head_files import load_head_model
    from tmsbot.services.navigator.targets import checked, load_targets

    if s.head_model is None or s.target_file is None:
        raise ValueError("no plan: set head_model and target_file (TMSBOT_NAVIGATOR_*)")
    scalp = load_head_model(s.head_model, step_size=s.marching_cubes_step)
    targets = checked(load_targets(s.target_file), scalp, s.expected_side)
    names = [t.name for t in targets]
    if s.target_name and s.target_name not in names:
        raise ValueError(f"target {s.target_name!r} is not in the plan ({', '.join(names)})")
    # Warm up while no head is seen yet: open3d's import and first ICP cost ~1-2 s, which the
    # first registration would otherwise wait for.
    import open3d  # noqa: F401

    return scalp, targets, names.index(s.target_name) if s.target_name else 0


class NavigatorService(Service):
    name = "navigator"
    Settings = NavigatorSettings

    def __init__(self, settings: NavigatorSettings, bus) -> None:
        super().__init__(settings, bus)
        self.session: NavigationSession | None = None
        self.plan: NavigationPlan | None = None
        self.T_base_cam: np.ndarray | None = None
        self.counts = collections.Counter()
        self.last: NavigationRegistration | None = None
        self._frames: collections.OrderedDict[int, DepthFrame] = collections.OrderedDict()
        self._register_now = asyncio.Event()
        self.depth_sub = bus.subscribe("camera/depth", DepthFrame, callback=self._on_depth)
        self.pose_sub = bus.subscribe("head_tracker/pose", HeadPose)
        self.calibration_sub = bus.subscribe("calibrator/result", CalibrationResult)
        self.coil_sub = bus.subscribe("robot_driver/coil_pose", Transform, wake=False)
        self.request_sub = bus.subscribe("operator/request", OperatorRequest)
        self.plan_pub = bus.publisher("navigator/plan", NavigationPlan)
        self.registration_pub = bus.publisher("navigator/registration", NavigationRegistration)
        self.error_pub = bus.publisher("navigator/error", NavigationError)
        self.scalp_pub = bus.publisher("navigator/scalp", ScalpMesh)
        self.scalp: ScalpMesh | None = None
        self.safety_pub = bus.publisher("navigator/safety", SafetyEvent)

    # ----------------------------------------------------------------- inputs
    def _on_depth(self, frame: DepthFrame, recv_ns: int) -> None:
        # zenoh's thread: keep the frame for its head pose, nothing else.
        self._frames[frame.header.stamp_ns] = frame
        while len(self._frames) > 45:
            self._frames.popitem(last=False)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        s = self.settings
        try:
            scalp, targets, active = await loop.run_in_executor(None, load_plan, s)
        except ValueError as error:
            self.last_error = str(error)[:500]
            self.degraded = True
            log.error("event=plan_refused detail=%s", error)
            await asyncio.Event().wait()  # alive, saying why on the heartbeat; nothing to act on
        target = targets[active]
        self.session = NavigationSession(
            scalp, target, s.tre_depth_mm, s.max_tre_mm, s.register_frames, s.slip_frames,
            s.crop_radius_m, s.max_axes_deg, s.slip_window, s.slip_min_mm,
        )  # fmt: skip
        self.plan = self._plan_message(scalp, targets, active)
        self.scalp = await loop.run_in_executor(None, self._scalp_message, scalp)
        log.info("event=plan head_model=%s target=%s", scalp.source, target.name)
        await asyncio.gather(
            self._republish_plan(),
            self._pair_poses(),
            self._follow_calibration(),
            self._serve_requests(),
            self._register_loop(),
            self._error_loop(),
        )

    def _plan_message(self, scalp, targets, active: int) -> NavigationPlan:
        from tmsbot.services.navigator.head_model import face_check
        from tmsbot.services.navigator.targets import T_mri_c_m, target_depth_point

        face = face_check(scalp)
        depth = self.settings.tre_depth_mm
        return NavigationPlan(
            header=self.plan_pub.header(now_ns(), "mri"),
            head_model=str(scalp.source)[:512],
            vertices=len(scalp.vertices_mm),
            has_nose=bool(face.has_nose),
            defaced=bool(face.defaced),
            usable_for_registration=face.usable[:512],
            targets=[
                PlannedCoil(
                    name=(t.name or "target")[:64],
                    source=t.source[:256],
                    matsimnibs=tuple(np.asarray(t.matsimnibs, float).ravel().tolist()),
                    T_mri_coil=Pose.from_matrix(T_mri_c_m(t.matsimnibs)),
                    cortex_mm=tuple(target_depth_point(t.matsimnibs, depth).tolist()),
                    depth_mm=depth,
                )
                for t in targets
            ],
            active=active,
        )

    def _scalp_message(self, scalp) -> ScalpMesh:
        from tmsbot.services.navigator.drawn_scalp import scalp_message

        return scalp_message(self.scalp_pub.header(now_ns(), "mri"), scalp)

    async def _republish_plan(self) -> None:
        n = 0
        while True:
            self.plan_pub.put(self.plan.model_copy(update={"header": self.plan_pub.header(
                now_ns(), "mri")}))  # fmt: skip
            if n % SCALP_REPUBLISH_EVERY == 0:  # for viewers only, and ~240 kB: less often
                header = self.scalp_pub.header(now_ns(), "mri")
                self.scalp_pub.put(self.scalp.model_copy(update={"header": header}))
            n += 1
            if self.last is not None:  # late joiners (the compensator restarted) get it too
                # A new header (seq) each time: a stream's repeated seq is refused as replayed.
                header = self.registration_pub.header(self.last.header.stamp_ns, "head")
                self.registration_pub.put(self.last.model_copy(update={"header": header}))
            await asyncio.sleep(PLAN_REPUBLISH_S)

    async def _pair_poses(self) -> None:
        async for pose in self.pose_sub:
            if pose.state != "TRACKING" or pose.T_cam_head is None:
                continue
            frame = self._frames.get(pose.header.stamp_ns)
            if frame is None:
                self.counts["unpaired"] += 1
                continue
            k = frame.intrinsics
            if k is None:
                self.counts["no_intrinsics"] += 1
                continue
            depth = frame.to_array() if frame.encoding == "16UC1" else None
            if depth is None:
                self.counts["not_16uc1"] += 1
                continue
            points = back_project(depth, k.fx, k.fy, k.cx, k.cy)
            changed = self.session.add_frame(
                pose.header.stamp_ns,
                points,
                pose.T_cam_head.to_matrix(),
                pose.reference_stamp_ns,
                (k.fx, k.fy, k.cx, k.cy, k.width, k.height),
            )
            self.counts["paired"] += 1
            if changed:
                log.info("event=new_head_reference: registering again")
                self._publish_registration(None, "registering", "new head reference")

    async def _follow_calibration(self) -> None:
        result = await self.bus.fetch_latest("calibrator/result", CalibrationResult, 2.0)
        if result is not None:
            self._on_calibration(result)
        async for result in self.calibration_sub:
            self._on_calibration(result)

    def _on_calibration(self, result: CalibrationResult) -> None:
        self.T_base_cam = result.T_base_cam.to_matrix()
        self.session.set_up_from_calibration(self.T_base_cam)

    async def _serve_requests(self) -> None:
        async for request in self.request_sub:
            if request.action == "register":
                log.info("event=register_requested")
                self._register_now.set()

    # ----------------------------------------------------------------- registration
    async def _register_loop(self) -> None:
        from tmsbot.services.navigator.registration import register_face
        from tmsbot.services.navigator.registration_types import RegistrationRefusedError

        loop = asyncio.get_running_loop()
        s, session = self.settings, self.session
        after_ns, next_try = 0, 0.0
        while True:
            await asyncio.sleep(0.1)
            if self._register_now.is_set():
                self._register_now.clear()
                session.in_use, session.slip, session.slipped = None, None, None
                after_ns, next_try = session.newest_stamp_ns(), 0.0
                self._publish_registration(None, "registering", "operator request")
            if session.T_head_mri is not None or session.slipped is not None:
                await self._slip_step(loop, register_face)
                continue
            if time.monotonic() < next_try:
                continue
            cloud = session.cloud_for_registration(after_ns)
            if cloud is None:
                continue
            ref = session.reference_stamp_ns
            t0 = time.perf_counter()
            try:
                reg = await loop.run_in_executor(
                    None, lambda c=cloud, r=ref: register_face(
                        session.scalp, c.points_m, viewpoint_m=c.viewpoint_m,
                        cancel=lambda: r != session.reference_stamp_ns,
                    )
                )  # fmt: skip
                error = ""
            except RegistrationRefusedError as exc:
                reg, error = None, str(exc)
            duration_s = time.perf_counter() - t0
            if ref != session.reference_stamp_ns:
                # The reference changed during the fit: it is of another H (stopped early).
                log.info("event=registration_dropped after_s=%.2f: new head reference", duration_s)
                continue
            verdict = session.judge(reg, cloud, error)
            self.counts[verdict.state] += 1
            after_ns = session.newest_stamp_ns()
            log.info(
                "event=registration state=%s rms_mm=%.2f tre_mm=%.2f duration_s=%.2f reason=%s",
                verdict.state, reg.surface_rms_mm if reg else float("nan"),
                verdict.tre_target_mm, duration_s, verdict.reason or "-",
            )  # fmt: skip
            self._publish_registration(verdict, verdict.state, verdict.reason, duration_s)
            if verdict.state != "accepted":
                self.last_error = verdict.reason[:500]
                next_try = time.monotonic() + s.retry_s

    async def _slip_step(self, loop, register_face) -> None:
        """One re-fit on fresh frames for the slip monitor, paced by ``slip_period_s``."""
        s, session = self.settings, self.session
        if s.slip_period_s <= 0 or session.slipped is not None:
            await asyncio.sleep(0.5)
            return
        cloud = session.cloud_for_refit()
        if cloud is None:
            return
        t0 = time.monotonic()
        ref, in_use = session.reference_stamp_ns, session.T_head_mri
        try:
            refit = await loop.run_in_executor(
                None, lambda: register_face(session.scalp, cloud.points_m, T_init=in_use,
                                            viewpoint_m=cloud.viewpoint_m)
            )  # fmt: skip
        except ValueError:
            refit = None
        if ref != session.reference_stamp_ns or session.T_head_mri is None:
            return
        self.counts["refits"] += 1
        event = session.slip_update(refit, session.newest_stamp_ns())
        if event is not None:
            self.counts["slips"] += 1
            log.warning("event=slip drift_mm=%.2f limit_mm=%.2f", event.drift_mm, event.limit_mm)
            self.safety_pub.put(
                SafetyEvent(
                    header=self.safety_pub.header(now_ns(), "head"),
                    source="navigator",
                    kind="slip",
                    action="hold",
                    detail=event.reason[:512],
                )
            )
            self._publish_registration(session.in_use, "slipped", event.reason)
        await asyncio.sleep(max(0.0, s.slip_period_s - (time.monotonic() - t0)))

    def _publish_registration(
        self, verdict: Verdict | None, state: str, reason: str, duration_s: float = 0.0
    ) -> None:
        session = self.session
        reg = verdict.registration if verdict is not None else None
        accepted = state == "accepted"
        cloud = verdict.cloud if verdict is not None else None

        def finite(x: float) -> float:
            return float(x) if np.isfinite(x) else 0.0

        message = NavigationRegistration(
            header=self.registration_pub.header(now_ns(), "head"),
            state=state,
            reason=reason[:512],
            reference_stamp_ns=int(session.reference_stamp_ns or 0),
            T_head_mri=Pose.from_matrix(reg.T_frame_mri) if accepted else None,
            T_mri_coil=Pose.from_matrix(session.T_mri_coil),
            target_name=(session.target.name or "target")[:64],
            surface_rms_mm=min(finite(reg.surface_rms_mm), 1e4) if reg else 0.0,
            inlier_fraction=finite(reg.inlier_fraction) if reg else 0.0,
            predicted_tre_target_mm=min(finite(verdict.tre_target_mm), 1e4) if verdict else 0.0,
            predicted_tre_coil_mm=min(finite(verdict.tre_coil_mm), 1e4) if verdict else 0.0,
            frames=cloud.frames if cloud is not None else 0,
            points=len(cloud.points_m) if cloud is not None else 0,
            duration_s=min(duration_s, 3600.0),
            cloud_stamp_ns=cloud.newest_stamp_ns if cloud is not None else 0,
        )
        self.last = message
        self.registration_pub.put(message)

    # ----------------------------------------------------------------- live error
    async def _error_loop(self) -> None:
        period_s = 1.0 / self.settings.error_rate_hz
        while True:
            await asyncio.sleep(period_s)
            pose, coil = self.pose_sub.peek(), self.coil_sub.peek()
            if (
                self.T_base_cam is None
                or pose is None
                or pose.T_cam_head is None
                or coil is None
                or coil.header.frame_id != "base"
                or pose.reference_stamp_ns != self.session.reference_stamp_ns
            ):
                continue
            out = self.session.live_error(
                self.T_base_cam, pose.T_cam_head.to_matrix(), coil.pose.to_matrix()
            )
            if out is None:
                continue
            e, on = out
            self.error_pub.put(
                NavigationError(
                    header=self.error_pub.header(pose.header.stamp_ns, "head"),
                    reference_stamp_ns=pose.reference_stamp_ns,
                    target_name=(self.session.target.name or "target")[:64],
                    target_error_mm=min(e.target_error_mm, 1e4),
                    coil_error_mm=min(e.coil_error_mm, 1e4),
                    depth_offset_mm=float(np.clip(e.depth_offset_mm, -1e4, 1e4)),
                    angle_from_normal_deg=e.angle_from_normal_deg,
                    handle_angle_deg=e.handle_angle_deg,
                    on_target=on,
                )
            )

    def detail(self) -> dict[str, str]:
        session = self.session
        d = {k: str(v) for k, v in self.counts.items()}
        if session is None:
            return d | {"plan": "none"}
        last = self.last
        return d | {
            "plan": session.target.name or "target",
            "registration": last.state if last is not None else "waiting",
            "tre_mm": f"{last.predicted_tre_target_mm:.2f}" if last is not None else "-",
            "on_target": str(session.on_target.on),
        }
