"""Tests of services/stimulator/node.py: a real stimulator process on a loopback bus, fed by
fake upstream publishers (poses on target, then off, then on again), its pulses recorded by a
real recorder process and read back; with the external backend, pulses come as LSL markers
from a stand-in stimulator: one fired while the gate is closed is recorded off target, and a
trigger storm is refused with a clear error."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import time
import uuid

import numpy as np
import pytest

from tmsbot.schemas import (
    CalibrationResult,
    Header,
    HeadPose,
    Pose,
    SafetyEvent,
    Target,
    Transform,
)
from tmsbot.schemas.stimulation import Pulse, StimulationRequest, StimulatorState
from tmsbot.services.bus import Bus
from tmsbot.services.recorder.pulse_report import pulse_summary, split_messages
from tmsbot.services.stimulator import export
from tmsbot.services.stimulator.emulators import MagVentureEmulator, PtyDevice

from support import endpoints, fixed_calibration, ready, tmsbot_command

T_BASE_CAM = np.array([[0, 0, 1, -0.3], [-1, 0, 0, 0.6], [0, -1, 0, 0.4], [0, 0, 0, 1.0]])
T_CAM_HEAD = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.8], [0, 0, 0, 1.0]])
T_HEAD_TARGET = np.array([[1, 0, 0, 0.0], [0, -1, 0, 0.0], [0, 0, -1, 0.125], [0, 0, 0, 1.0]])

PROTOCOL = """
name = "test10hz"
intensity_pct_mso = 40
bursts_per_train = 30
burst_rate_hz = 10
"""


def calibration(header: Header) -> CalibrationResult:
    return fixed_calibration(T_BASE_CAM, header)


class Rig:
    """Fake upstream: head poses at 30 Hz, the arm's coil pose at 125 Hz, the target and the
    calibration once a second; ``offset_m`` moves the coil off its target along x."""

    def __init__(self, bus: Bus) -> None:
        self.head = bus.publisher("head_tracker/pose")
        self.coil = bus.publisher("robot_driver/coil_pose")
        self.target = bus.publisher("motion_compensator/target")
        self.calib = bus.publisher("calibrator/result")
        self.offset_m = 0.0

    async def run(self) -> None:
        tick = 0
        while True:
            t = time.time_ns()
            if tick % 125 == 0:
                self.calib.put(calibration(self.calib.header(t, "base")))
                self.target.put(
                    Target(
                        header=self.target.header(t, "head"),
                        T_head_coil=Pose.from_matrix(T_HEAD_TARGET),
                    )
                )
            if tick % 4 == 0:
                self.head.put(
                    HeadPose(
                        header=self.head.header(t, "cam"),
                        state="TRACKING",
                        T_cam_head=Pose.from_matrix(T_CAM_HEAD),
                    )
                )
            T = T_BASE_CAM @ T_CAM_HEAD @ T_HEAD_TARGET
            T[0, 3] += self.offset_m
            self.coil.put(
                Transform(
                    header=self.coil.header(t, "base"),
                    parent_frame="base",
                    child_frame="coil",
                    pose=Pose.from_matrix(T),
                )
            )
            tick += 1
            await asyncio.sleep(0.008)


@pytest.mark.slow
def test_pulses_fire_on_target_are_held_back_off_target_and_are_recorded(
    listen_settings, port, processes, tmp_path
):
    protocol = tmp_path / "p.toml"
    protocol.write_text(PROTOCOL)
    mcap = tmp_path / "session.mcap"

    async def main():
        async with Bus(listen_settings, "test") as bus:
            pulses = bus.subscribe("stimulator/pulse", Pulse, latest=False)
            states = bus.subscribe("stimulator/state", StimulatorState)
            health = bus.subscribe("stimulator/health")
            recorder_health = bus.subscribe("recorder/health")
            request = bus.publisher("operator/stimulation")
            safety = bus.publisher("robot_driver/safety")
            rig = Rig(bus)
            feeder = asyncio.create_task(rig.run())
            processes.tmsbot("stimulator", "run", *endpoints(port), "--set", f"protocol={protocol}")
            recorder = processes.tmsbot(
                "run",
                "recorder",
                "--set",
                f"path={mcap}",
                "--set",
                "flush_period_s=0.2",
                *endpoints(port),
            )
            await ready(health)
            await ready(recorder_health)
            await request.wait_matched(10)

            # Refused before anything fires: above the device's intensity.
            request.put(
                StimulationRequest(
                    header=request.header(time.time_ns(), "none"),
                    action="start",
                    protocol="itbs",
                    intensity_pct_mso=95,
                )
            )
            state = await wait_state(states, lambda s: s.state == "error")
            assert "recharges in 22.6 ms" in state.detail and state.pulses_fired == 0

            request.put(
                StimulationRequest(header=request.header(time.time_ns(), "none"), action="start")
            )
            got: list[Pulse] = []
            await take(pulses, got, 8)
            rig.offset_m = 0.003  # 3 mm off: the gate closes (off above 1.5 mm)
            await asyncio.sleep(0.6)
            while (late := pulses.poll()) is not None:  # fired before the coil moved, if any
                got.append(late)
            n_off = len(got)
            rig.offset_m = 0.0
            await take(pulses, got, 16)
            # A safety hold from the driver holds pulses back until its latch resumes.
            now = time.time_ns()
            safety.put(
                SafetyEvent(
                    header=safety.header(now, "base"),
                    source="robot_driver",
                    kind="stale",
                    action="hold",
                    detail="test",
                )
            )
            await asyncio.sleep(0.5)
            safety.put(
                SafetyEvent(
                    header=safety.header(time.time_ns(), "base"),
                    source="robot_driver",
                    kind="resume",
                    action="resume",
                )
            )
            await take(pulses, got, 30)
            state = await wait_state(states, lambda s: s.state == "done")
            feeder.cancel()
            await asyncio.sleep(1.0)  # the recorder's own copy of the last pulse is on its way
            recorder.send_signal(signal.SIGINT)  # a clean finish: the last chunk written
            recorder.wait(timeout=10)
            return got, state, n_off

    got, state, n_off = asyncio.run(main())
    assert 8 <= n_off <= 9  # none fired in the 0.6 s off target (one record in flight at most)
    assert len(got) == 30 and [p.index for p in got] == list(range(30))
    assert all(p.on_target and p.enabled and p.tracking_state == "TRACKING" for p in got)
    assert max(p.error.distance_mm for p in got) < 1e-6
    # A stall of this test's own feeder (a loaded machine: it failed so in a clean-clone CI run
    # at load ~5-15) ages the head pose past the gate's freshness limit, and a pulse then waits
    # as "stale", as it must; nothing else may hold one back.
    reasons = {p.hold_reason for p in got if p.held_ms > 0}
    assert {"off_target", "safety_hold"} <= reasons <= {"off_target", "safety_hold", "stale"}
    held = {k: v for k, v in state.held_back.items() if k != "stale"}
    assert held == {"off_target": 1, "safety_hold": 1} and state.pulses_fired == 30
    # Each pulse's poses are interpolated between arm samples around its stamp.
    assert all(p.coil_pose_gap_ms == 0 for p in got)
    np.testing.assert_allclose(got[0].T_head_coil.to_matrix(), T_HEAD_TARGET, atol=1e-9)

    # The recorder kept every pulse; the report's section reads them back.
    from tmsbot.services.recorder.reader import RecordingReader

    recorded, states, _, invalid = split_messages(
        (m.key, m.payload) for m in RecordingReader(mcap).messages()
    )
    assert invalid == 0 and [p.index for p in recorded] == list(range(30))
    summary = pulse_summary(recorded, states)
    assert summary["count"] == 30 and summary["on_target_fraction"] == 1.0
    assert summary["held_back_pulses"] == {"off_target": 1, "safety_hold": 1}
    # The session's export (CLI), read back at the recorded coil poses.
    out = tmp_path / "export"
    subprocess.run([*tmsbot_command(), "stimulator", "export", str(mcap), "-o", str(out)],
                   check=True, capture_output=True, timeout=60)  # fmt: skip
    markers = export.read_localite(next(out.glob("TriggerMarkers_Coil0_*.xml")))
    assert len(markers) == 30
    M_mm = T_HEAD_TARGET.copy()
    M_mm[:3, 3] *= 1e3
    np.testing.assert_allclose(markers[-1].matsimnibs, M_mm, atol=1e-9)
    # The measured timing of this run (not asserted as timing): printed for the record.
    print("sim backend timing:", summary["lateness_ms"], summary["interval_error_ms"])


@pytest.mark.slow
def test_external_triggers_are_recorded_with_the_gate_and_a_storm_is_refused(
    listen_settings, port, processes
):
    pylsl = pytest.importorskip("pylsl")
    name = f"tmsbot_test_{uuid.uuid4().hex[:8]}"
    info = pylsl.StreamInfo(name, "Markers", 1, pylsl.IRREGULAR_RATE, pylsl.cf_string, name)
    stimulator = pylsl.StreamOutlet(info)

    async def main():
        async with Bus(listen_settings, "test") as bus:
            pulses = bus.subscribe("stimulator/pulse", Pulse, latest=False)
            states = bus.subscribe("stimulator/state", StimulatorState)
            health = bus.subscribe("stimulator/health")
            rig = Rig(bus)
            feeder = asyncio.create_task(rig.run())
            processes.tmsbot(
                "stimulator", "run", *endpoints(port), "--set", "backend=external",
                "--set", f"lsl_trigger_stream={name}", "--set", f"lsl_enable_stream={name}_en",
                "--set", "max_trigger_rate_hz=20", "--set", "state_period_s=0.2",
            )  # fmt: skip
            await ready(health)
            enable = pylsl.StreamInlet(pylsl.resolve_byprop("name", name + "_en", 1, 10.0)[0])
            enable.open_stream(timeout=5.0)
            await wait_state(states, lambda s: s.gate_open)
            await asyncio.sleep(1.0)  # the stimulator's inlet has found our stream
            got = []
            for _ in range(3):  # on target: enabled
                stimulator.push_sample(["pulse"])
                await asyncio.sleep(0.1)
            rig.offset_m = 0.004
            await wait_state(states, lambda s: not s.gate_open)
            stimulator.push_sample(["pulse"])  # fired by the operator while disabled
            async with asyncio.timeout(10):
                while len(got) < 4:
                    got.append(await pulses.get())
            rig.offset_m = 0.0
            await asyncio.sleep(0.1)  # the storm's first trigger is 1 / 20 Hz after the last
            for _ in range(10):  # a storm: 10 triggers in 10 ms, at most 20 Hz allowed
                stimulator.push_sample(["pulse"])
                await asyncio.sleep(0.001)
            state = await wait_state(states, lambda s: s.refused_triggers > 0)
            await asyncio.sleep(0.5)
            while (extra := pulses.poll()) is not None:
                got.append(extra)
            markers, _ = enable.pull_chunk(timeout=1.0)
            feeder.cancel()
            return got, state, [m[0] for m in markers]

    got, state, markers = asyncio.run(main())
    assert [p.enabled for p in got[:4]] == [True, True, True, False]
    assert [p.on_target for p in got[:4]] == [True, True, True, False]
    assert got[3].gate_reason.startswith("off_target") and got[3].error.distance_mm > 3.9
    assert all(p.backend == "external" and p.planned_index == -1 for p in got)
    assert len(got) == 5  # of the storm's 10 triggers one was admitted
    assert state.refused_triggers == 9 and "trigger storm: 9 trigger(s)" in state.detail
    assert "enable" in markers and "disable" in markers


@pytest.mark.slow
def test_magventure_session_fires_on_the_emulated_device_and_a_lost_link_stops_it(
    listen_settings, port, processes, tmp_path
):
    """The node with the MagVenture backend (magicpy in the stimulator process) on the
    emulator's pseudo-terminal: pulses reach the device; pulling the line ends the session in
    ``error`` with the link's error, and nothing more fires."""
    protocol = tmp_path / "single.json"
    protocol.write_text('{"name": "single2hz", "intensity_pct_mso": 35, '
                        '"bursts_per_train": 40, "burst_rate_hz": 2}')  # fmt: skip
    device = PtyDevice(MagVentureEmulator())

    async def main():
        async with Bus(listen_settings, "test") as bus:
            pulses = bus.subscribe("stimulator/pulse", Pulse, latest=False)
            states = bus.subscribe("stimulator/state", StimulatorState)
            health = bus.subscribe("stimulator/health")
            request = bus.publisher("operator/stimulation")
            rig = Rig(bus)
            feeder = asyncio.create_task(rig.run())
            processes.tmsbot(
                "stimulator", "run", *endpoints(port), "--set", "backend=magventure",
                "--set", f"serial_port={device.path}", "--set", f"protocol={protocol}",
                "--set", "state_period_s=0.2",
            )  # fmt: skip
            await ready(health)
            await request.wait_matched(10)
            request.put(StimulationRequest(header=request.header(time.time_ns(), "none"),
                                           action="start"))  # fmt: skip
            got: list[Pulse] = []
            await take(pulses, got, 3)
            device.unplug()
            state = await wait_state(states, lambda s: s.state == "error")
            fired_on_device = len(device.emulator.pulses)
            await asyncio.sleep(1.0)
            while (late := pulses.poll()) is not None:
                got.append(late)
            feeder.cancel()
            return got, state, fired_on_device

    try:
        got, state, fired_on_device = asyncio.run(main())
    finally:
        device.close()
    assert fired_on_device >= 3 and {a for _, a in device.emulator.pulses} == {35}
    assert all(p.backend == "magventure" and p.on_target for p in got)
    assert "magventure" in state.detail and "Input/output error" in state.detail
    assert len(got) == state.pulses_fired <= fired_on_device + 1


