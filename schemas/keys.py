"""The key registry: every key on the bus, the model that travels on it and who publishes it.

Keys are ``tmsbot/<rig>/<producer>/<topic>``, lowercase, general to specific. Services name keys
by their registry name (``"head_tracker/pose"``) and resolve them for a rig with :func:`key`.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Literal

from tmsbot.schemas.base import Message
from tmsbot.schemas.force import Wrench
from tmsbot.schemas.geometry import Transform
from tmsbot.schemas.navigation import (
    NavigationError,
    NavigationPlan,
    NavigationRegistration,
    ScalpMesh,
)
from tmsbot.schemas.robot import JointCommand, JointState, ServoCommand
from tmsbot.schemas.sensors import CameraIntrinsics, DepthFrame, InfraredFrame
from tmsbot.schemas.stimulation import Pulse, StimulationRequest, StimulatorState
from tmsbot.schemas.system import EStop, Health, OperatorRequest, SafetyEvent
from tmsbot.schemas.tracking import CalibrationResult, CoilGoal, HeadPose, SimTruth, Target

DEFAULT_RIG = "bench"
ROOT = "tmsbot"
_CHUNK = re.compile(r"^[a-z0-9_]+$")


#: Largest legal payload of a small message (a pose, a command, a heartbeat), bytes: the
#: largest on a demo run is a heartbeat of a few kB.
SMALL_PAYLOAD_BYTES = 64 * 1024
#: Largest legal depth or infrared frame, bytes: a whole 1024x1024 16-bit image (a larger
#: depth camera than the Kinect v2's 512x424) is 2.8 MB as base64 JSON; a full 512x424 frame
#: is ~600 kB, the simulator's cropped head frames ~16 kB.
FRAME_PAYLOAD_BYTES = 3 * 1024 * 1024
#: A message of the control loop older than this when it arrives (s, receive time -
#: ``header.stamp_ns``) is refused by the bus: it is no late message (a process stopped and
#: resumed, a stalled link) but a wrong clock, a zero or a copy. Later than their own, tighter
#: limits (100-200 ms) but younger than this, messages still reach the services, whose rules
#: hold the arm and say "stale"; what the bus refuses never becomes anybody's newest value.
LOOP_MAX_AGE_S = 3.0
#: The arm's own keys (joint states, set-points, forward-kinematics poses) are refused
#: sooner: a UR controller drops a servo set-point older than a few periods, and a copy of
#: the arm's state from a moment ago is no state of the arm (every consumer allows at most
#: 200 ms). Joint commands keep the loop's bound: a "hold" answering a stale goal carries
#: the goal's stamp, and the driver's own rule holds on it.
ARM_MAX_AGE_S = 0.25
#: Heartbeats, safety events, truth and operator input.
SLOW_MAX_AGE_S = 10.0


@dataclass(frozen=True)
class KeySpec:
    """One key: ``name`` is ``<producer>/<topic>``; ``kind`` says how subscribers treat it.

    ``stream``: keep the newest value (frames, poses, state). ``command``: queue every message.
    ``truth``: simulator ground truth, for the recorder and the report only.

    ``max_payload_bytes``: a larger payload is dropped unparsed (and counted) by every
    subscriber. ``max_age_s``: a message whose ``header.stamp_ns`` is older than this when it
    arrives is refused; None for values that keep the stamp they were made at (a calibration,
    a taught target). Exceptions to the defaults are in ``_LIMITS``.

    ``producers``: ``one`` (every key but a few): only the producer service (the name's first
    chunk, :attr:`producer`) publishes it, and every consumer locks the key to one publisher
    session (``services/bus_admission.py``,
    :class:`~tmsbot.services.publisher_lock.PublisherLock`); ``many``: the keys anyone may
    send (the operator's input and the e-stop: a console, the demo, the router's e-stop
    relay), where only access control decides who may put.
    """

    name: str
    model: type[Message]
    kind: Literal["stream", "command", "truth"]
    description: str
    max_payload_bytes: int = SMALL_PAYLOAD_BYTES
    max_age_s: float | None = LOOP_MAX_AGE_S
    producers: Literal["one", "many"] = "one"

    @property
    def producer(self) -> str:
        """The producer's chunk (``head_tracker``): the service that publishes the key."""
        return self.name.split("/", 1)[0]


SERVICES = (
    "sim",
    "camera",
    "head_tracker",
    "calibrator",
    "ik_solver",
    "motion_compensator",
    "robot_driver",
    "recorder",
    "supervisor",
    "stimulator",
    "navigator",
    "phantom",
)

