"""The phantom rig: a rigid head on a second UR arm that plays the head-motion profiles by servoJ.

A lab's acceptance test moves a phantom head (a styrofoam head, here a library head mesh) with a
second robot. :class:`PhantomRig` is that robot: its own :class:`~tmsbot.sim.robot.SimRobot`
(UR3 or UR5 from the URDF, its own speed and acceleration limits) standing at
``T_base_phantombase`` in the world (the coil robot's base B), the head on its flange at
``T_flange_head``. A motion profile asks for a head pose ``T_base_head(t) = T_base_ref @
profile.pose(t)``; the rig turns it into the flange pose, solves the closed-form inverse
kinematics nearest the current joints (the product's robot model) and sends the joints to the
arm's servoJ every control period. The head's truth is the arm's forward kinematics (PyBullet
on the URDF, an independent model), as on a real rig, where only the phantom's joints are known.

:class:`PhantomMover` hands the rig to a :class:`~tmsbot.sim.world.SimWorld` as its motion
profile (``world.profile``), so the world's head is wherever the phantom arm has put it.

Frames: ``base`` the coil robot's base (the world), ``phantombase`` the phantom arm's DH base,
``flange`` its tool0, ``head`` the head mesh's frame (+x nose, +y left, +z up).
"""

from __future__ import annotations

import bisect
from collections import deque

import numpy as np

from tmsbot import robot as kin
from tmsbot.schemas.geometry import check_transform, invert, make_transform
from tmsbot.schemas.robot import JOINT_SPEED_LIMITS_RAD_S
from tmsbot.sim.motion import Profile, Still
from tmsbot.sim.robot import SimRobot
from tmsbot.sim.world import T_BASE_HEAD0