async def take(sub, got: list, n: int, timeout: float = 20.0) -> None:
    async with asyncio.timeout(timeout):
        while len(got) < n:
            got.append(await sub.get())


async def wait_state(sub, predicate, timeout: float = 20.0) -> StimulatorState:
    async with asyncio.timeout(timeout):
        while True:
            state = await sub.get()
            if predicate(state):
                return state


def test_gate_compares_the_coil_where_it_was_when_the_head_was_seen():
    """Without a bus: the head moves at 50 mm/s and the coil follows it exactly; the newest
    head pose is 30 ms older than the newest coil pose. The gate's error is ~0 (the coil
    interpolated to the head's stamp), not the 1.5 mm the head moved since."""
    from tmsbot.services.stimulator.config import StimulatorSettings
    from tmsbot.services.stimulator.node import StimulatorService

    svc = StimulatorService(StimulatorSettings(), None)
    svc.T_base_cam = T_BASE_CAM
    svc._target = lambda: T_HEAD_TARGET
    svc._update_history = lambda: None
    svc.head_state = "TRACKING"
    t0 = time.time_ns()

    def T_cam_head_at(t_ns):
        T = T_CAM_HEAD.copy()
        T[0, 3] += 0.05 * (t_ns - t0) / 1e9
        return T

    for k in range(20):  # coil at 125 Hz, 0..152 ms
        t = t0 + k * 8_000_000
        svc.coil_hist.append((t, T_BASE_CAM @ T_cam_head_at(t) @ T_HEAD_TARGET))
    t_head = t0 + 122_000_000  # between two coil samples, 30 ms before the newest
    svc.head_hist.append((t_head, T_cam_head_at(t_head)))
    verdict = svc.gate_now(t0 + 155_000_000)
    assert verdict.open, verdict.reason
    np.testing.assert_allclose(
        svc._coil_at(t_head), T_BASE_CAM @ T_cam_head_at(t_head) @ T_HEAD_TARGET, atol=1e-12
    )


