"""Who may do what on the secured bus: one user per service, the operator, a read-only observer.

What a user may *put* is not written here: it is every registry key whose producer chunk is the
user's (``schemas/keys.py``), so a new key is owned, and allowed to its producer, the moment it
is registered. What a user *consumes* is listed here, service by service, and
``tests/deploy/test_acl_generated.py`` checks the list against the registry names each
service's source mentions, so a new subscription cannot be forgotten either (nor a stale grant
left behind).

E-stop. zenoh's access control decides on the key and the user, never on the payload, so one
key cannot be "engage for everyone, release for the operator". Consumers listen to
``operator/estop``, which only the operator may put (engage and release). Every other user may
put its own engage key ``<chunk>/estop``; the router, the one process that must be up for
anything to move, relays each ``engaged: true`` arriving there onto ``operator/estop``
(``tmsbot.services.security.estop``) and drops a release. The chunk of the key says who pressed
(zenoh's access control makes it unforgeable), and no consumer had to change.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tmsbot.schemas.keys import REGISTRY

#: The registry name of the e-stop every consumer listens to.
ESTOP = "operator/estop"
#: The topic of each user's own e-stop button: ``<chunk>/estop``.
ENGAGE_TOPIC = "estop"
#: Key expression of every rig: rules hold for all rigs (``tmsbot/<rig>/...``).
RIGS = "tmsbot/*"
EVERYTHING = "tmsbot/**"
HEALTH = "tmsbot/*/*/health"


@dataclass(frozen=True)
class User:
    """One zenoh user.

    ``consumes``: registry names it subscribes to (and is sent); ``reads_all``: subscribes to
    ``tmsbot/**`` and is sent everything (recorder, observer, operator console). ``queries``:
    registry names whose queryable it asks; ``serves``: names whose queryable it answers
    (each must be a key it owns).
    """

    name: str
    role: str
    description: str
    consumes: tuple[str, ...] = ()
    reads_all: bool = False
    queries: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    #: Lab hosts (certificate common names) it may connect from on the TLS bus.
    hosts: tuple[str, ...] = ("robot-pc",)
    #: Commands that log in as this user.
    used_by: tuple[str, ...] = field(default=())

    @property
    def chunk(self) -> str:
        """Its producer chunk in keys: ``head_tracker`` for ``head-tracker``."""
        return self.name.replace("-", "_")

    @property
    def owns(self) -> tuple[str, ...]:
        """Registry names it may put: the keys whose producer is its chunk."""
        return tuple(name for name, spec in REGISTRY.items() if spec.producer == self.chunk)

    @property
    def engage_key(self) -> str:
        """Registry-style name of its e-stop button (``operator/estop`` for the operator)."""
        return f"{self.chunk}/{ENGAGE_TOPIC}"


ROBOT_PC = "robot-pc"
CAMERA_PC = "camera-pc"

USERS: tuple[User, ...] = (
    User(
        "sim",
        "service",
        "the simulated arm and camera (stands for the controller and the Kinect)",
        consumes=("robot_driver/servo", "operator/request"),
        used_by=("tmsbot run sim",),
    ),
    User(
        "camera",
        "service",
        "depth and infrared frames with intrinsics",
        consumes=("sim/depth", "sim/ir"),
        hosts=(CAMERA_PC,),
        used_by=("tmsbot run camera",),
    ),
    User(
        "head-tracker",
        "service",
        "the head pose per depth frame",
        consumes=(
            "camera/depth",
            "camera/intrinsics",
            "calibrator/result",
            "robot_driver/coil_pose",
            "robot_driver/joint_state",
            "operator/request",
        ),
        queries=("calibrator/result",),
        hosts=(CAMERA_PC,),
        used_by=("tmsbot run head-tracker",),
    ),
    User(
        "calibrator",
        "service",
        "intrinsics and hand-eye calibration; answers the calibration queryable",
        consumes=(
            "camera/depth",
            "camera/ir",
            "camera/intrinsics",
            "robot_driver/joint_state",
            "robot_driver/flange_pose",
            "ik_solver/joint_command",
            "operator/request",
        ),
        serves=("calibrator/result",),
        used_by=("tmsbot run calibrator", "tmsbot calibrate rig"),
    ),
    User(
        "ik-solver",
        "service",
        "joint commands for the compensator's and calibrator's goals",
        consumes=("motion_compensator/goal", "calibrator/goal", "robot_driver/joint_state"),
        used_by=("tmsbot run ik-solver",),
    ),
    User(
        "motion-compensator",
        "service",
        "coil goals that follow the head",
        consumes=(
            "head_tracker/pose",
            "calibrator/result",
            "robot_driver/coil_pose",
            "robot_driver/wrench",
            "operator/request",
            "operator/estop",
            "navigator/registration",
        ),
        queries=("calibrator/result",),
        used_by=("tmsbot run motion-compensator",),
    ),
    User(
        "navigator",
        "service",
        "the MRI plan, its registration to the head frame, the coil's error against the plan",
        consumes=(
            "camera/depth",
            "head_tracker/pose",
            "calibrator/result",
            "robot_driver/coil_pose",
            "operator/request",
        ),
        queries=("calibrator/result",),
        hosts=(CAMERA_PC,),
        used_by=("tmsbot run navigator",),
    ),
    User(
        "robot-driver",
        "service",
        "the only user whose set-points the arm follows",
        consumes=(
            "ik_solver/joint_command",
            "operator/estop",
            "operator/request",
            "sim/joint_state",
            "sim/safety",
            "sim/wrench",
        ),
        used_by=("tmsbot run robot-driver",),
    ),
    User(
        "stimulator",
        "service",
        "TMS pulses, gated on the coil being on target; the session's state",
        consumes=(
            "head_tracker/pose",
            "calibrator/result",
            "motion_compensator/target",
            "motion_compensator/safety",
            "robot_driver/coil_pose",
            "robot_driver/safety",
            "robot_driver/wrench",
            "operator/estop",
            "operator/stimulation",
        ),
        queries=("calibrator/result",),
        used_by=("tmsbot stimulator run",),
    ),
    User(
        "phantom",
        "service",
        "the phantom robot's joint log (a lab's acceptance test), read from its controller",
        used_by=("tmsbot run phantom",),
    ),
    User(
        "ur-emulator",
        "service",
        "an emulated UR controller (it speaks RTDE on TCP, not the bus): its heartbeat only",
        used_by=("tmsbot run ur-emulator",),
    ),
    User(
        "recorder",
        "read-only",
        "records every key; puts only its heartbeat",
        reads_all=True,
        used_by=("tmsbot run recorder",),
    ),
    User(
        "supervisor",
        "read-only",
        "process status from heartbeats",
        reads_all=False,
        hosts=(ROBOT_PC, CAMERA_PC),
        used_by=("tmsbot up", "tmsbot demo --secured"),
    ),
    User(
        "operator",
        "operator",
        "teach, approach, track, hold; engages and releases the e-stop; sees every key",
        reads_all=True,
        used_by=("tmsbot demo --secured (its stages)", "an operator console"),
    ),
    User(
        "observer",
        "read-only",
        "looks at the bus: puts nothing but its e-stop button",
        reads_all=True,
        hosts=(ROBOT_PC, CAMERA_PC),
        used_by=("tmsbot list / echo / hz", "Foxglove or zenoh tools"),
    ),
)

BY_NAME: dict[str, User] = {user.name: user for user in USERS}
OPERATOR = BY_NAME["operator"]


def user(name: str) -> User:
    """The user called ``name``; ValueError lists the known ones."""
    if name not in BY_NAME:
        raise ValueError(f"unknown bus user {name!r}; known: {', '.join(BY_NAME)}")
    return BY_NAME[name]


def engage_keys() -> dict[str, User]:
    """Registry-style names of the e-stop buttons relayed onto ``operator/estop``, by user."""
    return {u.engage_key: u for u in USERS if u is not OPERATOR}


def may_put(u: User) -> tuple[str, ...]:
    """Every registry-style name ``u`` may put: what it owns, and its e-stop button."""
    return tuple(dict.fromkeys((*u.owns, u.engage_key)))


def receives(u: User, name: str) -> bool:
    """Whether the router sends ``u`` the puts on registry name ``name``."""
    return u.reads_all or name in u.consumes or name.endswith("/health")


def check_policy() -> None:
    """Raise ValueError when the policy and the registry disagree (run by the generator).

    Every registry key has exactly one owning user; every consumed, queried or served name is
    registered; a user serves only keys it owns.
    """
    chunks = {u.chunk for u in USERS}
    orphans = sorted(n for n, spec in REGISTRY.items() if spec.producer not in chunks)
    if orphans:
        raise ValueError(f"registry keys no bus user owns (add a user): {orphans}")
    for u in USERS:
        unknown = [n for n in (*u.consumes, *u.queries, *u.serves) if n not in REGISTRY]
        if unknown:
            raise ValueError(f"user {u.name} names unregistered keys: {unknown}")
        foreign = [n for n in u.serves if n not in u.owns]
        if foreign:
            raise ValueError(f"user {u.name} serves keys it does not own: {foreign}")
        taken = [n for n in engage_keys() if n in REGISTRY]
        if taken:
            raise ValueError(f"e-stop button keys clash with registered keys: {taken}")
