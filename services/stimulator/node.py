"""stimulator wiring: poses, calibration, target, safety and operator requests in; pulses,
the session's state out. The logic is in the pure rooms: ``protocols`` (what to fire when),
``schedule`` (hold back, pause, resume, abort), ``gate`` (may it fire now; its docstring says
what it reads), ``record`` (where it landed); the device in one ``backend_*`` module.

A pulse's record waits (at most ``max_record_wait_ms``) for the coil and head poses after
the pulse, so its poses are interpolated to the pulse's stamp rather than the newest before
it; its on-target flag is the gate's verdict at the pulse and the recorded error within the
gate's off thresholds.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
from pathlib import Path

import numpy as np

from tmsbot.schemas import CalibrationResult, EStop, HeadPose, Pose, SafetyEvent, Target, now_ns
from tmsbot.schemas.force import Wrench
from tmsbot.schemas.geometry import Transform, invert
from tmsbot.schemas.stimulation import Pulse, PulseError, StimulationRequest, StimulatorState
from tmsbot.services.service import Service
from tmsbot.services.stimulator import device, protocols
from tmsbot.services.stimulator.config import StimulatorSettings
from tmsbot.services.stimulator.device import StimulatorError
from tmsbot.services.stimulator.gate import Gate, GateInputs, GateSettings, Verdict
from tmsbot.services.stimulator.record import interpolate_pose, navigator_error
from tmsbot.services.stimulator.schedule import Due, Schedule

log = logging.getLogger("tmsbot.stimulator")

SAFETY_KEYS = ("motion_compensator/safety", "robot_driver/safety")
#: How often a held-back pulse looks at the gate again, and the external line is polled (s).
POLL_S = 0.001


@dataclasses.dataclass
class _Fired:
    stamp_ns: int
    due: Due | None
    verdict: Verdict
    intensity_pct_mso: float


def device_limits(s: StimulatorSettings) -> protocols.DeviceLimits:
    """The backend's device model, with any limit the settings override."""
    base = {
        "sim": device.SIM,
        "magstim": device.MAGSTIM_200,
        "magventure": device.MAGPRO_R30 if s.magventure_model == "r30" else device.MAGPRO_X100,
        "external": device.MAGPRO_X100,
    }[s.backend]
    overrides = {
        "max_rate_hz": s.max_rate_hz,
        "recharge_full_s": s.recharge_full_s,
        "max_intensity_pct_mso": s.max_intensity_pct_mso,
    }
    return dataclasses.replace(base, **{k: v for k, v in overrides.items() if v is not None})


def make_protocol(name: str, intensity_pct_mso: float) -> protocols.Protocol:
    if name.endswith((".toml", ".json")):
        return protocols.load_protocol(Path(name))
    return protocols.named(name, intensity_pct_mso)


def make_backend(s: StimulatorSettings, limits: protocols.DeviceLimits):
    """The configured backend (real devices' packages are imported only here)."""
    if s.backend == "sim":
        from tmsbot.services.stimulator.backend_sim import SimStimulator

        return SimStimulator(limits)
    if s.backend == "magstim":
        from tmsbot.services.stimulator.backend_magstim import MagstimBackend

        return MagstimBackend(s.serial_port, limits)
    if s.backend == "magventure":
        from tmsbot.services.stimulator.backend_magventure import MagVentureBackend

        return MagVentureBackend(s.serial_port, limits)
    from tmsbot.services.stimulator import backend_external as ext

    if s.external_source == "lsl":
        return ext.LslTriggers(s.lsl_trigger_stream, s.lsl_enable_stream)
    return ext.SerialTriggers(s.serial_port)


