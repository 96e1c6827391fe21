"""Tests of schemas/robot.py: six finite angles, typed command status."""

import pytest
from pydantic import ValidationError

from tmsbot.schemas.base import Header
from tmsbot.schemas.robot import JointCommand, JointState, ServoCommand

H = Header(stamp_ns=1, seq=0, frame_id="joints")
Q = (0.0, -1.2, 1.1, -1.5, -1.57, 0.3)


def test_joint_state_round_trip():
    state = JointState(header=H, position_rad=Q, velocity_rad_s=(0.1,) * 6)
    assert JointState.from_json(state.to_json()) == state


@pytest.mark.parametrize(
    "position, message",
    [
        ((0.0,) * 5, "position_rad"),
        ((0.0,) * 7, "position_rad"),
        ((0, 0, 0, 0, 0, float("nan")), "finite"),
    ],
)
def test_joint_state_rejects(position, message):
    with pytest.raises(ValidationError, match=message):
        JointState(header=H, position_rad=position)


def test_joint_state_rejects_unknown_model():
    with pytest.raises(ValidationError, match="model"):
        JointState(header=H, model="kuka", position_rad=Q)


def test_command_needs_angles_only_when_ok():
    JointCommand(header=H, status="unreachable")
    ok = JointCommand(
        header=H, status="ok", position_rad=Q, goal_seq=4, goal_source="motion_compensator"
    )
    assert JointCommand.from_json(ok.to_json()) == ok
    with pytest.raises(ValidationError, match="position_rad is required"):
        JointCommand(header=H, status="ok")
    with pytest.raises(ValidationError, match="status"):
        JointCommand(header=H, status="maybe")


def test_servo_command_round_trip():
    servo = ServoCommand(header=H, position_rad=Q)
    assert ServoCommand.from_json(servo.to_json()) == servo
