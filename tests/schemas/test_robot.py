"""Tests of schemas/robot.py: six finite angles, typed command status."""

import numpy as np
import pytest
from pydantic import ValidationError

from tmsbot.schemas.base import Header
from tmsbot.schemas.robot import (
    JOINT_LIMITS_RAD,
    JOINT_SPEED_LIMITS_RAD_S,
    SPEED_TOLERANCE,
    JointCommand,
    JointState,
    ServoCommand,
)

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


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10"])
def test_joint_limits_match_the_kinematic_models(model):
    """The schema's limits are the ik-solver's (two tables of one fact must agree)."""
    from tmsbot.robot import MODELS

    np.testing.assert_array_equal(np.array(JOINT_LIMITS_RAD[model]), MODELS[model].joint_limits_rad)


@pytest.mark.parametrize("cls", [JointState, ServoCommand])
def test_out_of_limit_joints_and_speeds_are_refused(cls):
    """1e308 rad is finite but no angle; 7 rad is beyond every UR joint; 10 rad/s beyond UR5."""
    for q, message in ((1e308, "within"), (-1e308, "within"), (7.0, "joint 2 position 7")):
        with pytest.raises(ValidationError, match=message):
            cls(header=H, position_rad=(0.0, 0.0, q, 0.0, 0.0, 0.0))
    limit = JOINT_SPEED_LIMITS_RAD_S["ur5"][4] * SPEED_TOLERANCE
    cls(header=H, position_rad=Q, velocity_rad_s=(0, 0, 0, 0, limit, 0))
    with pytest.raises(ValidationError, match="joint 4 velocity"):
        cls(header=H, position_rad=Q, velocity_rad_s=(0, 0, 0, 0, limit * 1.01, 0))
    # A UR3's wrists turn twice as fast: the same speed is plausible there.
    cls(header=H, model="ur3", position_rad=Q, velocity_rad_s=(0, 0, 0, 0, limit * 1.01, 0))


def test_joint_command_angles_within_limits():
    with pytest.raises(ValidationError, match="outside ur10"):
        JointCommand(header=H, model="ur10", status="ok", position_rad=(0, 0, 0, 0, 0, -6.3))
    JointCommand(header=H, status="hold", position_rad=None)
