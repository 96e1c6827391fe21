"""Tests of services/robot_driver/backend_rtde.py against a stand-in for ur_rtde (no robot here)."""

import threading
import time

import numpy as np
import pytest

from tmsbot.services.robot_driver.backend_rtde import LinkLostError, RtdeBackend


class StandIn:
    """Implements the RTDEControlInterface / RTDEReceiveInterface methods the backend calls."""

    def __init__(self):
        self.calls = []
        self.q = [0.1, -1.2, 1.3, -1.6, -1.5, 0.2]
        self.protective = False
        self.safety_mode = 1
        self.timestamp = 1.0
        self.connected = True
        self.tcp_force = [0.0] * 6
        self.tcp_pose = [0.0] * 6

    def servoJ(self, q, speed, acceleration, time, lookahead_time, gain):  # noqa: N802
        self.calls.append(("servoJ", list(q), time, lookahead_time, gain))
        return True

    def servoStop(self, a=10.0):  # noqa: N802
        self.calls.append(("servoStop", a))

    def reuploadScript(self):  # noqa: N802
        self.calls.append(("reuploadScript",))
        return True

    def isProgramRunning(self):  # noqa: N802
        return True

    def stopScript(self):  # noqa: N802
        self.calls.append(("stopScript",))

    def getActualQ(self):  # noqa: N802
        return self.q

    def getActualQd(self):  # noqa: N802
        return [0.0] * 6

    def getTimestamp(self):  # noqa: N802
        return self.timestamp

    def isConnected(self):  # noqa: N802
        return self.connected

    def reconnect(self):
        self.calls.append(("reconnect",))
        self.connected = True
        return True

    def isProtectiveStopped(self):  # noqa: N802
        return self.protective

    def getActualTCPForce(self):  # noqa: N802
        return self.tcp_force

    def getActualTCPPose(self):  # noqa: N802
        return self.tcp_pose

    def getSafetyMode(self):  # noqa: N802
        return self.safety_mode


def test_servo_stop_and_protective_stop_through_the_interfaces():
    ur = StandIn()
    backend = RtdeBackend(ur, ur, period_s=0.002, lookahead_time_s=0.05, gain=500)
    state = backend.read()
    np.testing.assert_allclose(state.q, ur.q)
    assert not state.protective_stop and backend.safety_reasons() == []
    backend.servo(np.arange(6) * 0.1, np.zeros(6))
    assert ur.calls[-1] == ("servoJ", list(np.arange(6) * 0.1), 0.002, 0.05, 500.0)
    backend.stop()
    backend.stop()  # once per stop
    assert [c[0] for c in ur.calls].count("servoStop") == 1
    ur.protective, ur.safety_mode = True, 3
    assert backend.read().protective_stop
    assert backend.safety_reasons() == ["protective_stop: safety mode 3"]
    assert backend.safety_reasons() == []  # reported once per change
    backend.reset_protective_stop()
    assert ur.calls[-1] == ("reuploadScript",)
    backend.close()
    assert ur.calls[-1] == ("stopScript",)


def test_bad_readings_and_settings():
    ur = StandIn()
    ur.q = [float("nan")] * 6
    assert RtdeBackend(ur, ur).read() is None
    with pytest.raises(ValueError, match="lookahead_time_s must be in"):
        RtdeBackend(ur, ur, lookahead_time_s=0.5)
    with pytest.raises(ValueError, match="gain must be in"):
        RtdeBackend(ur, ur, gain=50)


def test_state_stamp_stays_while_the_controller_time_stands_and_a_lost_link_raises():
    ur = StandIn()
    backend = RtdeBackend(ur, ur, host="10.0.0.7")
    first = backend.read().stamp_ns
    time.sleep(0.002)
    assert backend.read().stamp_ns == first  # no new data: the state ages
    ur.timestamp = 1.008
    assert backend.read().stamp_ns > first
    ur.connected = False
    with pytest.raises(
        LinkLostError, match=r"RTDE link to 10.0.0.7 lost \(receive connected: False"
    ):
        backend.read()
    assert ("reconnect",) not in ur.calls  # never re-opened in this process


