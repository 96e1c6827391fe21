"""Tests of schemas/system.py: health, safety events, e-stop, operator requests."""

import pytest
from pydantic import ValidationError

from tmsbot.schemas.base import Header
from tmsbot.schemas.system import EStop, Health, OperatorRequest, SafetyEvent

H = Header(stamp_ns=1, seq=0, frame_id="none")


def test_health_round_trip():
    health = Health(
        header=H,
        service="ik-solver",
        pid=42,
        state="running",
        uptime_s=1.5,
        invalid={"tmsbot/bench/x": 2},
    )
    assert Health.from_json(health.to_json()) == health
    with pytest.raises(ValidationError, match="uptime_s"):
        Health(header=H, service="x", pid=1, state="running", uptime_s=float("inf"))


def test_safety_event_kinds_are_closed():
    event = SafetyEvent(header=H, source="motion_compensator", kind="stale", action="hold")
    assert SafetyEvent.from_json(event.to_json()) == event
    with pytest.raises(ValidationError, match="kind"):
        SafetyEvent(header=H, source="x", kind="bored", action="hold")


def test_estop_and_request():
    assert EStop.from_json(EStop(header=H, engaged=True, reason="test").to_json()).engaged
    request = OperatorRequest(header=H, action="teach_target")
    assert OperatorRequest.from_json(request.to_json()) == request
    with pytest.raises(ValidationError, match="action"):
        OperatorRequest(header=H, action="dance")
