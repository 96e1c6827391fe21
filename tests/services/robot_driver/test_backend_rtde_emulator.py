"""The real ``ur_rtde`` library through RtdeBackend against the emulated UR controller.

The emulator runs as its own process (``tmsbot run ur-emulator``): ur_rtde's constructors hold
Python's GIL while they wait on the network, so a server in the same interpreter would never
answer. Each test's emulator listens on its own loopback address (ur_rtde's ports are fixed).
A dropped link is tested through a real robot-driver process, which it ends: the library's own
reconnection is never let run in pytest's process (backend_rtde's docstring: it can crash it).
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import time

import numpy as np
import pytest
import rtde_control  # noqa: F401 - the ur extra, in .[dev]: a missing one fails

from tmsbot.robot import forward
from tmsbot.schemas import JointState, SafetyEvent
from tmsbot.services.bus import Bus
from tmsbot.services.ports import free_loopback_host
from tmsbot.services.robot_driver.backend_rtde import (
    EXIT_LINK_LOST,
    RtdeBackend,
    dashboard_command,
)

from support import endpoints, free_port, wait_until

pytestmark = pytest.mark.slow

Q0 = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
LOOKAHEAD_S, GAIN = 0.05, 500.0
#: The emulator's constant external wrench on the tool (N, N m at tool0, base axes).
TCP_FORCE = [1.0, -2.0, 3.0, 0.1, 0.0, -0.2]


def _reachable(host: str) -> bool:
    try:
        return dashboard_command(host, "robotmode", timeout_s=0.5) == "Robotmode: RUNNING"
    except OSError:
        return False


@pytest.fixture
def emulator(processes):
    """(host, process) of a running ``tmsbot run ur-emulator`` (CB3: 8 ms, 125 Hz)."""
    host = free_loopback_host()
    env = {
        "TMSBOT_BUS_CONNECT": "[]",
        "TMSBOT_BUS_LISTEN": json.dumps([f"tcp/127.0.0.1:{free_port()}"]),
        "TMSBOT_BUS_MULTICAST_SCOUTING": "false",
    }
    proc = processes.tmsbot(
        "run", "ur-emulator", "--set", f"host={host}", "--set", "series=cb3",
        "--set", "unlock_delay_s=0.3", "--set", f"q0={json.dumps(Q0.tolist())}",
        "--set", f"tcp_force={json.dumps(TCP_FORCE)}",
        env=env,
    )  # fmt: skip
    assert wait_until(lambda: _reachable(host), 30.0), proc.stdout.read1().decode()
    return host, proc


def _stream_sine(backend: RtdeBackend, seconds: float, amplitude_rad: float = 0.1):
    """servoJ a 0.5 Hz sine on joint 0 once a period (absolute schedule, as the driver's loop);
    (call times s, sent q0, measured q0)."""
    period = backend.period_s
    times, sent, measured = [], [], []
    t0 = time.monotonic()
    t_next = t0
    while (t := time.monotonic() - t0) < seconds:
        q = Q0 + np.array([amplitude_rad * np.sin(np.pi * t), 0, 0, 0, 0, 0])
        backend.servo(q, np.zeros(6))
        state = backend.read()
        if state is not None:  # None while a lost link is being reopened
            times.append(t)
            sent.append(q[0])
            measured.append(state.q[0])
        t_next += period
        time.sleep(max(0.0, t_next - time.monotonic()))
    return np.array(times), np.array(sent), np.array(measured)


def test_connect_stream_servoj_protective_stop_and_unlock(emulator):
    host, proc = emulator
    backend = RtdeBackend.connect(host, 125.0, lookahead_time_s=LOOKAHEAD_S, gain=GAIN)
    try:
        state = backend.read()
        np.testing.assert_allclose(state.q, Q0, atol=1e-9)
        assert backend.control.isProgramRunning() and backend.safety_reasons() == []
        # The controller's TCP force (actual_TCP_force through ur_rtde), in the flange frame
        # our own kinematics give at Q0 (the emulator's arm is the URDF, not our DH table).
        wrench = backend.read_wrench()
        R_base_flange = forward(Q0, "ur5")[:3, :3]
        np.testing.assert_allclose(wrench.force_n, R_base_flange.T @ TCP_FORCE[:3], atol=1e-4)
        np.testing.assert_allclose(wrench.torque_n_m, R_base_flange.T @ TCP_FORCE[3:], atol=1e-4)
        assert wrench.header.stamp_ns == state.stamp_ns

        # servoJ at 125 Hz for 3 s: every call accepted, the arm follows with servoJ's lag.
        times, sent, measured = _stream_sine(backend, 3.0)
        rate_hz = (len(times) - 1) / (times[-1] - times[0])
        assert rate_hz >= 125.0 * 0.97, rate_hz
        steady = times > 1.0
        lags = np.arange(0, 30)  # in periods of 8 ms
        errors = [np.abs(np.roll(sent, k)[steady] - measured[steady]).max() for k in lags]
        lag_s = lags[int(np.argmin(errors))] * backend.period_s
        # lookahead + 1/gain + one controller period + the 125 Hz state's age, within two periods
        expected_s = LOOKAHEAD_S + 1.0 / GAIN + 0.008 + 0.008
        assert abs(lag_s - expected_s) <= 0.016 + 1e-9, (lag_s, expected_s)
        # After the lag only the filter's attenuation (~1 % at 0.5 Hz) and the 8 ms quantisation
        # of the lag (1.3e-3 rad at 0.31 rad/s) remain: 5 % of the amplitude.
        assert min(errors) < 0.05 * 0.1, min(errors)

        # A jump the arm refuses: a protective stop, reported once; servoJ is refused then.
        backend.servo(backend.read().q + np.array([1.0, 0, 0, 0, 0, 0]), np.zeros(6))
        assert wait_until(lambda: backend.read().protective_stop, 2.0)
        assert backend.safety_reasons() == ["protective_stop: safety mode 3"]
        assert not backend.control.isProgramRunning()
        q_stopped = backend.read().q
        assert backend.control.servoJ(Q0.tolist(), 0.5, 0.5, 0.008, LOOKAHEAD_S, GAIN) is False
        # Unlocked through the dashboard once the controller allows it (0.3 s here, 5 s on a UR).
        assert not backend.reset_protective_stop()  # too early: refused
        time.sleep(0.35)
        assert backend.reset_protective_stop()
        assert not backend.read().protective_stop and backend.control.isProgramRunning()
        np.testing.assert_allclose(backend.read().q, q_stopped, atol=1e-6)  # held where it stopped
        assert backend.safety_reasons() == []  # back to normal: nothing to report

        # servoStop decelerates and leaves servo mode; moveJ goes back to the start.
        backend.stop()
        assert backend.control.moveJ(Q0.tolist(), 1.0, 2.0)
        np.testing.assert_allclose(backend.read().q, Q0, atol=1e-4)

    finally:
        backend.close()
        backend.control.disconnect()
        backend.receive.disconnect()


def test_dashboard_answers_what_ur_rtde_asks(emulator):
    host, _ = emulator
    assert dashboard_command(host, "PolyscopeVersion").startswith("URSoftware 3.15")
    assert dashboard_command(host, "is in remote control") == "true"
    assert dashboard_command(host, "running") == "Program running: false"
    assert dashboard_command(host, "unlock protective stop") == "Protective stop releasing"
    assert dashboard_command(host, "no such command").startswith("could not understand")
    with socket.create_connection((host, 30003), timeout=2.0) as conn:
        conn.sendall(b"def other():\n  movej([0,0,0,0,0,0])\nend\n")  # not ur_rtde's script
    time.sleep(0.2)
    assert dashboard_command(host, "running") == "Program running: false"


def test_a_lost_link_ends_the_driver_which_a_fresh_process_replaces(
    emulator, listen_settings, port, processes
):
    """The emulator drops every connection (SIGUSR1): the driver logs the lost link, announces a
    stop (best effort) and exits with EXIT_LINK_LOST; a new driver process (as the
    supervisor starts one) connects and publishes the arm's state again. Three drops a run.
    In 30 runs of 3 drops here (ur_rtde 1.6.5): 88 of 90 exited 75, 2 were the library's own
    crash in its reconnection, which ends the process just as well."""
    host, emulator_proc = emulator
    driver_args = (
        "run", "robot-driver", *endpoints(port),
        "--set", "backend=ur-rtde", "--set", f"rtde_host={host}",
    )  # fmt: skip

    async def main():
        async with Bus(listen_settings, "test") as bus:
            states = bus.subscribe("robot_driver/joint_state", JointState, latest=False)
            events = bus.subscribe("robot_driver/safety", SafetyEvent, latest=False)
            stopped_by_link: list[bool] = []
            crashes: list[int] = []
            for drop in range(3):
                driver = processes.tmsbot(*driver_args)
                first = await states.get(timeout=30)
                np.testing.assert_allclose(first.position_rad, Q0, atol=1e-4)
                await states.get(timeout=2)  # streaming, not one stray message
                os.kill(emulator_proc.pid, signal.SIGUSR1)
                deadline = time.monotonic() + 5.0
                while driver.poll() is None and time.monotonic() < deadline:
                    await asyncio.sleep(0.02)
                out = driver.stdout.read().decode(errors="replace")
                # It ends, by its own exit or by ur_rtde 1.6.5 crashing inside its own
                # reconnection (SIGSEGV, before the driver can notice: 2 of 90 drops here);
                # either way the process is gone and the supervisor starts a fresh one.
                code = driver.returncode
                assert code in (EXIT_LINK_LOST, -signal.SIGSEGV), (drop, code, out[-2000:])
                if code == -signal.SIGSEGV:
                    crashes.append(drop)
                    print(f"drop {drop}: ur_rtde crashed in its reconnection (SIGSEGV)")
                else:
                    assert "lost (receive connected" in out and f"exits ({EXIT_LINK_LOST})" in out
                # The stop event is best effort: the process gives it 0.5 ms to leave, not
                # longer, so the library's reconnection cannot get far (in 2 of 30 runs here
                # it did not arrive); what arrives says why.
                while (event := events.poll()) is not None:
                    assert event.kind == "stale" and event.action == "stop", event
                    stopped_by_link.append(f"exits ({EXIT_LINK_LOST})" in event.detail)
                while states.poll() is not None:  # what the old process published
                    pass
                assert wait_until(lambda: _reachable(host), 10.0)  # the controller stays up
            # all() of nothing passes: at least one drop must have said why it stopped.
            assert stopped_by_link and all(stopped_by_link), stopped_by_link
            assert len(crashes) < 3, crashes  # not every time: the exit is what normally ends it

    asyncio.run(main())
