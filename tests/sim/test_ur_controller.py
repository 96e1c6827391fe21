"""Tests of sim/ur_controller.py (the emulated UR controller) and of SimRobot.servoj, the arm law
it runs servoJ with. The real ur_rtde library against the emulator is tested in
tests/services/robot_driver/test_backend_rtde_emulator.py (it needs its own process)."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest

from tmsbot.services.ports import free_loopback_host
from tmsbot.sim.robot import SimRobot
from tmsbot.sim.ur_controller import DONE, READY, EmulatedArm, URController
from tmsbot.sim.ur_emulator import run_cycles
from tmsbot.sim.ur_rtde_protocol import RUNTIME_PLAYING
from tmsbot.sim.ur_servers import URServers

Q0 = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
SCRIPT = """def rtde_control():
    global reg_offset_float = # float register offset
0
    global reg_offset_int = # int register offset
0
    def read_input_integer_reg(register_index):
        return read_input_integer_register(register_index + reg_offset_int)
    end
    def process_cmd(cmd):
        return True
    end
end
"""


@pytest.fixture
def robot():
    with SimRobot("ur5", control_period_s=0.008, q0=Q0) as arm:
        yield arm


# ----- SimRobot.servoj ---------------------------------------------------------------------
@pytest.mark.parametrize(("lookahead_s", "gain"), [(0.03, 1000.0), (0.1, 300.0), (0.2, 100.0)])
def test_servoj_follows_a_ramp_late_by_lookahead_plus_one_over_gain(robot, lookahead_s, gain):
    speed = 0.2  # rad/s on joint 0
    for k in range(200):  # 1.6 s: past the filter's transient
        robot.servoj(Q0 + [speed * k * robot.dt, 0, 0, 0, 0, 0], k, lookahead_s, gain)
        robot.step()
    lag_s = (robot.target()[0] - robot.q()[0]) / speed
    # Behind the set-point in effect: each stage's discrete steady ramp lag, dt a / (1 - a)
    # (a its per-period decay), about lookahead + 1/gain when the period is short against both.
    a, b = np.exp(-robot.dt / lookahead_s), np.exp(-gain * robot.dt)
    expected = robot.dt * (a / (1 - a) + b / (1 - b))
    assert lag_s == pytest.approx(expected, rel=0.02), (lag_s, expected)
    np.testing.assert_allclose(robot.qd()[0], speed, rtol=1e-3)  # velocity comes from positions


def test_servoj_step_settles_with_little_overshoot_and_a_jump_is_a_protective_stop(robot):
    target = Q0 + [0.1, 0, 0, 0, 0, 0]
    q0 = []
    for k in range(200):
        assert robot.servoj(target, k, 0.05, 300.0) is None
        robot.step()
        q0.append(robot.q()[0])
    # Within the acceleration limit and braking to the set-point: under 1 % overshoot.
    assert max(q0) - target[0] < 0.01 * 0.1, max(q0) - target[0]
    np.testing.assert_allclose(robot.q(), target, atol=1e-5)
    stop = robot.servoj(target + [2.0, 0, 0, 0, 0, 0], 999, 0.05, 300.0)
    assert stop is not None and "jump" in stop.reason
    with pytest.raises(ValueError, match="lookahead_time_s must be in"):
        robot.servoj(target, 1, 0.01, 300.0)


# ----- the controller's script loop ---------------------------------------------------------
def _command(controller: URController, cmd: int, doubles=(), ints=()):
    with controller.lock:
        controller.inputs_double[: len(doubles)] = doubles
        controller.inputs_int[0] = cmd
        controller.inputs_int[1 : 1 + len(ints)] = ints


def test_the_register_protocol_of_ur_rtde_control_script(robot):
    controller = URController(robot, series="cb3", unlock_delay_s=0.0)
    arm = EmulatedArm(controller)
    assert not controller.load_program("def other():\n  textmsg(1)\nend\n")
    assert controller.load_program(SCRIPT) and controller.program_running
    arm.step()
    assert controller.outputs_int[0] == READY
    # moveJ (sync): done only once the arm has arrived, then ready after the clear.
    goal = Q0 + [0.3, -0.2, 0.1, 0, 0, 0]
    _command(controller, 1, [*goal, 1.0, 2.0], [0])
    steps = 0
    while controller.outputs_int[0] != DONE:
        arm.step()
        steps += 1
        assert steps < 500
    np.testing.assert_allclose(robot.q(), goal, atol=1e-6)
    assert steps * robot.dt == pytest.approx(0.3 / 1.0 + 1.0 / 2.0, abs=0.05)  # trapezoid
    _command(controller, 0)
    arm.step()
    assert controller.outputs_int[0] == READY
    # servoJ is real-time: ready at once, the arm servoes; servoStop (blocking) brakes it.
    _command(controller, 11, [*(goal + [0.05, 0, 0, 0, 0, 0]), 0.5, 0.5, 0.008, 0.05, 300.0])
    for _ in range(5):
        arm.step()
    assert controller.outputs_int[0] == READY and robot.qd()[0] > 0.05
    assert 0.0 < robot.q()[0] - goal[0] < 0.05
    _command(controller, 16, [5.0])
    for _ in range(200):
        arm.step()
        if controller.outputs_int[0] == DONE:
            break
    assert controller.outputs_int[0] == DONE and np.abs(robot.qd()).max() < 1e-3
    # triggerProtectiveStop: the program stops, the safety state says so until unlocked.
    _command(controller, 0)
    arm.step()
    _command(controller, 31)
    arm.step()
    assert controller.snapshot["safety_mode"] == 3 and not controller.program_running
    assert controller.snapshot["safety_status_bits"] & 0b100
    assert controller.unlock_protective_stop() == "Protective stop releasing"
    arm.step()
    assert controller.snapshot["safety_mode"] == 1
    assert controller.snapshot["runtime_state"] != RUNTIME_PLAYING  # until re-uploaded


# ----- RTDE over a socket --------------------------------------------------------------------
def _send(conn, kind: str, payload: bytes = b"") -> None:
    conn.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)


def _recv(conn) -> tuple[str, bytes]:
    head = b""
    while len(head) < 3:
        head += conn.recv(3 - len(head))
    size, kind = struct.unpack(">HB", head)
    body = b""
    while len(body) < size - 3:
        body += conn.recv(size - 3 - len(body))
    return chr(kind), body


@pytest.fixture
def servers(robot):
    controller = URController(robot, series="e-series")
    controller.robot.dt = 0.002  # e-Series cycle
    srv = URServers(controller, free_loopback_host()).start()
    stop = threading.Event()
    stepper = threading.Thread(target=run_cycles, args=(EmulatedArm(controller), stop))
    stepper.start()
    try:
        yield srv
    finally:
        stop.set()
        stepper.join()
        srv.close()


@pytest.mark.slow
def test_rtde_handshake_recipes_and_a_500_hz_stream(servers):
    with socket.create_connection((servers.host, 30004), timeout=5) as a:
        _send(a, "V", struct.pack(">H", 2))
        assert _recv(a) == ("V", b"\x01")
        _send(a, "v")
        kind, body = _recv(a)
        assert struct.unpack(">IIII", body)[:2] == (5, 11)
        _send(a, "O", struct.pack(">d", 500.0) + b"timestamp,actual_q,no_such_thing,")
        assert _recv(a) == ("O", b"\x00DOUBLE,VECTOR6D,NOT_FOUND")
        _send(a, "O", struct.pack(">d", 501.0) + b"timestamp,")  # above the controller's rate
        assert _recv(a)[1][0] == 0
        _send(a, "O", struct.pack(">d", 500.0) + b"timestamp,actual_q,runtime_state,")
        assert _recv(a) == ("O", b"\x01DOUBLE,VECTOR6D,UINT32")
        _send(a, "I", b"input_int_register_0,input_double_register_0,")
        assert _recv(a) == ("I", b"\x01INT32,DOUBLE")
        with socket.create_connection((servers.host, 30004), timeout=5) as b:
            _send(b, "V", struct.pack(">H", 2))
            _recv(b)
            _send(b, "I", b"input_int_register_0,")
            assert _recv(b) == ("I", b"\x00IN_USE")  # a's register
        _send(a, "U", b"\x01" + struct.pack(">id", 7, 0.25))
        _send(a, "S")
        assert _recv(a) == ("S", b"\x01")
        stamps = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            kind, body = _recv(a)
            if kind == "U":
                values = struct.unpack(">d6dI", body[1:])
                stamps.append(values[0])
                np.testing.assert_allclose(values[1:7], Q0, atol=1e-9)
        assert len(stamps) >= 400  # 500 Hz asked; a loaded 2-core machine loses some
        assert np.all(np.diff(stamps) >= 0)
        assert servers.controller.inputs_int[0] == 7
        assert servers.controller.inputs_double[0] == 0.25
        _send(a, "P")
        while (reply := _recv(a))[0] == "U":
            pass
        assert reply == ("P", b"\x01")
