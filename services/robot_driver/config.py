"""Settings of the robot-driver service (env prefix ``TMSBOT_ROBOT_DRIVER_``).

Defaults drive the simulator (``backend=sim``) at the CB3 controller rate (8 ms); for an
e-Series arm set ``control_period_ms=2`` (and ``rtde_frequency_hz=500``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

Vec6 = tuple[float, float, float, float, float, float]
Pose7 = tuple[float, float, float, float, float, float, float]


class RobotDriverSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_ROBOT_DRIVER_", extra="forbid")

    backend: Literal["sim", "ur-rtde"] = "sim"
    model: Literal["ur3", "ur5", "ur10"] = "ur5"
    #: Period of the servo loop (ms): 8 for CB3 (125 Hz), 2 for e-Series (500 Hz).
    control_period_ms: float = Field(default=8.0, ge=1.0, le=100.0)
    #: Step at once when a joint command arrives between periods (the periods re-phased to
    #: it), rather than at the next period: the set-point carries a command half a period
    #: (4 ms at 125 Hz) sooner on average. A UR controller still samples at its own rate.
    step_on_command: bool = True
    #: Limits of the interpolated set-points, per joint (the simulated arm allows 3.14 rad/s
    #: and 20 rad/s^2). Where a set-point would break them every joint slows together
    #: (interpolate.Follower.step_together). 8 rad/s^2 slowed the wrist on 30 deg/s head
    #: turns and, under load, after a stale hold; 15 does not.
    max_joint_speed_rad_s: Vec6 = (1.5,) * 6
    max_joint_acc_rad_s2: Vec6 = (15.0,) * 6
    #: The coil's own speed limit (m/s), whatever the joints may do: near a head, catching
    #: up after a pause must not become a sweep. Above the compensator's 60 mm/s.
    max_coil_speed_m_s: float = Field(default=0.08, gt=0)
    #: The same while following the calibrator (no patient at the rig then).
    max_coil_speed_calibration_m_s: float = Field(default=0.25, gt=0)
    #: A joint command older than this (now - header.stamp_ns) is not followed: hold.
    max_command_age_ms: float = Field(default=150.0, gt=0)
    #: A command further than this from the current set-point on any joint is refused: hold.
    max_command_step_rad: float = Field(default=0.35, gt=0)
    #: The same for the calibrator's goals, which jump between distant poses on purpose (the
    #: follower still moves there within the speed and acceleration limits).
    max_calibration_step_rad: float = Field(default=3.2, gt=0)
    #: With no joint state younger than this, no set-point is sent (ms).
    max_state_age_ms: float = Field(default=100.0, gt=0)
    #: Time constant (ms) of the low-pass on the commanded joint vector (interpolate.py's
    #: CommandSmoother; servoJ's lookahead does the same on a UR); 0 = off. The motion
    #: compensator's ``downstream_delay_ms`` includes it.
    command_smoothing_ms: float = Field(default=50.0, ge=0, le=200)
    #: Follow the commands' own velocity between commands (at most this far ahead).
    extrapolate: bool = False
    extrapolate_max_ms: float = Field(default=50.0, ge=0)
    #: Coil in the flange frame (x, y, z, qx, qy, qz, qw), for robot_driver/coil_pose.
    T_flange_coil: Pose7 = (0.0, 0.0, 0.075, 0.0, 0.0, 0.0, 1.0)
    #: Joint state and poses are republished at most this often (Hz).
    state_rate_hz: float = Field(default=125.0, gt=0)

    # --- ur-rtde backend ---
    rtde_host: str = "192.168.1.10"
    rtde_frequency_hz: float = Field(default=125.0, gt=0)
    #: servoJ lookahead time (s, UR allows 0.03-0.2) and gain (100-2000).
    rtde_lookahead_time_s: float = Field(default=0.1, ge=0.03, le=0.2)
    rtde_gain: float = Field(default=300.0, ge=100, le=2000)
    #: servoJ speed and acceleration arguments (unused by current URScript servoj, passed on).
    rtde_velocity: float = Field(default=0.5, gt=0)
    rtde_acceleration: float = Field(default=0.5, gt=0)
    #: Deceleration of servoStop on a hold-to-stop (rad/s^2).
    rtde_stop_acc_rad_s2: float = Field(default=10.0, gt=0)
    #: The TCP configured on the controller, in the flange (x, y, z, qx, qy, qz, qw): the
    #: controller's TCP force (robot_driver/wrench) is given at it. The flange by default.
    rtde_T_flange_tcp: Pose7 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
