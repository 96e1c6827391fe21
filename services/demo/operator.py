"""The demo's operator: the person at the rig, as a bus client that drives the stages in order.

It does what a clinician or an engineer does by hand: mount the calibration board, start the
calibration, swap in the coil, teach the target, start the approach and watch the tracking. It
reads the simulator's ground truth once, to play the neuronavigation system that says where
the target is on the scalp; every pose the loop acts on comes from calibration and tracking.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable

from tmsbot.schemas import (
    CalibrationResult,
    CoilGoal,
    HeadPose,
    Health,
    OperatorRequest,
    SimTruth,
    now_ns,
)
from tmsbot.services.bus import Bus

log = logging.getLogger("tmsbot.demo")


class StageError(RuntimeError):
    """A demo stage could not complete; the message says which and why."""


class DemoOperator:
    """Drives the running stack through the demo's stages over the bus."""

    def __init__(self, bus: Bus, progress: Callable[[str], None] = print) -> None:
        self.bus = bus
        self.progress = progress
        self.requests = bus.publisher("operator/request")
        self.calibration = bus.subscribe("calibrator/result", CalibrationResult)
        self.head = bus.subscribe("head_tracker/pose", HeadPose)
        self.goals = bus.subscribe("motion_compensator/goal", CoilGoal)
        self.truth = bus.subscribe("sim/truth/state", SimTruth)
        #: Tracking counts only in a head reference built after this (set when the coil is on).
        self.reference_after_ns = 0

    def request(self, action: str, detail: str = "", **fields) -> None:
        self.requests.put(
            OperatorRequest(
                header=self.requests.header(now_ns(), "base"),
                action=action,
                detail=detail,
                **fields,
            )
        )

    async def wait_for_services(self, services: list[str], timeout_s: float) -> None:
        """Wait until every service has sent a heartbeat."""
        subs = {
            name: self.bus.subscribe(f"{name.replace('-', '_')}/health", Health)
            for name in services
        }
        deadline = time.monotonic() + timeout_s
        waiting = set(services)
        while waiting:
            for name in list(waiting):
                if subs[name].peek() is not None:
                    waiting.discard(name)
            if time.monotonic() > deadline:
                raise StageError(
                    f"no heartbeat within {timeout_s:.0f} s from: {', '.join(sorted(waiting))}"
                )
            await asyncio.sleep(0.2)
        for sub in subs.values():
            sub.close()
        self.progress(f"services up: {', '.join(services)}")

    async def calibrate(self, timeout_s: float, detail: str = "handeye") -> CalibrationResult:
        """Board on the flange, run the calibrator, wait for a result newer than the request."""
        health = self.bus.subscribe("calibrator/health", Health)
        beat = await health.get(timeout=10)
        failed_before = int(beat.detail.get("runs_failed", "0"))
        self.request("mount_tool", "board")
        await asyncio.sleep(1.0)
        started_ns = now_ns()
        self.request("calibrate", detail)
        self.progress(f"calibrating ({detail}) ...")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            beat = health.peek()
            if beat is not None and int(beat.detail.get("runs_failed", "0")) > failed_before:
                raise StageError(f"calibration failed: {beat.last_error}")
            try:
                result = await self.calibration.get(timeout=1.0)
            except TimeoutError:
                continue
            if result.header.stamp_ns >= started_ns:
                sigma = result.sigma_T_base_cam
                self.progress(
                    f"calibrated: {result.n_poses} poses, test residual {result.test.rms_mm:.2f} mm"
                    f" / {result.test.rms_deg:.3f} deg, predicted sigma(T_base_cam) "
                    f"{max(sigma[:3]):.2f} mm / {max(sigma[3:]):.3f} deg"
                )
                return result
        raise StageError(f"calibration gave no result within {timeout_s:.0f} s")

    async def mount_coil(self) -> None:
        """Coil on the flange; then a fresh head reference, with nothing in front of the head."""
        self.request("mount_tool", "coil")
        await asyncio.sleep(1.0)
        self.reference_after_ns = now_ns()
        self.request("rebuild_reference")
        self.progress("coil mounted, head reference rebuilt")

    async def wait_for_tracking(self, timeout_s: float) -> HeadPose:
        """Wait until the head tracker reports TRACKING."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                pose = await self.head.get(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if pose.state == "TRACKING" and pose.reference_stamp_ns >= self.reference_after_ns:
                rmse_mm = pose.inlier_rmse_m * 1e3
                self.progress(f"head tracked: fitness {pose.fitness:.2f}, rmse {rmse_mm:.2f} mm")
                return pose
        last = self.head.peek()
        reason = last.reason if last is not None else "no head pose at all"
        raise StageError(f"head not tracked within {timeout_s:.0f} s ({reason})")

    async def teach_target(self, timeout_s: float = 5.0) -> None:
        """Teach the target where the neuronavigation (the simulator's truth) says it is."""
        truth = await self.truth.get(timeout=timeout_s)
        if truth.T_base_target is None:
            raise StageError("the simulator publishes no target")
        self.requests.put(
            OperatorRequest(
                header=self.requests.header(truth.header.stamp_ns, "base"),
                action="teach_target",
                T_base_coil=truth.T_base_target,
            )
        )
        self.progress("target taught")

    async def approach(self, timeout_s: float) -> None:
        """Ask for the approach and wait until the compensator hands over to tracking."""
        self.request("approach")
        self.progress("approaching the target ...")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                goal = await self.goals.get(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if goal.mode == "track":
                self.progress("on target: tracking")
                return
        raise StageError(f"approach did not reach the target within {timeout_s:.0f} s")

    async def track(self, duration_s: float, profile: str) -> None:
        """Move the head through ``profile`` for ``duration_s`` while the loop follows it."""
        self.request("head_motion", profile)
        started = time.monotonic()
        while (elapsed := time.monotonic() - started) < duration_s:
            await asyncio.sleep(min(5.0, duration_s - elapsed))
            truth = self.truth.peek()
            head = self.head.peek()
            error = (
                f"coil error {truth.coil_error_mm:.2f} mm / {truth.coil_error_deg:.2f} deg"
                if truth is not None and truth.coil_error_mm is not None
                else "coil error n/a"
            )
            state = head.state if head is not None else "no head pose"
            self.progress(
                f"tracking {time.monotonic() - started:5.1f}/{duration_s:.0f} s  {state}  {error}"
            )
        self.request("head_motion", "still")
        self.request("hold")
        self.progress("tracking done")
