"""Tests of services/stimulator/gate.py: hysteresis and every reason to close."""

import pytest

from tmsbot.services.stimulator.gate import Gate, GateInputs, GateSettings


def x(mm, deg=0.5, **kw):
    base = dict(
        error_mm=mm, error_deg=deg, tracking_state="TRACKING", coil_age_ms=5, head_age_ms=30
    )
    return GateInputs(**{**base, **kw})


def test_hysteresis_opens_below_on_and_closes_above_off():
    g = Gate()
    assert g.update(x(1.2)).kind == "off_target"  # not yet on: 1.2 > 1.0
    assert g.update(x(0.9)).open
    assert g.update(x(1.4)).open  # between on and off: stays open
    assert g.update(x(1.4, deg=2.9)).open
    v = g.update(x(1.6))
    assert not v.open and v.kind == "off_target" and "1.60 mm" in v.reason
    assert not g.update(x(1.2)).open  # must come back below 1 mm
    assert g.update(x(0.5)).open
    assert g.update(x(0.5, deg=3.1)).kind == "off_target"


def test_every_reason_closes_the_gate_in_priority_order():
    g = Gate(GateSettings(contact=True, force_min_n=2, force_max_n=4))
    assert g.update(x(0.5, force_n=3.0)).open
    assert g.update(x(0.5, force_n=5.0)).reason == "force: 5.0 N outside 2-4 N"
    assert g.update(x(0.5)).reason == "force: no wrench"
    assert g.update(x(0.5, force_n=3, coil_age_ms=150)).kind == "stale"
    assert g.update(x(None, None, force_n=3, missing="no target")).reason == "no_input: no target"
    assert g.update(x(0.5, force_n=3, tracking_state="LOST")).kind == "lost"
    v = g.update(x(0.5, force_n=3, tracking_state="LOST", holds=("robot_driver",)))
    assert v.reason == "safety_hold: robot_driver"
    assert g.update(x(0.5, force_n=3, holds=("a",), estop=True)).kind == "estop"


def test_settings_refuse_inverted_thresholds():
    with pytest.raises(ValueError, match="0 < on <= off"):
        GateSettings(on_mm=2.0, off_mm=1.0)
    with pytest.raises(ValueError, match="force band"):
        GateSettings(contact=True, force_min_n=5, force_max_n=2)


def test_a_growing_error_is_judged_where_it_will_be_when_the_pulse_fires():
    """1.3 mm and growing 10 mm/s, seen on a head pose 30 ms old: at the pulse it will be
    ~1.7 mm, past the 1.5 mm off threshold, so the gate closes now; the same 1.3 mm standing
    still keeps it open (a sudden_turns iTBS demo fired 7 of 600 pulses that were recorded
    1.5-1.6 mm off target when only the measured error was judged)."""
    ms = 1_000_000
    g = Gate()
    assert g.update(x(0.5, stamp_ns=1000 * ms)).open
    assert g.update(x(1.3, stamp_ns=1033 * ms)).kind == "off_target"  # 24 mm/s: ahead 2.3
    still = Gate()
    assert still.update(x(0.5, stamp_ns=1000 * ms)).open
    for k in range(1, 6):  # the error rose, then stands at 1.3 mm
        v = still.update(x(min(0.5 + 0.2 * k, 1.3), stamp_ns=(1000 + 100 * k) * ms))
    assert v.open
    assert still.update(x(1.3, stamp_ns=1600 * ms)).open
    assert still.update(x(1.33, stamp_ns=1633 * ms)).open  # 0.9 mm/s: ahead 1.37
    rising = Gate()
    assert rising.update(x(0.9, stamp_ns=1000 * ms)).open
    assert rising.update(x(1.1, stamp_ns=1033 * ms)).open  # 6 mm/s: ahead 1.34
    assert rising.update(x(1.3, stamp_ns=1066 * ms)).kind == "off_target"  # ahead 1.54