def _rz(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: The phantom arm's base in the world, by model: to the head's right (+x), behind it (-y) and
#: 0.1 m below the coil robot's base, turned by pi about z (UR5 0.4 m right, 0.5 m behind; the
#: shorter UR3 0.2 m, 0.4 m). Chosen (tests/sim/test_phantom.py checks it) so the head's rest
#: pose and every profile's poses are reached with the wrist far from its singularity
#: (|sin q5| >= 0.9), the arm stays >= 0.25 m from the coil robot's links at its home joints
#: and out of the camera's line of sight to the head.
PHANTOM_BASES = {
    "ur5": make_transform(_rz(np.pi), [0.90, -0.50, -0.10]),
    "ur3": make_transform(_rz(np.pi), [0.70, -0.40, -0.10]),
}
#: The head on the phantom's flange: a 55 mm stem under the head (its centre 0.16 m out along
#: the flange's z, the head's z), the head's nose along the flange's y; a few mm off centre, as
#: a hand-made mount is.
T_FLANGE_HEAD = make_transform(_rz(np.pi / 2), [0.004, -0.003, 0.160])
#: Joint acceleration limit of the phantom arm (rad/s^2): well within a UR's.
PHANTOM_MAX_ACC_RAD_S2 = 10.0


def flange_goal(
    T_base_head: np.ndarray, T_base_phantombase: np.ndarray, T_flange_head: np.ndarray
) -> np.ndarray:
    """The phantom's flange pose ``T_phantombase_flange`` (4, 4) that puts the head at
    ``T_base_head`` (4, 4, world)."""
    return invert(T_base_phantombase) @ T_base_head @ invert(T_flange_head)


def home_joints(
    model: str,
    T_base_head: np.ndarray,
    T_base_phantombase: np.ndarray | None = None,
    T_flange_head: np.ndarray = T_FLANGE_HEAD,
) -> np.ndarray:
    """Joints (6,) rad putting the head at ``T_base_head``: of the closed-form solutions the one
    farthest from the wrist singularity (largest ``|sin q5|``).

    Raises
    ------
    ValueError
        When the pose is out of the arm's reach.
    """
    if T_base_phantombase is None:
        T_base_phantombase = PHANTOM_BASES[model]
    solutions = kin.inverse(flange_goal(T_base_head, T_base_phantombase, T_flange_head), model)
    if len(solutions) == 0:
        raise ValueError(f"the head pose is out of the phantom {model}'s reach")
    return solutions[int(np.argmax(np.abs(np.sin(solutions[:, 4]))))]


class PhantomRig:
    """A head on a second UR arm, playing motion profiles through servoJ (module docstring).

    Parameters
    ----------
    model : {"ur3", "ur5"}
        The phantom arm.
    T_base_phantombase, T_flange_head : (4, 4), optional
        Where the arm stands in the world (default ``PHANTOM_BASES[model]``) and the head on
        its flange (``T_FLANGE_HEAD``).
    T_base_head0 : (4, 4), optional
        The head's rest pose in the world, where profiles start (``sim.world.T_BASE_HEAD0``).
    control_period_s : float
        The phantom controller's cycle (0.002: an e-Series, which serves RTDE at 500 Hz).
    lookahead_time_s, gain : float
        servoJ's lookahead time and gain.
    max_joint_acc_rad_s2 : float
        Joint acceleration limit; the speed limits are the model's published ones.

    Notes
    -----
    servoJ follows a moving set-point late by about ``lookahead_time_s + 1 / gain`` plus the
    controller's delay (``SimRobot.servoj``); the rig sends the joints for the profile's pose
    that much ahead (``lead_s``), so the head moves on the profile's time, as a lab's player
    that knows its robot's lag does. The truth does not depend on it: it is the arm's FK.
    """

    def __init__(
        self,
        model: str = "ur5",
        T_base_phantombase: np.ndarray | None = None,
        T_flange_head: np.ndarray | None = None,
        T_base_head0: np.ndarray | None = None,
        control_period_s: float = 0.002,
        lookahead_time_s: float = 0.05,
        gain: float = 300.0,
        max_joint_acc_rad_s2: float = PHANTOM_MAX_ACC_RAD_S2,
    ) -> None:
        if model not in ("ur3", "ur5"):
            raise ValueError(f"the phantom arm must be 'ur3' or 'ur5', got {model!r}")
        self.model = model
        self.T_base_phantombase = check_transform(
            PHANTOM_BASES[model] if T_base_phantombase is None else T_base_phantombase,
            "T_base_phantombase",
        )
        self.T_flange_head = check_transform(
            T_FLANGE_HEAD if T_flange_head is None else T_flange_head, "T_flange_head"
        )
        T_base_head0 = check_transform(
            T_BASE_HEAD0 if T_base_head0 is None else T_base_head0, "T_base_head0"
        )
        self.lookahead_time_s, self.gain = float(lookahead_time_s), float(gain)
        q0 = home_joints(model, T_base_head0, self.T_base_phantombase, self.T_flange_head)
        self.robot = SimRobot(
            model,
            control_period_s=control_period_s,
            delay_cycles=1,
            max_joint_speed_rad_s=JOINT_SPEED_LIMITS_RAD_S[model],
            max_joint_acc_rad_s2=(max_joint_acc_rad_s2,) * 6,
            q0=q0,
        )
        #: What steps the arm: the robot itself, or an emulated controller's arm
        #: (``sim.ur_controller.EmulatedArm``) when the rig is served over RTDE.
        self.arm = self.robot
        #: The emulated controller serving the arm (:func:`serve_phantom`), or None.
        self.controller = None
        self.dt = self.robot.dt
        #: servoJ's lag (s) the set-points lead by (class notes).
        self.lead_s = self.lookahead_time_s + 1.0 / self.gain + self.dt
        self._T_base_ref = T_base_head0.copy()
        self._profile: Profile = Still()
        self._t0_s = 0.0
        self._q_cmd = q0.copy()
        self.unreachable = 0
        #: URDF links with a mesh in a renderer (:func:`add_to_renderer`).
        self.mesh_links: list[str] = []
        #: (rig time s, T_base_head) at each control period, newest last (about 2 s).
        self._times: deque[float] = deque(maxlen=256)
        self._poses: deque[np.ndarray] = deque(maxlen=256)
        self._record()

    # ----- time ----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Rig time (s): control periods stepped so far."""
        return self.robot.steps * self.dt

    def play(self, profile: Profile) -> None:
        """Play ``profile`` from now, starting where the head was asked to be."""
        self._T_base_ref = self.desired_head(self.t_s)
        self._profile, self._t0_s = profile, self.t_s

    def desired_head(self, t_s: float) -> np.ndarray:
        """The head pose (4, 4, world) the profile asks for at rig time ``t_s``."""
        return self._T_base_ref @ self._profile.pose(max(0.0, t_s - self._t0_s))

    def advance(self, t_s: float) -> None:
        """Step the arm to rig time ``t_s`` (s), one servoJ set-point per control period."""
        while (self.robot.steps + 1) * self.dt <= t_s + 1e-12:
            goal = flange_goal(
                self.desired_head(self.t_s + self.lead_s),
                self.T_base_phantombase,
                self.T_flange_head,
            )
            q = kin.nearest(goal, self._q_cmd, self.model)
            if q is None:
                self.unreachable += 1  # hold the last set-point
            else:
                self._q_cmd = q
            self.robot.servoj(self._q_cmd, 0, self.lookahead_time_s, self.gain)
            self.arm.step()
            if self.controller is not None:
                # The controller's cycle took its snapshot before the arm stepped: take the
                # state it stands at now, so RTDE serves each period's state as soon as the
                # world reaches it, as a real controller does (not one period late).
                with self.controller.lock:
                    self.controller._take_snapshot()
            self._record()

    def _record(self) -> None:
        self._times.append(self.t_s)
        self._poses.append(self.T_base_head())

    # ----- truth ---------------------------------------------------------------------------
    def T_base_head(self) -> np.ndarray:
        """The head now (4, 4, world), from the arm's URDF forward kinematics."""
        return self.T_base_phantombase @ self.robot.T_base_tool0() @ self.T_flange_head

    def T_base_head_at(self, t_s: float) -> np.ndarray:
        """The head (4, 4, world) at rig time ``t_s``: the pose of the last control period at
        or before it (as the arm stood then); the oldest kept for earlier times."""
        i = bisect.bisect_right(self._times, t_s + 1e-12) - 1
        return self._poses[max(i, 0)].copy()

    def link_poses(self) -> dict[str, np.ndarray]:
        """World pose (4, 4) of every URDF link of the phantom arm."""
        return {n: self.T_base_phantombase @ T for n, T in self.robot.link_poses().items()}

    def close(self) -> None:
        self.robot.close()


class PhantomMover:
    """The rig as a world's motion profile: ``pose(t)`` steps the rig to ``t + t_offset_s``
    and returns the head relative to ``T_base_head0`` (the world's ``T_base_head0``).

    Parameters
    ----------
    rig : PhantomRig
    T_base_head0 : (4, 4)
        The world's head base pose.
    t_offset_s : float
        Rig time at the world's time 0 (a rebuilt world starts its clock again).
    """

    def __init__(self, rig: PhantomRig, T_base_head0: np.ndarray, t_offset_s: float) -> None:
        self.rig, self.t_offset_s = rig, float(t_offset_s)
        self._T_head0_base = invert(check_transform(T_base_head0, "T_base_head0"))

    def pose(self, t_s: float) -> np.ndarray:
        t_rig = t_s + self.t_offset_s
        if t_rig > self.rig.t_s:
            self.rig.advance(t_rig)
        return self._T_head0_base @ self.rig.T_base_head_at(t_rig)


#: The stem between the flange and the head's underside: a cylinder (radius, length m).
STEM_RADIUS_M, STEM_LENGTH_M = 0.02, 0.08


def _stem_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along +z from the flange (V, 3) m, (F, 3)."""
    n = 24
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    ring = np.stack([STEM_RADIUS_M * np.cos(a), STEM_RADIUS_M * np.sin(a)], axis=1)
    bottom = np.column_stack([ring, np.zeros(n)])
    top = np.column_stack([ring, np.full(n, STEM_LENGTH_M)])
    V = np.vstack([bottom, top, [[0.0, 0.0, 0.0], [0.0, 0.0, STEM_LENGTH_M]]])
    F = []
    for i in range(n):
        j = (i + 1) % n
        F += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return V, np.asarray(F, dtype=np.int32)


def add_to_renderer(renderer, rig: PhantomRig) -> list[str]:
    """Add the phantom arm's links and the stem to a depth renderer (occluders); their names."""
    from tmsbot.sim.world import _link_collision_meshes

    names = []
    rig.mesh_links = []
    for name, (V, F) in _link_collision_meshes(rig.model).items():
        renderer.add_mesh(f"phantom:{name}", V, F, albedo=0.4, occluder_only=True)
        names.append(f"phantom:{name}")
        rig.mesh_links.append(name)
    renderer.add_mesh("phantom:stem", *_stem_mesh(), albedo=0.5, occluder_only=True)
    names.append("phantom:stem")
    place_in_renderer(renderer, rig)
    return names


def place_in_renderer(renderer, rig: PhantomRig) -> None:
    """Pose the phantom's meshes (:func:`add_to_renderer`) where the arm stands now."""
    poses = rig.link_poses()
    for name in rig.mesh_links:
        renderer.set_pose(f"phantom:{name}", poses[name])
    renderer.set_pose("phantom:stem", poses["tool0"])


def serve_phantom(rig: PhantomRig, host: str):
    """An emulated UR controller over the rig's arm, its RTDE servers on ``host``; the
    controller's clock is the rig's time. Returns the servers (``close()`` them)."""
    from tmsbot.sim.ur_controller import EmulatedArm, URController
    from tmsbot.sim.ur_servers import URServers

    series = "e-series" if rig.dt <= 0.002 + 1e-12 else "cb3"
    controller = URController(rig.robot, series, model=rig.model.upper(), clock=lambda: rig.t_s)
    rig.arm = EmulatedArm(controller)
    rig.controller = controller
    return URServers(controller, host).start()


def attach_phantom(world, rig: PhantomRig | None, model: str, render: bool) -> PhantomRig:
    """Put a world's head on the phantom: a new rig at the world's head pose when ``rig`` is
    None, else the same rig (a rebuilt world, its clock from 0 again). Returns the rig."""
    if rig is None:
        rig = PhantomRig(model, T_base_head0=world.T_base_head0)
    world.profile = PhantomMover(rig, world.T_base_head0, rig.t_s - world.t_s)
    world.T_base_head = world.T_base_head_at(world.t_s)
    if render:
        add_to_renderer(world.renderer, rig)
    return rig
