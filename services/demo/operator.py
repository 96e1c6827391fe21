"""The demo's operator: the person at the rig, as a bus client that drives the stages in order.

It does what a clinician or an engineer does by hand: mount the calibration board, start the
calibration, swap in the coil, teach the target, start the approach and watch the tracking. It
reads the simulator's ground truth once, to play the neuronavigation system that says where
the target is on the scalp; every pose the loop acts on comes from calibration and tracking.
"""

from __future__ import annotations

import asyncio
import logging
import re
import time
from collections.abc import Callable
from pathlib import Path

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


_POSE_LINE = re.compile(r"event=pose i=(\d+) n=(\d+) status=(\w+)(?: rms_mm=([\d.]+))?")


class CalibrationProgress:
    """Follows the calibrator's log (``event=pose i=.. n=.. status=.. rms_mm=..`` per pose) and
    says how far the calibration is: pose k of n, and the board-fit residual so far (RMS of the
    per-pose marker fits; the hand-eye residual exists only at the end)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self.rms_mm: list[float] = []
        self.last: tuple[int, int, str] | None = None

    def poll(self) -> str | None:
        """A progress line if a new pose was logged since the last call, else None."""
        try:
            with open(self.path, "rb") as stream:
                stream.seek(self._offset)
                text = stream.read().decode(errors="replace")
        except FileNotFoundError:
            return None
        cut = text.rfind("\n") + 1
        self._offset += len(text[:cut].encode())
        line_out = None
        for match in _POSE_LINE.finditer(text[:cut]):
            i, n, status, rms = match.groups()
            if rms is not None:
                self.rms_mm.append(float(rms))
            self.last = (int(i), int(n), status)
            so_far = ""
            if self.rms_mm:
                rms = (sum(r * r for r in self.rms_mm) / len(self.rms_mm)) ** 0.5
                so_far = f", board fit RMS so far {rms:.2f} mm"
            line_out = f"calibration pose {i} of {n} ({status}){so_far}"
        return line_out


class DemoOperator:
    """Drives the running stack through the demo's stages over the bus."""

    def __init__(
        self,
        bus: Bus,
        progress: Callable[[str], None] = print,
        calibrator_log: Path | None = None,
    ) -> None:
        self.bus = bus
        self.progress = progress
        #: The calibrator's log file: its one line per pose is the calibration's progress.
        self.calibrator_log = calibrator_log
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
        follow = CalibrationProgress(self.calibrator_log) if self.calibrator_log else None
        last_said = 0.0
        while time.monotonic() < deadline:
            line = follow.poll() if follow is not None else None
            # One line every few seconds at most: 36 poses in ~90 s is a line per pose or two.
            if line is not None and time.monotonic() - last_said >= 2.0:
                self.progress(line)
                last_said = time.monotonic()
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

    async def stimulate(
        self, min_duration_s: float, profile: str, max_duration_s: float = 900.0
    ) -> None:
        """Track the head through ``profile`` while the stimulator runs its session (its
        configured protocol): start it, report its progress every 5 s, and stop tracking once
        it is ``done``, ``aborted`` or in ``error`` (and ``min_duration_s`` has passed), or
        after ``max_duration_s``. Raises StageError if the stimulator never says it runs."""
        from tmsbot.schemas.stimulation import StimulationRequest, StimulatorState

        states = self.bus.subscribe("stimulator/state", StimulatorState)
        requests = self.bus.publisher("operator/stimulation")
        await requests.wait_matched(10)
        self.request("head_motion", profile)
        requests.put(StimulationRequest(header=requests.header(now_ns(), "none"), action="start"))
        started = time.monotonic()
        state = None
        while (elapsed := time.monotonic() - started) < max_duration_s:
            await asyncio.sleep(1.0)
            state = states.peek()
            if state is None:
                if elapsed > 10.0:
                    raise StageError("the stimulator sent no state within 10 s of the start")
                continue
            if int(elapsed) % 5 == 0:
                truth = self.truth.peek()
                error = (
                    f"coil error {truth.coil_error_mm:.2f} mm"
                    if truth is not None and truth.coil_error_mm is not None
                    else "coil error n/a"
                )
                held = sum(state.held_back.values())
                self.progress(
                    f"stimulating {elapsed:5.0f} s  {state.state}  {state.pulses_fired}/"
                    f"{state.pulses_planned} pulses, {held} held back  {error}"
                )
            if state.state in ("done", "aborted", "error") and elapsed >= min_duration_s:
                break
        self.request("head_motion", "still")
        self.request("hold")
        last = state.state if state is not None else "no state"
        self.progress(f"stimulation {last}: {state.detail if state is not None else ''}")
        if state is None or state.state != "done":
            raise StageError(f"the stimulation session ended {last}")