class StimulatorService(Service):
    name = "stimulator"
    Settings = StimulatorSettings

    def __init__(self, settings: StimulatorSettings, bus) -> None:
        super().__init__(settings, bus)
        s = settings
        self.limits = device_limits(s)
        self.gate = Gate(
            GateSettings(
                on_mm=s.on_target_mm,
                on_deg=s.on_target_deg,
                off_mm=s.off_target_mm,
                off_deg=s.off_target_deg,
                max_pose_age_ms=s.max_pose_age_ms,
                contact=s.contact,
                force_min_n=s.force_min_n,
                force_max_n=s.force_max_n,
                lookahead_ms=s.gate_lookahead_ms,
            )
        )
        self.backend = None
        self.schedule: Schedule | None = None
        self.state = "idle"
        self.note = ""
        self.protocol_name = ""
        self.intensity_pct_mso = 0.0
        self.pulses = 0
        self.off_target_pulses = 0
        self.limiter = None
        self.verdict = Verdict(False, "no_input: starting")
        self.holds: dict[str, str] = {}
        self.estop = False
        self.T_base_cam: np.ndarray | None = None
        self.coil_hist: collections.deque = collections.deque(maxlen=500)  # (stamp, T_base_coil)
        self.head_hist: collections.deque = collections.deque(maxlen=100)  # (stamp, T_cam_head)
        self.head_state = "NONE"
        self.pending: list[_Fired] = []
        self._wake = asyncio.Event()
        self._pulse_fired = asyncio.Event()  # wakes the record loop; idle, it sleeps

    # ----------------------------------------------------------------- wiring
    async def run(self) -> None:
        b, s = self.bus, self.settings
        self.pulse_pub = b.publisher("stimulator/pulse", Pulse)
        self.state_pub = b.publisher("stimulator/state", StimulatorState)
        self.head_sub = b.subscribe(
            "head_tracker/pose", HeadPose, latest=False, wake=False, maxsize=64
        )
        self.coil_sub = b.subscribe(
            "robot_driver/coil_pose", Transform, latest=False, wake=False, maxsize=512
        )
        self.target_sub = b.subscribe("motion_compensator/target", Target, wake=False)
        self.wrench_sub = b.subscribe("robot_driver/wrench", Wrench, wake=False)
        calib = b.subscribe("calibrator/result", CalibrationResult)
        result = await b.fetch_latest(
            "calibrator/result", CalibrationResult, s.calibration_query_timeout_s
        )
        if result is not None:
            self.T_base_cam = result.T_base_cam.to_matrix()
        self.backend = make_backend(s, self.limits)
        if s.backend == "external":
            from tmsbot.services.stimulator.backend_external import TriggerLimiter

            self.limiter = TriggerLimiter(s.max_trigger_rate_hz or self.limits.max_rate_hz)
            self.state, self.protocol_name = "running", "external"
        else:
            await self._device(self.backend.connect, now_ns())
            if s.autostart:
                await self.start(s.protocol, s.intensity_pct_mso)
        try:
            await asyncio.gather(
                self._serve(calib, self._on_calibration),
                self._serve(
                    b.subscribe("operator/stimulation", StimulationRequest), self._on_request
                ),
                self._serve(b.subscribe("operator/estop", EStop), self._on_estop),
                *(self._serve(b.subscribe(k, SafetyEvent), self._on_safety) for k in SAFETY_KEYS),
                self._external() if s.backend == "external" else self._fire_loop(),
                self._record_loop(),
                self._state_loop(),
            )
        finally:
            self._close_backend()

    async def _serve(self, sub, handler) -> None:
        async for message in sub:
            result = handler(message)
            if asyncio.iscoroutine(result):
                await result

    async def _device(self, fn, *args):
        """A backend call: the simulated one inline, a real device's (blocking serial) in a
        thread. A device error stops the session: nothing more fires."""
        try:
            if self.settings.backend == "sim":
                return fn(*args)
            return await asyncio.wait_for(
                asyncio.to_thread(fn, *args), self.settings.device_timeout_s
            )
        except StimulatorError:
            raise
        except TimeoutError as error:
            raise StimulatorError(
                f"{self.settings.backend}: no answer within {self.settings.device_timeout_s:g} s"
            ) from error
        except Exception as error:  # noqa: BLE001 - a serial link's own errors, named below
            raise StimulatorError(f"{self.settings.backend}: {error!r}") from error

    def _close_backend(self) -> None:
        if self.backend is None:
            return
        try:
            if self.settings.backend != "external":
                self.backend.disarm(now_ns())
            self.backend.close()
        except Exception as error:  # noqa: BLE001 - closing must go on
            log.warning("event=backend_close_failed error=%r", error)

    # ----------------------------------------------------------------- inputs
    def _on_calibration(self, result: CalibrationResult) -> None:
        self.T_base_cam = result.T_base_cam.to_matrix()

    def _on_estop(self, message: EStop) -> None:
        self.estop = message.engaged

    def _on_safety(self, event: SafetyEvent) -> None:
        # A latch's "resume" (kind resume) ends its source's hold; the bus's refusal events
        # ("refuse", and their own "resume" with the refusal's kind) hold nothing.
        if event.action in ("hold", "retract", "stop"):
            self.holds[event.source] = event.kind
        elif event.kind == "resume":
            self.holds.pop(event.source, None)

    async def _on_request(self, request: StimulationRequest) -> None:
        log.info("event=request action=%s protocol=%r", request.action, request.protocol)
        t = now_ns()
        if request.action == "start":
            await self.start(
                request.protocol or self.settings.protocol,
                request.intensity_pct_mso or self.settings.intensity_pct_mso,
            )
        elif self.schedule is not None:
            getattr(self.schedule, request.action)(t)
            self.state = self.schedule.state
            self._wake.set()
        self._publish_state()

    def _update_history(self) -> None:
        for message, _ in self.coil_sub.drain():
            self.coil_hist.append((message.header.stamp_ns, message.pose.to_matrix()))
        for message, _ in self.head_sub.drain():
            self.head_state = message.state
            if message.state == "TRACKING":
                self.head_hist.append((message.header.stamp_ns, message.T_cam_head.to_matrix()))
            else:
                self.head_hist.clear()

    def _target(self) -> np.ndarray | None:
        target = self.target_sub.peek()
        return None if target is None else target.T_head_coil.to_matrix()

    def _force_n(self) -> float | None:
        wrench = self.wrench_sub.peek()
        if wrench is None or now_ns() - wrench.header.stamp_ns > 200e6:
            return None
        return wrench.axial_force_n

    def _coil_at(self, t_ns: int) -> np.ndarray:
        """The arm's coil pose at ``t_ns``, interpolated between the two samples around it
        (searched from the newest: the head pose it is wanted for is recent), else the
        nearest sample."""
        hist = self.coil_hist
        for k in range(len(hist) - 1, 0, -1):
            if hist[k - 1][0] <= t_ns:
                pair = (hist[k - 1], hist[k])
                stamps = np.array([pair[0][0], pair[1][0]])
                return interpolate_pose(stamps, np.stack([pair[0][1], pair[1][1]]), t_ns)[0]
        return hist[0][1] if t_ns < hist[0][0] else hist[-1][1]

    def gate_now(self, t_ns: int) -> Verdict:
        """The gate's verdict on the newest inputs at ``t_ns``."""
        self._update_history()
        T_target = self._target()
        missing = [
            name
            for name, ok in (
                ("calibration", self.T_base_cam is not None),
                ("target", T_target is not None),
                ("coil pose", bool(self.coil_hist)),
                ("head pose", bool(self.head_hist)),
            )
            if not ok
        ]
        err_mm = err_deg = None
        coil_age = head_age = 0.0
        if not missing:
            coil_stamp = self.coil_hist[-1][0]
            head_stamp, T_cam_head = self.head_hist[-1]
            # The coil where it was when the head was last seen: a newer coil pose against
            # an older head pose would read the head's motion since then as coil error.
            T_base_coil = self._coil_at(head_stamp)
            T_head_coil = invert(self.T_base_cam @ T_cam_head) @ T_base_coil
            e = navigator_error(T_head_coil, T_target)
            err_mm, err_deg = e.distance_mm, e.rotation_deg
            coil_age, head_age = (t_ns - coil_stamp) / 1e6, (t_ns - head_stamp) / 1e6
        self.verdict = self.gate.update(
            GateInputs(
                error_mm=err_mm,
                error_deg=err_deg,
                tracking_state=self.head_state,
                coil_age_ms=coil_age,
                head_age_ms=head_age,
                holds=tuple(self.holds),
                estop=self.estop,
                force_n=self._force_n() if self.settings.contact else None,
                missing=", ".join(missing),
                stamp_ns=0 if missing else head_stamp,
            )
        )
        return self.verdict

    # ----------------------------------------------------------------- session
    async def start(self, protocol_name: str, intensity_pct_mso: float) -> None:
        """Start a protocol; one the device cannot deliver is refused (state ``error``, the
        reason in ``detail``) and nothing fires."""
        if self.schedule is not None and self.schedule.state in ("running", "paused"):
            self.note = "start refused: a protocol is already running"
            return
        try:
            protocol = make_protocol(protocol_name, intensity_pct_mso)
            protocols.check_device(protocol, self.limits)
        except (ValueError, OSError) as error:
            self._fail(f"protocol refused: {error}")
            return
        try:
            t = now_ns()
            await self._device(self.backend.arm, t)
            await self._device(self.backend.set_intensity, protocol.intensity_pct_mso, t)
        except StimulatorError as error:
            self._fail(str(error))
            return
        self.schedule = Schedule(protocol, self.settings.hold_policy)
        self.protocol_name, self.intensity_pct_mso = protocol.name, protocol.intensity_pct_mso
        self.schedule.start(max(now_ns(), self.backend.ready_ns()))
        self.state, self.note = "running", ""
        log.info(
            "event=session_start protocol=%s pulses=%d intensity=%g",
            protocol.name,
            protocol.n_pulses,
            protocol.intensity_pct_mso,
        )
        self._wake.set()

    def _fail(self, detail: str) -> None:
        log.error("event=session_error detail=%r", detail)
        self.state, self.note, self.last_error = "error", detail, detail[:512]
        if self.schedule is not None:
            self.schedule.abort(now_ns(), detail)

    async def _fire_loop(self) -> None:
        spin_ns = round(self.settings.spin_ms * 1e6)
        while True:
            sched = self.schedule
            due_ns = None if sched is None else sched.next_due_ns()
            if due_ns is None:
                if sched is not None and sched.state == "done" and self.state == "running":
                    self.state = "done"
                    log.info("event=session_done pulses=%d", sched.fired)
                    self._publish_state()
                self._wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), 0.05)
                continue
            wait_ns = due_ns - now_ns()
            if wait_ns > spin_ns:
                await asyncio.sleep((wait_ns - spin_ns) / 1e9)
                continue  # the schedule may have been paused or aborted meanwhile
            while now_ns() < due_ns:
                pass  # the last ~2 ms: poll the clock, asyncio's sleep wakes late
            t = now_ns()
            verdict = self.gate_now(t)
            due = sched.step(t, verdict.open, verdict.kind)
            if due is None:
                await asyncio.sleep(POLL_S)
                continue
            try:
                stamp = await self._device(self.backend.fire, now_ns())
            except StimulatorError as error:
                self._fail(str(error))
                continue
            sched.fired_one()
            self._add_pending(_Fired(stamp, due, verdict, self.intensity_pct_mso))

    async def _external(self) -> None:
        """External triggers: the enable line follows the gate; each admitted trigger is a
        pulse, recorded with the gate's verdict of that moment (off target if disabled)."""
        while True:
            verdict = self.gate_now(now_ns())
            try:
                self.backend.set_enabled(verdict.open)
                stamps = self.backend.poll()
            except Exception as error:  # noqa: BLE001 - the trigger line is gone
                self._fail(f"external: trigger line lost: {error!r}")
                return
            for stamp in stamps:
                if self.limiter.admit(stamp):
                    self._add_pending(_Fired(stamp, None, verdict, 0.0))
            storm = self.limiter.storm()
            if storm is not None:
                log.error("event=trigger_storm detail=%r", storm)
                self.note, self.last_error = storm, storm
            await asyncio.sleep(POLL_S)

    # ----------------------------------------------------------------- records
    def _add_pending(self, fired: _Fired) -> None:
        self.pending.append(fired)
        self._pulse_fired.set()

    async def _record_loop(self) -> None:
        """Publish each fired pulse once the poses around its stamp have arrived (or waited
        too long). Idle it waits for a pulse: a 5 ms poll of an empty list took CPU from the
        real-time chain below it all session long."""
        max_wait_ns = round(self.settings.max_record_wait_ms * 1e6)
        while True:
            if not self.pending:
                self._pulse_fired.clear()
                await self._pulse_fired.wait()
            await asyncio.sleep(0.005)
            self._update_history()
            t = now_ns()
            newest_coil = self.coil_hist[-1][0] if self.coil_hist else 0
            newest_head = self.head_hist[-1][0] if self.head_hist else 0
            keep = []
            for fired in self.pending:
                bracketed = newest_coil >= fired.stamp_ns and newest_head >= fired.stamp_ns
                if bracketed or t - fired.stamp_ns > max_wait_ns:
                    self.pulse_pub.put(self.pulse_record(fired, t))
                else:
                    keep.append(fired)
            self.pending = keep

    def _history(self, hist) -> tuple[np.ndarray, np.ndarray] | None:
        if not hist:
            return None
        return np.array([h[0] for h in hist]), np.stack([h[1] for h in hist])

    def pulse_record(self, fired: _Fired, t_now_ns: int) -> Pulse:
        """The record of one fired pulse, its poses interpolated to its stamp."""
        s, t = self.settings, fired.stamp_ns
        coil, head, T_target = (
            self._history(self.coil_hist),
            self._history(self.head_hist),
            (self._target()),
        )
        poses: dict[str, Pose] = {}
        error = None
        coil_gap = head_gap = 0.0
        ok = fired.verdict.open
        if coil is not None:
            T_base_coil, gap = interpolate_pose(*coil, t)
            coil_gap = gap / 1e6
            poses["T_base_coil"] = Pose.from_matrix(T_base_coil)
            if self.T_base_cam is not None and head is not None:
                T_cam_head, gap = interpolate_pose(*head, t)
                head_gap = gap / 1e6
                T_cam_coil = invert(self.T_base_cam) @ T_base_coil
                T_head_coil = invert(T_cam_head) @ T_cam_coil
                poses["T_cam_coil"] = Pose.from_matrix(T_cam_coil)
                poses["T_head_coil"] = Pose.from_matrix(T_head_coil)
                if T_target is not None:
                    poses["T_head_target"] = Pose.from_matrix(T_target)
                    e = navigator_error(T_head_coil, T_target)
                    error = PulseError(**dataclasses.asdict(e))
                    ok = (
                        ok
                        and e.distance_mm <= s.off_target_mm
                        and (e.rotation_deg <= s.off_target_deg)
                    )
        ok = ok and error is not None
        self.pulses += 1
        self.off_target_pulses += not ok
        due = fired.due
        position = (-1, -1, -1) if due is None else self.schedule.protocol.position(due.index)
        return Pulse(
            header=self.pulse_pub.header(stamp_ns=t, frame_id="head"),
            index=self.pulses - 1,
            protocol=self.protocol_name,
            backend=s.backend,
            intensity_pct_mso=fired.intensity_pct_mso,
            planned_index=-1 if due is None else due.index,
            train=position[0],
            due_ns=0 if due is None else due.due_ns,
            planned_ns=0 if due is None else due.planned_ns,
            held_ms=0.0 if due is None else due.held_ns / 1e6,
            hold_reason="" if due is None else due.hold_reason,
            enabled=fired.verdict.open,
            on_target=ok,
            gate_reason=fired.verdict.reason[:128],
            error=error,
            tracking_state=self.head_state,
            force_n=self._force_n(),
            coil_pose_gap_ms=coil_gap,
            head_pose_gap_ms=head_gap,
            record_latency_ms=max(0.0, (t_now_ns - t) / 1e6),
            **poses,
        )

    # ----------------------------------------------------------------- state
    async def _state_loop(self) -> None:
        while True:
            self.gate_now(now_ns())
            self._publish_state()
            await asyncio.sleep(self.settings.state_period_s)

    def _publish_state(self) -> None:
        sched = self.schedule
        self.state_pub.put(
            StimulatorState(
                header=self.state_pub.header(stamp_ns=now_ns(), frame_id="none"),
                state=self.state,
                backend=self.settings.backend,
                protocol=self.protocol_name,
                intensity_pct_mso=self.intensity_pct_mso,
                pulses_planned=0 if sched is None else sched.n_pulses,
                pulses_fired=self.pulses if sched is None else sched.fired,
                held_back=dict(sched.held_back) if sched else {},
                skipped=dict(sched.skipped) if sched else {},
                refused_triggers=self.limiter.refused if self.limiter else 0,
                off_target_pulses=self.off_target_pulses,
                gate_open=self.verdict.open,
                gate_reason=self.verdict.reason[:128],
                holding=(sched.holding or "") if sched else "",
                detail=self.note[:512],
            )
        )

    def detail(self) -> dict[str, str]:
        return {}
