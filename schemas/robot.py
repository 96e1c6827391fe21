"""Robot messages: joint state, joint commands from the ik-solver, servo set-points to the arm."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from tmsbot.schemas.base import Header, Message, Vector6

RobotModel = Literal["ur3", "ur5", "ur10"]

ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class JointState(Message):
    """Measured joint state of the arm: angles in radians, velocities in rad/s."""

    header: Header
    model: RobotModel = "ur5"
    position_rad: Vector6
    velocity_rad_s: Vector6 = ZERO6
    #: True while the controller refuses motion (UR protective stop) until it is reset.
    protective_stop: bool = False
    #: True when the arm has converged on its last set-point (|q - target| small, |qd| small).
    settled: bool = False


class JointCommand(Message):
    """The ik-solver's answer to a coil goal.

    ``status == "ok"``: ``position_rad`` is the chosen solution. Any other status is a reason the
    goal could not be turned into angles; downstream treats it as *hold*.
    """

    header: Header
    model: RobotModel = "ur5"
    status: Literal["ok", "unreachable", "singular", "limits", "hold"]
    position_rad: Vector6 | None = None
    #: seq of the goal this answers, and its producer: lets the report chain stages.
    goal_seq: int = Field(default=0, ge=0)
    goal_source: str = Field(default="", max_length=64)
    detail: str = Field(default="", max_length=256)

    @model_validator(mode="after")
    def _position_when_ok(self):
        if self.status == "ok" and self.position_rad is None:
            raise ValueError("position_rad is required when status is 'ok'")
        return self


class ServoCommand(Message):
    """One controller-rate set-point from the robot-driver to the arm (servoJ-like)."""

    header: Header
    model: RobotModel = "ur5"
    position_rad: Vector6
    velocity_rad_s: Vector6 = ZERO6
    #: Reset a protective stop before applying the set-point (operator action only).
    reset_protective_stop: bool = False
