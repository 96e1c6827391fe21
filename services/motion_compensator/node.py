"""motion-compensator wiring: head poses, calibration, target and requests in; goals, the target
and safety events out. The logic, its modes and gates are :class:`compensator.Compensator`."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import numpy as np

from tmsbot.schemas import (
    CalibrationResult,
    CoilGoal,
    EStop,
    HeadPose,
    OperatorRequest,
    Pose,
    SafetyEvent,
    Target,
    Transform,
    Wrench,
    now_ns,
)
from tmsbot.schemas.navigation import NavigationRegistration
from tmsbot.services.motion_compensator.compensator import Compensator
from tmsbot.services.motion_compensator.compensator_io import CoilPose, HeadSample, Output
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings
from tmsbot.services.safety_types import Verdict
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.motion_compensator")

TARGET_REPUBLISH_S = 1.0


class MotionCompensatorService(Service):
    name = "motion-compensator"
    Settings = MotionCompensatorSettings

    def __init__(self, settings: MotionCompensatorSettings, bus) -> None:
        super().__init__(settings, bus)
        self.core = Compensator(settings, now_ns())
        self.coil_sub = None
        #: The tool offset of every goal, a constant: built (and validated) once.
        self._T_flange_coil = Pose.from_matrix(self.core.T_flange_coil)
        #: The newest coil pose message and its matrix, so a message peeked at again is not
        #: converted again.
        self._coil_cache: tuple[Transform, CoilPose] | None = None

    async def run(self) -> None:
        b = self.bus
        self.goal_pub = b.publisher("motion_compensator/goal", CoilGoal)
        self.target_pub = b.publisher("motion_compensator/target", Target)
        self.safety_pub = b.publisher("motion_compensator/safety", SafetyEvent)
        self.coil_sub = b.subscribe("robot_driver/coil_pose", Transform, wake=False)
        poses = b.subscribe("head_tracker/pose", HeadPose)
        calib = b.subscribe("calibrator/result", CalibrationResult)
        requests = b.subscribe("operator/request", OperatorRequest)
        estops = b.subscribe("operator/estop", EStop)
        # Every reading counts for the force loop's integral: queued, not the newest only.
        wrenches = b.subscribe("robot_driver/wrench", Wrench, latest=False, maxsize=64)
        await self._load_calibration()
        plan = []
        if self.settings.target_source == "navigator":
            registrations = b.subscribe("navigator/registration", NavigationRegistration)
            plan = [self._serve(registrations, self.on_registration)]
        await asyncio.gather(
            *plan,
            self._serve(poses, self.on_head_pose),
            self._serve(calib, self.on_calibration),
            self._serve(requests, self.on_request),
            self._serve(estops, lambda m, t: self.core.on_estop(m.engaged, m.reason, t)),
            self._serve(wrenches, self.on_wrench),
            self._ticker(),
        )

    async def _serve(self, sub, handler) -> None:
        async for message in sub:
            t_now_ns = now_ns()
            try:
                self._publish(handler(message, t_now_ns))
            except ValueError as error:  # a bad pose in a valid message: refuse, never die
                self.last_error = str(error)
                self._publish(self.core.refuse(Verdict("invalid", str(error)[:200]), t_now_ns))

    async def _ticker(self) -> None:
        period_s = 1.0 / self.settings.approach_rate_hz
        last_target_s = 0.0
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(period_s)
            self._publish(self.core.on_tick(period_s, now_ns(), self._coil()))
            if (
                self.core.T_head_coil is not None
                and loop.time() - last_target_s > TARGET_REPUBLISH_S
            ):
                last_target_s = loop.time()
                self._publish_target()

    async def _load_calibration(self) -> None:
        s = self.settings
        if s.calibration_file is not None:
            result = CalibrationResult.from_json(Path(s.calibration_file).read_bytes())
        else:
            result = await self.bus.fetch_latest(
                "calibrator/result", CalibrationResult, s.calibration_query_timeout_s
            )
        if result is not None and self.core.T_base_cam is None:
            self.on_calibration(result, now_ns())

    # ----------------------------------------------------------------- messages -> core
    def on_calibration(self, result: CalibrationResult, t_now_ns: int) -> Output:
        T_base_cam = result.T_base_cam.to_matrix()
        if self.core.T_base_cam is None or not np.array_equal(T_base_cam, self.core.T_base_cam):
            log.info("event=calibration version=%d method=%s", result.version, result.method)
        return self.core.on_calibration(T_base_cam, t_now_ns)

    def on_registration(self, reg: NavigationRegistration, t_now_ns: int) -> Output:
        """The navigator's registration: accepted, the target ``T_head_mri @ T_mri_coil``;
        anything else, no target."""
        T = None
        if reg.state == "accepted" and reg.T_head_mri is not None and reg.T_mri_coil is not None:
            T = reg.T_head_mri.to_matrix() @ reg.T_mri_coil.to_matrix()
        reason = f"registration {reg.state}: {reg.reason}" if T is None else ""
        return self.core.on_planned_target(
            T, reg.reference_stamp_ns, reg.header.stamp_ns, t_now_ns, reason[:200]
        )

    def on_request(self, request: OperatorRequest, t_now_ns: int) -> Output:
        log.info("event=request action=%s", request.action)
        T = None if request.T_base_coil is None else request.T_base_coil.to_matrix()
        return self.core.on_request(
            request.action, request.header.stamp_ns, t_now_ns, self._coil(), T_base_coil=T
        )

    def on_head_pose(self, pose: HeadPose, t_now_ns: int) -> Output:
        sample = HeadSample(
            stamp_ns=pose.header.stamp_ns,
            T_cam_head=None if pose.T_cam_head is None else pose.T_cam_head.to_matrix(),
            reference_stamp_ns=pose.reference_stamp_ns,
            state=pose.state,
            source_stamp_ns=pose.header.source_stamp_ns,
            frame_id=pose.header.frame_id,
            camera_moved=pose.camera_moved,
            velocity_cam=None if pose.velocity_cam is None else np.array(pose.velocity_cam),
        )
        return self.core.on_head_pose(sample, t_now_ns, self._coil())

    def on_wrench(self, wrench: Wrench, t_now_ns: int) -> Output:
        w = np.array([*wrench.force_n, *wrench.torque_n_m])
        return self.core.on_wrench(wrench.header.stamp_ns, w, t_now_ns, self._coil())

    def _coil(self) -> CoilPose | None:
        message = self.coil_sub.peek() if self.coil_sub is not None else None
        if message is None:
            return None
        cached = self._coil_cache
        if cached is None or cached[0] is not message:
            cached = self._coil_cache = (
                message,
                CoilPose(message.header.stamp_ns, message.pose.to_matrix()),
            )
        return cached[1]

    # ----------------------------------------------------------------- core -> bus
    def _publish(self, out: Output | None) -> None:
        for g in out.goals if out else ():
            header = self.goal_pub.header(
                stamp_ns=g.stamp_ns, frame_id="base", source_stamp_ns=g.source_stamp_ns
            )
            self.goal_pub.put(
                CoilGoal(
                    header=header,
                    T_base_coil=Pose.from_matrix(g.T_base_coil),
                    T_flange_coil=self._T_flange_coil,
                    mode=g.mode,
                )
            )
        for e in out.events if out else ():
            self.safety_pub.put(
                SafetyEvent(
                    header=self.safety_pub.header(stamp_ns=e.stamp_ns, frame_id="base"),
                    source="motion_compensator",
                    kind=e.kind,
                    action=e.action,
                    detail=e.detail,
                )
            )
        if out and out.target_changed:
            self._publish_target()

    def _publish_target(self) -> None:
        header = self.target_pub.header(stamp_ns=self.core.target_stamp_ns, frame_id="head")
        self.target_pub.put(
            Target(header=header, T_head_coil=Pose.from_matrix(self.core.T_head_coil))
        )

    def detail(self) -> dict[str, str]:
        c = self.core
        counts = ",".join(f"{k}:{v}" for k, v in sorted(c.latch.counts.items()))
        return {
            "mode": c.mode,
            "estop": str(c.estop),
            "goals": str(c.goals),
            "safety_events": str(c.latch.events),
            "refused": counts or "-",
            "holding": c.latch.active or "-",
            "calibrated": str(c.T_base_cam is not None),
            "target": str(c.T_head_coil is not None),
            "force_loop": c.force.state,
            "contact_offset_mm": f"{c.force.dz_m * 1e3:.2f}",
        } | (
            {"contact_force_n": f"{self.settings.contact_force_n:g}"}
            if self.settings.target_mode == "contact"
            else {}
        )