def test_requests_start_pause_resume_abort_and_refuse_without_a_bus():
    from tmsbot.services.stimulator.backend_sim import SimStimulator
    from tmsbot.services.stimulator.config import StimulatorSettings
    from tmsbot.services.stimulator.node import StimulatorService

    svc = StimulatorService(StimulatorSettings(), None)
    svc.backend = SimStimulator(svc.limits)
    svc.backend.connect(0)
    svc._publish_state = lambda: None

    def ask(action, **kw):
        header = Header(stamp_ns=time.time_ns(), seq=0, frame_id="none")
        asyncio.run(svc._on_request(StimulationRequest(header=header, action=action, **kw)))

    ask("start", protocol="ctbs")
    assert svc.state == "error" and "unknown protocol 'ctbs'" in svc.note
    ask("start", protocol="itbs", intensity_pct_mso=40)
    assert svc.state == "running" and svc.schedule.n_pulses == 600
    assert svc.backend.armed and svc.backend.intensity_pct_mso == 40
    ask("start")
    assert svc.note == "start refused: a protocol is already running"
    ask("pause")
    assert svc.state == "paused" and svc.schedule.next_due_ns() is None
    ask("resume")
    assert svc.state == "running" and svc.schedule.next_due_ns() is not None
    ask("abort")
    assert svc.state == "aborted" and svc.schedule.next_due_ns() is None
