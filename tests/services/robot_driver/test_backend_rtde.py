"""Tests of services/robot_driver/backend_rtde.py against a stand-in for ur_rtde (no robot here)."""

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