_SPECS = [
    KeySpec("sim/depth", DepthFrame, "stream", "rendered Kinect v2 depth, 16UC1 mm, 30 Hz"),
    KeySpec("sim/ir", InfraredFrame, "stream", "rendered infrared amplitude, same grid as depth"),
    KeySpec("sim/joint_state", JointState, "stream", "the simulated arm's measured joints"),
    KeySpec("sim/safety", SafetyEvent, "command", "protective stops and contact in the sim"),
    KeySpec("sim/truth/state", SimTruth, "truth", "ground truth poses and coil error"),
    KeySpec("sim/wrench", Wrench, "stream", "the simulated flange F/T sensor (raw, biased)"),
    KeySpec("sim/truth/wrench", Wrench, "truth", "true coil-scalp contact wrench"),
    KeySpec("camera/depth", DepthFrame, "stream", "depth frames with intrinsics, any source"),
    KeySpec("camera/ir", InfraredFrame, "stream", "infrared frames, any source"),
    KeySpec("camera/intrinsics", CameraIntrinsics, "stream", "the camera's intrinsics"),
    KeySpec("head_tracker/pose", HeadPose, "stream", "T_cam_head per depth frame + state"),
    KeySpec("calibrator/result", CalibrationResult, "stream", "current calibration (queryable)"),
    KeySpec("calibrator/goal", CoilGoal, "stream", "flange goals while collecting poses"),
    KeySpec("motion_compensator/goal", CoilGoal, "stream", "T_base_coil per head pose"),
    KeySpec("motion_compensator/target", Target, "stream", "taught target T_head_coil"),
    KeySpec("motion_compensator/safety", SafetyEvent, "command", "why the compensator holds"),
    KeySpec("ik_solver/joint_command", JointCommand, "stream", "chosen joint angles per goal"),
    KeySpec("robot_driver/servo", ServoCommand, "stream", "controller-rate set-points"),
    KeySpec("robot_driver/joint_state", JointState, "stream", "the arm's joint state"),
    KeySpec("robot_driver/flange_pose", Transform, "stream", "T_base_flange by forward kin."),
    KeySpec("robot_driver/coil_pose", Transform, "stream", "T_base_coil by forward kinematics"),
    KeySpec("robot_driver/safety", SafetyEvent, "command", "why the driver holds or stops"),
    KeySpec("robot_driver/wrench", Wrench, "stream", "flange force/torque (N, N m)"),
    KeySpec("operator/estop", EStop, "command", "emergency stop: engage / release"),
    KeySpec("operator/request", OperatorRequest, "command", "teach, approach, track, hold"),
    KeySpec("stimulator/pulse", Pulse, "command", "every TMS pulse: time, intensity, coil pose"),
    KeySpec("stimulator/state", StimulatorState, "stream", "the stimulation session's state"),
    KeySpec("operator/stimulation", StimulationRequest, "command", "start/pause/resume/abort"),
    KeySpec("navigator/plan", NavigationPlan, "stream", "head model and planned coil targets"),
    KeySpec("navigator/registration", NavigationRegistration, "stream", "T_head_mri, TRE"),
    KeySpec("navigator/error", NavigationError, "stream", "coil vs plan, on-target flag"),
    KeySpec("navigator/scalp", ScalpMesh, "stream", "the plan's scalp for viewers, MRI m"),
    KeySpec("phantom/joint_state", JointState, "stream", "the phantom robot's joints, own clock"),
] + [
    KeySpec(f"{service}/health", Health, "stream", f"heartbeat of {service}")
    for service in SERVICES
]

_SPECS += [
    # Input the bus runtime refused, once per change (services with no safety key of their own).
    KeySpec(f"{service}/safety", SafetyEvent, "command", f"input refused by {service}")
    for service in SERVICES
    if not any(spec.name == f"{service}/safety" for spec in _SPECS)
]

_FRAME = {"max_payload_bytes": FRAME_PAYLOAD_BYTES}
_SLOW = {"max_age_s": SLOW_MAX_AGE_S}
_ARM = {"max_age_s": ARM_MAX_AGE_S}
#: Exceptions to KeySpec's default payload size and age, by key (a glob-free name).
_LIMITS: dict[str, dict[str, object]] = {
    **{name: _FRAME for name in ("sim/depth", "sim/ir", "camera/depth", "camera/ir")},
    **{
        name: _ARM
        for name in (
            "sim/joint_state",
            "robot_driver/servo",
            "robot_driver/joint_state",
            "robot_driver/flange_pose",
            "robot_driver/coil_pose",
            "sim/wrench",
            "robot_driver/wrench",
        )
    },
    "calibrator/result": {"max_age_s": None},
    "motion_compensator/target": {"max_age_s": None},
    "navigator/plan": {"max_age_s": None},
    "navigator/registration": {"max_age_s": None},
    "navigator/scalp": {"max_age_s": None, "max_payload_bytes": FRAME_PAYLOAD_BYTES},
    "sim/truth/state": _SLOW,
    "sim/truth/wrench": _SLOW,
    "operator/estop": _SLOW | {"producers": "many"},
    "operator/request": _SLOW | {"producers": "many"},
    # A pulse's record waits for the poses after it (<= 0.2 s); the state is a slow stream.
    "stimulator/pulse": _SLOW,
    "stimulator/state": _SLOW,
    "operator/stimulation": _SLOW | {"producers": "many"},
    **{f"{service}/health": _SLOW for service in SERVICES},
    **{f"{service}/safety": _SLOW for service in SERVICES},
}
_SPECS = [dataclasses.replace(spec, **_LIMITS.get(spec.name, {})) for spec in _SPECS]

REGISTRY: dict[str, KeySpec] = {spec.name: spec for spec in _SPECS}


def key(name: str, rig: str = DEFAULT_RIG) -> str:
    """Full key expression of a registered key, e.g. ``tmsbot/bench/head_tracker/pose``.

    Raises
    ------
    ValueError
        If ``name`` is not registered or ``rig`` is not a lowercase key chunk.
    """
    if name not in REGISTRY:
        raise ValueError(f"unknown key {name!r}; known: {', '.join(sorted(REGISTRY))}")
    check_rig(rig)
    return f"{ROOT}/{rig}/{name}"


def check_rig(rig: str) -> str:
    if not _CHUNK.match(rig):
        raise ValueError(f"rig must match [a-z0-9_]+, got {rig!r}")
    return rig


def spec_for_key(full_key: str) -> KeySpec | None:
    """The registry entry for a full key (``tmsbot/<rig>/<name>``), or None if unregistered."""
    parts = full_key.split("/", 2)
    if len(parts) != 3 or parts[0] != ROOT:
        return None
    return REGISTRY.get(parts[2])


def all_keys(rig: str = DEFAULT_RIG) -> list[str]:
    return [key(name, rig) for name in REGISTRY]
