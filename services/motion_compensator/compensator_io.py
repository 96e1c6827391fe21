"""The motion compensator's inputs and outputs as plain values: head and coil poses in; goals,
safety events and what one input caused out."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class HeadSample:
    """One head pose from the tracker.

    Attributes
    ----------
    stamp_ns : int
        When the depth frame was measured (ns since the epoch).
    T_cam_head : (4, 4) ndarray or None
        Head in the camera frame (m); present (and used) only while ``state`` is TRACKING.
    reference_stamp_ns : int
        Identifies the tracker's head frame H: a new reference is a new H.
    state : str
        The tracker's state (``TRACKING``, ``LOST``, ...).
    source_stamp_ns : int
        Stamp of the depth frame the pose derives from (latency is measured from it); 0: unknown.
    frame_id : str
        Frame the pose is expressed in; must be the settings' ``camera_frame_id``.
    velocity_cam : (6,) ndarray or None
        The tracker's filtered velocity (rad/s about the camera axes, then m/s of the head
        frame's origin; ``HeadPose.velocity_cam``), or None.
    """

    stamp_ns: int
    T_cam_head: np.ndarray | None
    reference_stamp_ns: int
    state: str = "TRACKING"
    source_stamp_ns: int = 0
    frame_id: str = "cam"
    #: The tracker saw the camera move (the static scene displaced): T_base_cam no longer holds.
    camera_moved: bool = False
    velocity_cam: np.ndarray | None = None

    @property
    def tracking(self) -> bool:
        return self.state == "TRACKING"


@dataclass(frozen=True)
class CoilPose:
    """The coil as the robot measures it: ``T_base_coil`` (4, 4), m, measured at ``stamp_ns``."""

    stamp_ns: int
    T_base_coil: np.ndarray


@dataclass(frozen=True)
class Goal:
    """A goal to send: ``T_base_coil`` (4, 4) m, the goal ``mode`` (``track``, ``approach``,
    ``retract``), the head pose's ``stamp_ns`` and ``source_stamp_ns`` it was computed from."""

    T_base_coil: np.ndarray
    mode: str
    stamp_ns: int
    source_stamp_ns: int = 0


@dataclass(frozen=True)
class Event:
    """A safety event to publish: ``kind``, ``action`` (hold, retract, stop, resume), detail."""

    kind: str
    action: str
    detail: str
    stamp_ns: int


@dataclass
class Output:
    """What one input caused: goals and events in order, and whether the target changed."""

    goals: list[Goal] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    target_changed: bool = False
