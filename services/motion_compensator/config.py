"""Settings of the motion-compensator service (env prefix ``TMSBOT_MOTION_COMPENSATOR_``).

Poses in settings are 7 numbers ``(x, y, z, qx, qy, qz, qw)`` (metres, unit quaternion). The
defaults fit the simulator's rig (sim/world.py): head 0.5 m in front of the base, coil face
75 mm out from the flange, an adult head.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

Pose7 = tuple[float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]


class MotionCompensatorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_MOTION_COMPENSATOR_", extra="forbid")

    # --- inputs ---
    #: JSON of a CalibrationResult; when absent the calibrator/result key is used (and queried).
    calibration_file: Path | None = None
    calibration_query_timeout_s: float = Field(default=2.0, gt=0)
    #: A target given directly in the head frame (else it is taught by operator/request).
    target_T_head_coil: Pose7 | None = None
    #: Where the target comes from: "taught" (operator/request teach_target, or the setting
    #: above) or "navigator": ``T_head_mri @ T_mri_coil`` of each accepted
    #: ``navigator/registration`` (a refused or slipped one: no target, hold; teaching refused).
    target_source: Literal["taught", "navigator"] = "taught"
    #: Coil in the flange frame, passed on in every goal for the ik-solver.
    T_flange_coil: Pose7 = (0.0, 0.0, 0.075, 0.0, 0.0, 0.0, 1.0)
    #: Mode once calibration and target exist: "hold" waits for an operator request.
    initial_mode: Literal["hold", "track", "approach"] = "hold"
    #: Teaching uses the head pose nearest the request stamp; it must be at most this far off.
    teach_max_offset_ms: float = Field(default=100.0, gt=0)
    #: The head pose a target is taught with is a constant-velocity line fitted to the poses of
    #: this long before the teach stamp (ms), evaluated at the stamp: a single pose would put
    #: its tracking error (a few tenths of a mm at the coil) into every goal after. 0 = the
    #: nearest pose alone.
    teach_window_ms: float = Field(default=500.0, ge=0, le=2000)
    #: The coil pose used for teaching (when the request has none) must be at most this old.
    max_coil_pose_age_ms: float = Field(default=200.0, gt=0)
    history_s: float = Field(default=2.0, gt=0)

    # --- prediction ---
    predict: bool = True
    #: ik + driver interpolation + controller delay added to (now - source stamp), ms: about
    #: 24 ms of ik, the driver's and the arm's periods (half a period of phase each, a period
    #: until a set-point is reached) and the arm's one-period delay, plus the robot-driver's
    #: command smoothing (its ``command_smoothing_ms``, 50 ms by default: the smoothed path
    #: lags a steady motion by exactly that; the follower and the arm, fed the path's
    #: velocity, add no lag of their own). Measured on 30 deg/s turns: 66 -> 74 ms took the
    #: coil's max error from 3.6 to 2.3 mm.
    downstream_delay_ms: float = Field(default=74.0, ge=0)
    #: The velocity the head is predicted ahead with: "tracker", the head tracker's filtered
    #: velocity where the pose carries one (``HeadPose.velocity_cam``), else the fit below;
    #: "fit", always the fit. On the Kinect v2 nominal profile the fit over 5 poses amplifies
    #: the poses' jitter (clinic demo: the goal's own jitter 0.87 mm / 0.49 deg unpredicted,
    #: 1.47 mm / 0.81 deg predicted at C3); the tracker's filter weighs each frame by its
    #: measured noise.
    predict_velocity: Literal["tracker", "fit"] = "tracker"
    #: Poses the constant-velocity fit uses, and the largest gap it spans.
    predict_window: int = Field(default=5, ge=2)
    predict_max_gap_ms: float = Field(default=120.0, gt=0)
    #: Never predict further ahead than this (ms).
    max_predict_ms: float = Field(default=150.0, ge=0)

    # --- safety gates ---
    max_pose_age_ms: float = Field(default=100.0, gt=0)
    max_head_speed_m_s: float = Field(default=0.10, gt=0)
    max_head_speed_deg_s: float = Field(default=90.0, gt=0)
    workspace_lower_m: Vec3 = (0.0, -0.7, -0.1)
    workspace_upper_m: Vec3 = (1.0, 0.7, 0.9)
    #: Head ellipsoid semi-axes along the head frame x, y, z and its centre (head frame), m.
    #: The tracker's head frame has its origin at the estimated head centre but camera-aligned
    #: axes (services/head_tracker/reference.py), so the default model is a sphere that holds
    #: the cranium, needing no orientation.
    head_semi_axes_m: Vec3 = (0.12, 0.12, 0.12)
    head_centre_m: Vec3 = (0.0, 0.0, 0.0)
    #: A taught target may lie at most this deep inside the head model (the sphere holds the
    #: whole cranium: the demo's C3 target, 5 mm above the scalp, is 16 mm inside it).
    max_target_depth_m: float = Field(default=0.032, ge=0)
    #: The coil's speed limit: goals move at most this fast from the last one (catch-up after
    #: a hold is smooth); above the head's own speed limit so tracking is not slowed.
    max_goal_speed_m_s: float = Field(default=0.06, gt=0)
    max_goal_speed_deg_s: float = Field(default=45.0, gt=0)
    #: Frame the head poses must be expressed in (the head tracker's camera frame).
    camera_frame_id: str = "cam"
    #: Goals may come as close to the head model as the target itself or this, whichever is
    #: closer, minus the tolerance (tracker noise and prediction), m.
    min_clearance_m: float = 0.0
    proximity_tolerance_m: float = Field(default=0.004, ge=0)
    #: A goal may move this far from the last accepted one, plus what the head may move at the
    #: speed limit in the time between them.
    max_step_m: float = Field(default=0.005, gt=0)
    max_step_deg: float = Field(default=3.0, gt=0)
    #: The last goal is the step reference while younger than this; then the coil pose is.
    step_reference_max_age_ms: float = Field(default=500.0, gt=0)
    #: After a pause (no goal for ``step_reference_max_age_ms``) the head may have moved more
    #: than a step from the held coil. ``auto``: the compensator plans a paced path from the
    #: held coil back to the target (the approach planner, its speed and gates) and tracks
    #: again at its end, announced as a ``resume`` event with the reason. ``operator``: it
    #: holds until the operator's next request.
    resume: Literal["auto", "operator"] = "auto"
    #: A re-approach goes straight from the held coil to the target when that chord comes no
    #: closer to the head model than its nearer end less this (m); else it goes round by the
    #: standoff pose as the first approach does.
    rejoin_max_dip_m: float = Field(default=0.001, ge=0)
    #: A path (an approach, a re-approach, a re-plan) is planned only on this many consecutive
    #: tracked head poses, each within the head speed limit of the one before and no further
    #: apart than ``predict_max_gap_ms``: after a stall the tracker's first pose can be a
    #: wrong registration (seen in the fault suite: a 65 mm goal jump for a 40 mm move, LOST
    #: on the next frame), and a path planned from it is planned in the wrong head frame.
    plan_steady_poses: int = Field(default=5, ge=1, le=60)
    #: On a hold while tracking, send one goal backed off along the coil axis.
    retract_on_hold: bool = False
    #: Refusals that always back the coil off (e.g. ["speed"]); by default the arm holds, and
    #: backs off only when the head, still measured, comes closer to the held coil than
    #: the target allows (``retract_when_closer``).
    retract_on_kinds: tuple[str, ...] = ()
    retract_when_closer: bool = True
    #: ... closer by more than this (tighter than proximity_tolerance_m: the coil is held).
    retract_margin_m: float = Field(default=0.002, ge=0)
    retract_distance_m: float = Field(default=0.03, gt=0)

    # --- approach ---
    approach_margin_m: float = Field(default=0.02, ge=0)
    approach_standoff_m: float = Field(default=0.09, gt=0)
    approach_speed_m_s: float = Field(default=0.05, gt=0)
    approach_speed_deg_s: float = Field(default=30.0, gt=0)
    approach_acc_m_s2: float = Field(default=0.10, gt=0)
    approach_acc_deg_s2: float = Field(default=60.0, gt=0)
    approach_rate_hz: float = Field(default=50.0, gt=0, le=500)
    #: After the approach reaches the target: "track" hands over, "hold" stays.
    after_approach: Literal["track", "hold"] = "track"

    # --- contact mode (services/motion_compensator/force.py) ---
    #: ``hover``: the coil keeps the taught target (a set gap) as before. ``contact``: from the
    #: taught target (in free air, where the F/T bias is zeroed) the coil moves along its axis
    #: until the scalp pushes back with ``contact_force_n``, and holds that force; tangent
    #: position and orientation follow the head as in hover.
    target_mode: Literal["hover", "contact"] = "hover"
    contact_force_n: float = Field(default=3.0, gt=0, le=8.0)
    #: Above this force the coil backs off along its axis (``retract_distance_m``) and holds.
    #: 10 N at most; set lower for a sensitive patient.
    force_limit_n: float = Field(default=10.0, gt=0, le=10.0)
    #: Integral gain of the force loop (m/s per N of error): with the simulated scalp's
    #: 1 N/mm a crossover near 5 rad/s, below what the ~0.1 s loop delay allows.
    force_gain_m_s_per_n: float = Field(default=0.005, gt=0, le=0.05)
    #: Inward speed limit of the axial offset (the seek from the hover gap to the scalp).
    force_max_in_speed_m_s: float = Field(default=0.015, gt=0, le=0.05)
    force_max_out_speed_m_s: float = Field(default=0.04, gt=0, le=0.1)
    #: Speed at which the offset returns to hover when the loop is released (m/s).
    force_release_speed_m_s: float = Field(default=0.04, gt=0, le=0.1)
    #: The loop may back the coil off at most this far out of the taught target (m, < 0).
    force_min_offset_m: float = Field(default=-0.02, lt=0, ge=-0.05)
    #: Beyond the taught target the coil goes at most this deep (m): gap + indentation.
    force_max_offset_m: float = Field(default=0.015, gt=0, le=0.03)
    #: No wrench younger than this (ms), or a frozen or jumping one: the force loop stops and
    #: the coil returns to hover; there it re-zeroes on fresh free-air readings (none while
    #: the sensor repeats itself) and engages again. As the head poses' age limit: on the
    #: loaded 2-core demo machine 50 ms went stale at the first contact.
    max_wrench_age_ms: float = Field(default=100.0, gt=0)
    #: A bias step: the median of the newest ``force_jump_window`` readings moves more than
    #: this from the median of the ones before (force.py says why medians, with the figures).
    force_max_jump_n: float = Field(default=1.5, gt=0)
    force_jump_window: int = Field(default=4, ge=1, le=16)
    force_frozen_samples: int = Field(default=20, ge=3)
    #: After the force limit backed the coil off: wait this long (s), then approach again.
    force_reapproach_s: float = Field(default=1.0, ge=0)
    #: Automatic re-arms (after a frozen or jumping wrench, or the limit) allowed within the
    #: window; past that contact waits for the operator (a sensor that keeps failing is not
    #: retried). A stale wrench (the link's fault) re-arms without counting.
    force_max_rearms: int = Field(default=3, ge=0)
    force_rearm_window_s: float = Field(default=60.0, gt=0)
    #: Free-air window the bias is zeroed on before contact (s), and how quiet it must be (N).
    force_zero_window_s: float = Field(default=0.3, gt=0, le=5)
    #: ... and how many fresh readings it needs at least.
    force_zero_min_samples: int = Field(default=10, ge=3)
    force_zero_max_std_n: float = Field(default=0.3, gt=0)
