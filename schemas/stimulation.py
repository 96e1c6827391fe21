"""Stimulation messages: one record per TMS pulse, the session's state, and the operator's
session requests."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from tmsbot.schemas.base import MAX_INT64, Finite, Header, Message, NonNegativeFinite
from tmsbot.schemas.geometry import Pose
from tmsbot.schemas.tracking import TrackingState

StimulatorBackend = Literal["sim", "magstim", "magventure", "external"]


class PulseError(Message):
    """The coil's error to the planned target at the pulse, in the navigators' terms (mm,
    deg; the coil's +z axis into the head): ``distance_mm`` centre to centre,
    ``target_error_mm`` the target's distance from the coil's axis line, ``angular_error_deg``
    the tilt between the axes, ``twist_error_deg`` the signed rotation about the axis,
    ``rotation_deg`` the whole rotation."""

    distance_mm: NonNegativeFinite
    target_error_mm: NonNegativeFinite
    angular_error_deg: NonNegativeFinite
    twist_error_deg: Finite
    rotation_deg: NonNegativeFinite


class Pulse(Message):
    """One delivered TMS pulse and where the coil was.

    ``header.stamp_ns`` is the pulse's time (the trigger leaving us, or an external trigger's
    stamp); ``header.frame_id`` is ``head``. Poses are interpolated to that time from the
    arm's measured coil pose and the head tracker's poses (``coil_pose_gap_ms`` /
    ``head_pose_gap_ms``: 0 when bracketed by samples, else the distance to the nearest
    one). ``enabled``: the gate was open when it fired (an external trigger can fire while
    it is closed: then ``on_target`` is False whatever the error says).
    """

    header: Header
    index: int = Field(ge=0, le=MAX_INT64)
    protocol: str = Field(max_length=64)
    backend: StimulatorBackend
    intensity_pct_mso: float = Field(ge=0.0, le=100.0)
    #: The protocol's position of this pulse (-1 for an external trigger).
    planned_index: int = Field(default=-1, ge=-1, le=MAX_INT64)
    train: int = Field(default=-1, ge=-1, le=MAX_INT64)
    #: When the schedule wanted it (after holds and pauses), and the unshifted plan (ns).
    due_ns: int = Field(default=0, ge=0, le=MAX_INT64)
    planned_ns: int = Field(default=0, ge=0, le=MAX_INT64)
    held_ms: NonNegativeFinite = 0.0
    hold_reason: str = Field(default="", max_length=64)
    enabled: bool
    on_target: bool
    gate_reason: str = Field(default="", max_length=128)
    T_base_coil: Pose | None = None
    T_cam_coil: Pose | None = None
    T_head_coil: Pose | None = None
    T_head_target: Pose | None = None
    error: PulseError | None = None
    tracking_state: TrackingState | Literal["NONE"] = "NONE"
    force_n: Finite | None = None
    coil_pose_gap_ms: Finite = 0.0
    head_pose_gap_ms: Finite = 0.0
    #: Pulse stamp to the record's publication (ms): how long the record waited for poses.
    record_latency_ms: NonNegativeFinite = 0.0


class StimulatorState(Message):
    """The session as the stimulator sees it, published on change and twice a second."""

    header: Header
    state: Literal["idle", "ready", "running", "paused", "done", "aborted", "error"]
    backend: StimulatorBackend
    protocol: str = Field(default="", max_length=64)
    intensity_pct_mso: float = Field(default=0.0, ge=0.0, le=100.0)
    pulses_planned: int = Field(default=0, ge=0, le=MAX_INT64)
    pulses_fired: int = Field(default=0, ge=0, le=MAX_INT64)
    #: Pulses held back (each once) and skipped, by the gate's reason.
    held_back: dict[str, int] = Field(default_factory=dict)
    skipped: dict[str, int] = Field(default_factory=dict)
    #: External triggers refused by the rate limit, and pulses fired while disabled.
    refused_triggers: int = Field(default=0, ge=0, le=MAX_INT64)
    off_target_pulses: int = Field(default=0, ge=0, le=MAX_INT64)
    gate_open: bool = False
    gate_reason: str = Field(default="", max_length=128)
    holding: str = Field(default="", max_length=128)
    detail: str = Field(default="", max_length=512)


class StimulationRequest(Message):
    """The operator's session command to the stimulator: ``start`` (``protocol`` a name the
    stimulator knows, or empty for its configured one), ``pause``, ``resume``, ``abort``."""

    header: Header
    action: Literal["start", "pause", "resume", "abort"]
    protocol: str = Field(default="", max_length=64)
    intensity_pct_mso: float | None = Field(default=None, gt=0.0, le=100.0)
