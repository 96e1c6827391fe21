"""Settings of the ik-solver service (env prefix ``TMSBOT_IK_SOLVER_``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class IkSolverSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_IK_SOLVER_", extra="forbid")

    model: Literal["ur3", "ur5", "ur10"] = "ur5"
    #: A goal older than this (now - header.stamp_ns) is answered with "hold", never solved.
    max_goal_age_ms: float = Field(default=150.0, gt=0)
    #: The joint state used to pick the nearest solution must be at most this old.
    max_state_age_ms: float = Field(default=200.0, gt=0)
    #: Per-joint weights of the "least sum of absolute differences" rule.
    weights: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    #: Joint limits (rad), lower then upper per joint; UR joints turn +-2 pi.
    joint_limits_rad: tuple[tuple[float, float], ...] = ((-6.2832, 6.2832),) * 6
    #: |sin(q5)| below this is a wrist singularity: answered "singular".
    wrist_singularity_sin: float = Field(default=0.02, ge=0)
    #: A chosen solution further than this from the current joints (any joint, rad) is refused.
    max_joint_step_rad: float = Field(default=0.6, gt=0)
    #: The same for calibration goals, which move between distant poses on purpose.
    max_calibration_step_rad: float = Field(default=3.2, gt=0)
