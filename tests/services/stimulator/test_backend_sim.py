"""Tests of services/stimulator/backend_sim.py: the simulated machine's timing."""

import pytest

from tmsbot.services.stimulator.backend_sim import SimStimulator
from tmsbot.services.stimulator.device import SIM, StimulatorError

MS = 1_000_000


def test_arming_recharge_and_intensity_changes_take_the_machine_time():
    s = SimStimulator()
    s.connect(0)
    with pytest.raises(StimulatorError, match="disarmed"):
        s.fire(0)
    s.arm(0)
    s.set_intensity(60.0, 0)  # 60 units up at 10 ms a unit: 600 ms
    assert s.ready_ns() == 600 * MS
    with pytest.raises(StimulatorError, match="recharging for another 100.0 ms"):
        s.fire(500 * MS)
    assert s.fire(600 * MS) == 600 * MS
    # 60 %MSO: 25 ms * 0.36 = 9 ms recharge, but 100 Hz at most: 10 ms.
    assert s.ready_ns() == 610 * MS
    s.set_intensity(90.0, 700 * MS)
    s.fire(1000 * MS)
    assert s.ready_ns() - 1000 * MS == round(SIM.min_interval_s(90.0) * 1e9) == 20_250_000
    s.set_intensity(80.0, 1100 * MS)  # down 10 units at 100 ms a unit
    assert s.ready_ns() == 2100 * MS
    with pytest.raises(StimulatorError, match="outside 0-100"):
        s.set_intensity(101, 0)
    s.disarm(0)
    with pytest.raises(StimulatorError, match="disarmed"):
        s.fire(10_000 * MS)
    assert s.pulses == 2
