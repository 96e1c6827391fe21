"""Head tracking, coil goals, targets, calibration results and simulator ground truth."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from tmsbot.schemas.base import (
    MAX_INT64,
    WORKSPACE_RADIUS_M,
    Finite,
    Header,
    Message,
    NonNegativeFinite,
)
from tmsbot.schemas.geometry import Pose
from tmsbot.schemas.sensors import MAX_PIXELS, CameraIntrinsics

TrackingState = Literal["INITIALISING", "TRACKING", "LOST"]
#: Beyond these a head velocity is no measurement (a head shakes at a few rad/s at most).
MAX_HEAD_RAD_S = 20.0
MAX_HEAD_M_S = 5.0


class HeadPose(Message):
    """The head tracker's estimate ``T_cam_head`` for one depth frame.

    ``T_cam_head`` is present, and may be acted on, only when ``state == "TRACKING"``.
    """

    header: Header
    state: TrackingState
    T_cam_head: Pose | None = None
    #: Fraction of the reference's points matched (0-1).
    fitness: NonNegativeFinite = Field(default=0.0, le=1.0)
    inlier_rmse_m: NonNegativeFinite = Field(default=0.0, le=WORKSPACE_RADIUS_M)
    n_points: int = Field(default=0, ge=0, le=MAX_PIXELS)
    reason: str = Field(default="", max_length=256)
    #: Time the tracker spent on this frame, ns (for the report's per-stage figures).
    compute_ns: int = Field(default=0, ge=0, le=MAX_INT64)
    #: Identifies the head frame H: the stamp of the frame whose reference model defines it.
    #: A new reference (rebuilt, or the tracker restarted) is a new H: targets taught in the old
    #: one no longer apply.
    reference_stamp_ns: int = Field(default=0, ge=0, le=MAX_INT64)
    #: The room and the chair (the static scene) are displaced against their reference: the
    #: camera moved (a knock, a loose clamp) and has not come back; poses are then of a moved
    #: camera and the calibration T_base_cam no longer holds. ``camera_shift_mm`` and
    #: ``camera_turn_deg``: the camera's displacement since the reference (0 before known).
    camera_moved: bool = False
    camera_shift_mm: NonNegativeFinite = Field(default=0.0, le=1e4)
    camera_turn_deg: NonNegativeFinite = Field(default=0.0, le=180.0)
    #: The tracker's filtered velocity of the head frame, in the camera frame: angular
    #: (rad/s about the camera axes, ``R_cam_head`` turning as exp([w] dt) R) then linear (m/s
    #: of the head frame's origin); what a consumer predicts the pose ahead with. None: the
    #: tracker has no filter (or is not TRACKING).
    velocity_cam: tuple[Finite, Finite, Finite, Finite, Finite, Finite] | None = None

    @field_validator("velocity_cam")
    @classmethod
    def _plausible_velocity(cls, v):
        if v is not None and (max(map(abs, v[:3])) > MAX_HEAD_RAD_S or
                              max(map(abs, v[3:])) > MAX_HEAD_M_S):  # fmt: skip
            raise ValueError(
                f"velocity_cam beyond any head's ({MAX_HEAD_RAD_S} rad/s, {MAX_HEAD_M_S} m/s): {v}"
            )
        return v

    @model_validator(mode="after")
    def _pose_when_tracking(self):
        if self.state == "TRACKING" and self.T_cam_head is None:
            raise ValueError("T_cam_head is required when state is 'TRACKING'")
        return self


class CoilGoal(Message):
    """Where the coil should be: ``T_base_coil`` in the robot base frame.

    ``T_flange_coil`` is the tool offset, so the ik-solver can solve for the flange.
    ``mode``: ``track`` follow the head; ``approach`` a waypoint of the approach path;
    ``calibrate`` a calibration pose (``T_flange_coil`` then is the board offset, usually identity).
    """

    header: Header
    T_base_coil: Pose
    T_flange_coil: Pose
    mode: Literal["track", "approach", "calibrate", "retract"] = "track"


class Target(Message):
    """The stimulation target ``T_head_coil`` in the tracker's head frame H."""

    header: Header
    T_head_coil: Pose
    name: str = Field(default="target", max_length=64)


class ResidualStats(Message):
    """Residuals of a fit over a set of poses: RMS and max in millimetres and degrees."""

    n: int = Field(ge=0, le=MAX_INT64)
    rms_mm: NonNegativeFinite
    max_mm: NonNegativeFinite
    rms_deg: NonNegativeFinite
    max_deg: NonNegativeFinite


class CalibrationResult(Message):
    """A versioned hand-eye (and intrinsics) calibration, as served on the calibration key."""

    header: Header
    version: int = Field(default=1, ge=1, le=MAX_INT64)
    created_iso: str = Field(max_length=64)
    robot_id: str = Field(max_length=64)
    camera_id: str = Field(max_length=64)
    T_base_cam: Pose
    T_flange_marker: Pose
    #: Predicted 1-sigma of T_base_cam: translation x, y, z (mm), rotation x, y, z (deg).
    sigma_T_base_cam: tuple[Finite, Finite, Finite, Finite, Finite, Finite]
    sigma_T_flange_marker: tuple[Finite, Finite, Finite, Finite, Finite, Finite]
    train: ResidualStats
    test: ResidualStats
    rss: NonNegativeFinite
    n_poses: int = Field(ge=0, le=MAX_INT64)
    intrinsics: CameraIntrinsics | None = None
    method: str = Field(default="qr24+refine", max_length=64)
    data_file: str = Field(default="", max_length=512)


class SimTruth(Message):
    """Ground truth from the simulator, for evaluation only (recorder and report)."""

    header: Header
    T_base_head: Pose
    T_base_cam: Pose
    T_base_flange: Pose
    T_base_coil: Pose
    T_cam_head: Pose
    #: The simulator's stimulation target on the scalp (what a neuronavigation system knows).
    T_base_target: Pose | None = None
    #: Coil-to-target error against the simulator's own target (when one is set).
    coil_error_mm: NonNegativeFinite | None = None
    coil_error_deg: NonNegativeFinite | None = None
    #: Smallest distance coil <-> head surface (negative: penetration), mm.
    coil_clearance_mm: Finite | None = None
