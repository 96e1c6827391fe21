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
