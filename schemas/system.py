"""System messages: service health, safety events, the e-stop and operator requests."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from tmsbot.schemas.base import MAX_INT64, Header, Message, NonNegativeFinite
from tmsbot.schemas.geometry import Pose

SafetyKind = Literal[
    "stale",  # input older than allowed
    "lost",  # head tracker lost the head
    "speed",  # head moving faster than allowed
    "workspace",  # goal outside the workspace box
    "proximity",  # goal closer to the head surface than the coil allows
    "step",  # goal jumps further than the step limit
    "estop",  # emergency stop engaged
    "protective_stop",  # the arm's controller refused a command
    "contact",  # coil touches the head (simulator)
    "force",  # contact force above the limit, or a wrench not to be trusted (contact mode)
    "unreachable",  # no inverse-kinematics solution
    "invalid",  # a message failed validation (malformed, or a value beyond plausibility)
    "future",  # a stamp ahead of the receiver's clock by more than the skew allowance
    "replayed",  # a stream message not newer than its publisher's last (seq did not grow)
    "oversized",  # a payload larger than its key allows, dropped unparsed
    "overflow",  # a bounded queue was full: its oldest message was dropped
    "second_publisher",  # a key's consumers are locked to another publisher session
    "no_calibration",  # nothing to compute a goal with
    "no_target",
    "camera_moved",  # the static scene moved against its reference: the camera was knocked
    "slip",  # the MRI registration drifted from re-fits on fresh frames: the head reference moved
]


class Health(Message):
    """Heartbeat of a service, published about once a second on ``<service>/health``."""

    header: Header
    service: str = Field(max_length=64)
    pid: int = Field(ge=0, le=MAX_INT64)
    state: Literal["starting", "running", "degraded", "stopping"]
    uptime_s: NonNegativeFinite
    rss_bytes: int = Field(default=0, ge=0, le=MAX_INT64)
    received: dict[str, int] = Field(default_factory=dict)
    published: dict[str, int] = Field(default_factory=dict)
    #: Messages that failed validation, per key.
    invalid: dict[str, int] = Field(default_factory=dict)
    #: Every refused message, per key and kind (``invalid``, ``oversized``, ``stale``,
    #: ``future``, ``replayed``, ``overflow``).
    refused: dict[str, dict[str, int]] = Field(default_factory=dict)
    last_error: str = Field(default="", max_length=512)
    detail: dict[str, str] = Field(default_factory=dict)


class SafetyEvent(Message):
    """Why motion was held, retracted or stopped (or resumed)."""

    header: Header
    source: str = Field(max_length=64)
    kind: SafetyKind | Literal["resume"]
    action: Literal["hold", "retract", "stop", "resume", "refuse"]
    detail: str = Field(default="", max_length=512)


class EStop(Message):
    """Emergency stop: while ``engaged`` nothing moves; released only by an explicit message."""

    header: Header
    engaged: bool
    reason: str = Field(default="", max_length=256)

    def stamp_exempt(self) -> bool:
        """An engage is accepted whatever its stamp or order: a stop request is never refused."""
        return self.engaged


class OperatorRequest(Message):
    """A request from the operator (CLI, demo, GUI) to a service."""

    header: Header
    action: Literal[
        "teach_target",  # compensator: learn T_head_coil (from T_base_coil below, or the coil now)
        "approach",  # compensator: plan from the coil's pose to the target, then track
        "track",  # compensator: follow the head (the coil is already on target)
        "hold",  # compensator: stop sending goals
        "home",  # compensator: go back to the home pose
        "rebuild_reference",  # head tracker: build a new reference model
        "calibrate",  # calibrator: run the procedure; detail "handeye" or "intrinsics+handeye"
        "mount_tool",  # simulator: the operator swaps the tool; detail "board" or "coil"
        "head_motion",  # simulator: detail = a motion profile name, or "still"
        "sensor_fault",  # simulator: F/T sensor fault; detail "freeze", "bias=<N>" or "clear"
        "register",  # navigator: register the MRI to the head again (after a slip)
    ]
    detail: str = Field(default="", max_length=256)
    #: For ``teach_target``: the coil pose to hold, in the base frame, at ``header.stamp_ns``
    #: (the compensator turns it into ``T_head_coil`` with the head pose of that moment);
    #: absent: the coil's current pose.
    T_base_coil: Pose | None = None
