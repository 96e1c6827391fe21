"""Robot messages: joint state, joint commands from the ik-solver, servo set-points to the arm."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from tmsbot.schemas.base import MAX_INT64, Header, Message, Vector6

RobotModel = Literal["ur3", "ur5", "ur10"]

ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

_TWO_PI = 2.0 * math.pi
#: Joint position limits (rad), per joint, of each model: every UR joint turns +-360 deg (as
#: ``tmsbot.robot.MODELS``; a test holds the two equal).
JOINT_LIMITS_RAD: dict[str, tuple[tuple[float, float], ...]] = {
    name: ((-_TWO_PI, _TWO_PI),) * 6 for name in ("ur3", "ur5", "ur10")
}
#: Joint speed limits (rad/s) of the CB-series arms as Universal Robots publish them: UR3
#: 180 deg/s (base, shoulder, elbow) and 360 deg/s (wrists), UR5 180 deg/s, UR10 120 deg/s
#: (base, shoulder) and 180 deg/s (the rest).
JOINT_SPEED_LIMITS_RAD_S: dict[str, tuple[float, ...]] = {
    "ur3": (math.pi,) * 3 + (_TWO_PI,) * 3,
    "ur5": (math.pi,) * 6,
    "ur10": (2 * math.pi / 3,) * 2 + (math.pi,) * 4,
}
#: A measured or commanded velocity may exceed the published limit by this factor (a
#: measurement overshoots); beyond it the message is refused, not clipped.
SPEED_TOLERANCE = 1.25


def check_joints(
    model: str, position_rad: tuple[float, ...] | None, velocity_rad_s: tuple[float, ...] | None
) -> None:
    """Refuse joint angles outside ``model``'s limits and speeds beyond its speed limits.

    Raises
    ------
    ValueError
        Naming the joint, its value and the limit.
    """
    if position_rad is not None:
        for i, (q, (lo, hi)) in enumerate(zip(position_rad, JOINT_LIMITS_RAD[model], strict=True)):
            if not lo <= q <= hi:
                raise ValueError(
                    f"joint {i} position {q:.6g} rad outside {model}'s [{lo:.4f}, {hi:.4f}] rad"
                )
    if velocity_rad_s is not None:
        limits = JOINT_SPEED_LIMITS_RAD_S[model]
        for i, (qd, limit) in enumerate(zip(velocity_rad_s, limits, strict=True)):
            if abs(qd) > limit * SPEED_TOLERANCE:
                raise ValueError(
                    f"joint {i} velocity {qd:.6g} rad/s beyond {model}'s "
                    f"{limit:.3f} rad/s (x{SPEED_TOLERANCE})"
                )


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

    @model_validator(mode="after")
    def _within_limits(self):
        check_joints(self.model, self.position_rad, self.velocity_rad_s)
        return self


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
    goal_seq: int = Field(default=0, ge=0, le=MAX_INT64)
    goal_source: str = Field(default="", max_length=64)
    detail: str = Field(default="", max_length=256)

    @model_validator(mode="after")
    def _position_when_ok(self):
        if self.status == "ok" and self.position_rad is None:
            raise ValueError("position_rad is required when status is 'ok'")
        check_joints(self.model, self.position_rad, None)
        return self


class ServoCommand(Message):
    """One controller-rate set-point from the robot-driver to the arm (servoJ-like)."""

    header: Header
    model: RobotModel = "ur5"
    position_rad: Vector6
    velocity_rad_s: Vector6 = ZERO6
    #: Reset a protective stop before applying the set-point (operator action only).
    reset_protective_stop: bool = False

    @model_validator(mode="after")
    def _within_limits(self):
        check_joints(self.model, self.position_rad, self.velocity_rad_s)
        return self
