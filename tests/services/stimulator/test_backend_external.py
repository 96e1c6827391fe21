"""Tests of services/stimulator/backend_external.py: the trigger limit, a serial trigger line
on a pseudo-terminal, LSL markers through the real pylsl."""

import os
import time
import uuid

import pytest

from tmsbot.services.stimulator.backend_external import SerialTriggers, TriggerLimiter
from tmsbot.services.stimulator.emulators import PtyModemLines

MS = 1_000_000


def test_limiter_refuses_triggers_faster_than_the_device_and_reports_a_storm_once():
    lim = TriggerLimiter(max_rate_hz=50.0)
    assert lim.admit(0) and lim.admit(20 * MS)
    assert lim.storm() is None
    assert [lim.admit(t * MS) for t in (21, 22, 25, 39)] == [False] * 4
    assert lim.storm().startswith("trigger storm: 4 trigger(s) closer than 20.0 ms")
    assert lim.admit(40 * MS) and not lim.admit(41 * MS)
    message = lim.storm()  # the same storm (refusals less than 1 s apart): its running count
    assert message.startswith("trigger storm: 5 trigger(s)") and "at most 50 Hz" in message
    assert lim.storm() is None
    assert lim.admit(2000 * MS) and not lim.admit(2001 * MS)  # a new storm after 1 s quiet
    assert lim.storm().startswith("trigger storm: 1 trigger(s)") and lim.refused == 6
    with pytest.raises(ValueError, match="max_rate_hz must be > 0"):
        TriggerLimiter(0.0)


def test_serial_line_bytes_are_triggers_and_dtr_is_the_enable_line():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    with PtyModemLines() as modem:
        line = SerialTriggers(path)
        try:
            line.set_enabled(True)
            assert modem.lines[path]["dtr"] is True
            os.write(master, b"\x01\x01\x01")
            time.sleep(0.05)
            t = time.time_ns()
            stamps = line.poll()
            assert len(stamps) == 3 and all(abs(s - t) < 1e9 for s in stamps)
            assert line.poll() == []
            line.set_enabled(False)
            assert modem.lines[path]["dtr"] is False
        finally:
            line.close()
            os.close(master)
            os.close(slave)


def test_a_port_without_dtr_still_reads_triggers():
    master, slave = os.openpty()
    line = SerialTriggers(os.ttyname(slave))  # no PtyModemLines: the pty refuses DTR
    try:
        line.set_enabled(True)
        assert line.enable_line is False
        os.write(master, b"\x01")
        time.sleep(0.05)
        assert len(line.poll()) == 1
    finally:
        line.close()
        os.close(master)
        os.close(slave)


def test_lsl_markers_are_triggers_and_the_enable_stream_follows_the_gate():
    pylsl = pytest.importorskip("pylsl")
    from tmsbot.services.stimulator.backend_external import LslTriggers

    name = f"tmsbot_test_{uuid.uuid4().hex[:8]}"
    info = pylsl.StreamInfo(name, "Markers", 1, pylsl.IRREGULAR_RATE, pylsl.cf_string, name)
    stimulator = pylsl.StreamOutlet(info)
    triggers = LslTriggers(name, name + "_enable")
    try:
        enable = pylsl.StreamInlet(pylsl.resolve_byprop("name", name + "_enable", 1, 5.0)[0])
        enable.open_stream(timeout=5.0)
        deadline = time.monotonic() + 5
        while triggers._inlet is None and time.monotonic() < deadline:
            triggers.poll()
            time.sleep(0.05)
        time.sleep(0.2)
        t0 = time.time_ns()
        for _ in range(2):
            stimulator.push_sample(["pulse"])
            time.sleep(0.05)
        time.sleep(0.2)
        stamps = triggers.poll()
        assert len(stamps) == 2
        # LSL's stamps mapped to wall time: within 50 ms of when they were pushed.
        assert abs(stamps[0] - t0) < 50 * MS and 30 * MS < stamps[1] - stamps[0] < 90 * MS
        triggers.set_enabled(True)
        triggers.set_enabled(True)  # unchanged: no second marker
        triggers.set_enabled(False)
        time.sleep(0.3)
        markers, _ = enable.pull_chunk(timeout=1.0)
        assert [m[0] for m in markers] == ["enable", "disable"]
    finally:
        triggers.close()