def test_the_controllers_tcp_force_in_the_flange_and_tool_frames():
    """getActualTCPForce is the wrench on the tool at the controller's TCP in base axes: seen
    from the flange (TCP 10 cm out along z) and the tool (coil 7.5 cm out, turned 90 deg about
    z), with the lever arms' torques."""
    from scipy.spatial.transform import Rotation

    ur = StandIn()
    T_flange_tcp = np.eye(4)
    T_flange_tcp[2, 3] = 0.10
    T_flange_tool = np.eye(4)
    T_flange_tool[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    T_flange_tool[2, 3] = 0.075
    backend = RtdeBackend(ur, ur, T_flange_tool=T_flange_tool, T_flange_tcp=T_flange_tcp)
    assert backend.read_wrench() is None  # no state read yet
    R_base_tcp = Rotation.from_euler("x", 180, degrees=True).as_matrix()  # tool pointing down
    ur.tcp_pose = [0.4, 0.1, 0.3, *Rotation.from_matrix(R_base_tcp).as_rotvec()]
    ur.tcp_force = [0.0, 0.0, 3.0, 0.0, 0.0, 0.0]  # the scalp pushes the tool up, at the TCP
    state = backend.read()
    wrench = backend.read_wrench()
    assert wrench.header.stamp_ns == state.stamp_ns and wrench.zeroed is False
    # In the flange (z along the tool, down in base): 3 N along -z, and no torque (the force
    # lies on the flange's axis).
    np.testing.assert_allclose(wrench.force_n, [0.0, 0.0, -3.0], atol=1e-12)
    np.testing.assert_allclose(wrench.torque_n_m, [0.0, 0.0, 0.0], atol=1e-12)
    assert wrench.axial_force_n == pytest.approx(3.0)  # the tool presses with 3 N
    # A sideways 2 N at the TCP (base x): about the flange a torque of the 10 cm lever arm.
    ur.tcp_force = [2.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    w = backend.read_wrench()
    f_flange = R_base_tcp.T @ [2.0, 0.0, 0.0]  # TCP axes = flange axes here
    np.testing.assert_allclose(w.force_n, f_flange, atol=1e-12)
    np.testing.assert_allclose(w.torque_n_m, np.cross([0.0, 0.0, 0.10], f_flange), atol=1e-12)
    # The tool frame: its axes turned 90 deg, its origin 2.5 cm nearer the TCP.
    R_ft = T_flange_tool[:3, :3]
    np.testing.assert_allclose(w.force_tool_n, R_ft.T @ f_flange, atol=1e-12)
    np.testing.assert_allclose(
        w.torque_tool_n_m, R_ft.T @ np.cross([0.0, 0.0, 0.025], f_flange), atol=1e-12
    )
    ur.tcp_force = [float("nan")] + [0.0] * 5
    assert backend.read_wrench() is None
    ur.tcp_force = [1e6, 0.0, 0.0, 0.0, 0.0, 0.0]  # beyond the schema's bounds
    assert backend.read_wrench() is None


def test_the_link_watcher_tells_a_drop_at_once_from_its_own_thread():
    ur = StandIn()
    backend = RtdeBackend(ur, ur, host="10.0.0.7")
    told: list[tuple[str, int]] = []
    backend.watch_link(lambda detail: told.append((detail, threading.get_ident())), 0.001)
    time.sleep(0.02)
    assert told == []  # connected: nothing to tell
    t0 = time.monotonic()
    ur.connected = False
    while not told and time.monotonic() - t0 < 1.0:
        time.sleep(0.001)
    assert time.monotonic() - t0 < 0.1
    ((detail, ident),) = told
    assert detail.startswith("RTDE link to 10.0.0.7 lost") and ident != threading.get_ident()
    time.sleep(0.02)
    assert len(told) == 1  # once
