"""Kinematic UR arm in PyBullet (DIRECT) with a servo delay, joint speed/acceleration limits and
UR-like protective stops.

World frame = robot base frame B = the DH base of the UR controller, which is the URDF's
``base`` link. The ROS-industrial URDFs put ``base_link`` (the body root) at ``Rz(pi)`` from
``base``; that fixed rotation is read from the URDF at load time and undone by placing the
body so that ``base`` coincides with the world. ``T_base_tool0()`` is then the flange pose the
UR controller reports. This module deliberately does not use the project's DH tables: the
URDF is an independent model of the same arm.
"""

from __future__ import annotations

import re
import tempfile
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tmsbot.robot.description import robots_dir, urdf_path
from tmsbot.schemas.geometry import (
    invert,
    make_transform,
    project_to_so3,
    quaternion_from_rotation,
    rotation_from_quaternion,
)

JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)


def resolved_urdf_text(model: str) -> str:
    """The UR URDF text with ``package://`` mesh paths replaced by absolute paths."""
    text = urdf_path(model).read_text()
    return re.sub(r"package://example-robot-data/robots/", str(robots_dir()) + "/", text)


def _pose_matrix(position, quaternion_xyzw) -> np.ndarray:
    # PyBullet's quaternions are float32-accurate: scipy normalises them, so R is orthonormal.
    return make_transform(rotation_from_quaternion(quaternion_xyzw), position)


def _quat_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    return tuple(quaternion_from_rotation(project_to_so3(R)).tolist())


@dataclass(frozen=True)
class ProtectiveStop:
    """Why a command was refused and the arm stopped.

    Attributes
    ----------
    reason : str
        Human-readable cause, e.g. ``"joint 3 target 3.50 rad outside [-3.14, 3.14]"``.
    stamp_ns : int
        Stamp of the offending command.
    """

    reason: str
    stamp_ns: int


#: A set-point's velocity is fed forward for at most this many control periods after it took
#: effect; a stream that stops leaves the arm braking to its last set-point.
FEED_FORWARD_CYCLES = 2


class SimRobot:
    """A UR arm moved kinematically toward joint targets, one control period per ``step()``.

    Parameters
    ----------
    model : str
        ``"ur3"``, ``"ur5"`` or ``"ur10"``.
    control_period_s : float
        Duration of one ``step()`` (UR e-series: 0.002, CB3: 0.008).
    delay_cycles : int
        Control periods between ``command()`` and the target taking effect.
    max_joint_speed_rad_s : (6,) float
        Joint speed limits.
    max_joint_acc_rad_s2 : (6,) float
        Joint acceleration limits.
    joint_limits : (6, 2) float, optional
        [lower, upper] per joint (rad); default: the URDF's limits.
    jump_horizon_s : float
        A target farther from the current position than ``max_joint_speed * jump_horizon_s``
        on any joint triggers a protective stop (the command would be a jump).
    q0 : (6,) float
        Initial joint angles (rad).

    Notes
    -----
    Motion per joint: the commanded velocity is the fastest that still stops at the target
    under the acceleration limit (``sqrt(2 a |e|)``), capped by the speed limit and by
    ``|e| / dt`` (no overshoot), plus the set-point's own velocity when the command gave one
    (a servoJ stream is followed without braking toward every set-point; dropped
    ``FEED_FORWARD_CYCLES`` after the newest set-point took effect), and reached from the
    current velocity within ``a * dt``. A protective stop halts the arm at once (zero
    velocity, holding position) and every later command is refused until
    ``reset_protective_stop()``.

    ``servoj()`` set-points are followed instead as URScript's ``servoj(q, t, lookahead_time,
    gain)`` does (positions only, no velocity input); see :meth:`servoj`.
    """

    def __init__(
        self,
        model: str = "ur5",
        control_period_s: float = 0.008,
        delay_cycles: int = 1,
        max_joint_speed_rad_s: tuple[float, ...] | np.ndarray = (3.14,) * 6,
        max_joint_acc_rad_s2: tuple[float, ...] | np.ndarray = (20.0,) * 6,
        joint_limits: np.ndarray | None = None,
        jump_horizon_s: float = 0.25,
        q0: np.ndarray | None = None,
    ) -> None:
        import pybullet as pb

        if not control_period_s > 0.0:
            raise ValueError(f"control_period_s must be > 0, got {control_period_s}")
        if int(delay_cycles) < 0:
            raise ValueError(f"delay_cycles must be >= 0, got {delay_cycles}")
        self.model = model
        self.dt = float(control_period_s)
        self.delay_cycles = int(delay_cycles)
        self.v_max = self._vec6(max_joint_speed_rad_s, "max_joint_speed_rad_s")
        self.a_max = self._vec6(max_joint_acc_rad_s2, "max_joint_acc_rad_s2")
        if np.any(self.v_max <= 0.0) or np.any(self.a_max <= 0.0):
            raise ValueError("speed and acceleration limits must be > 0")
        self.jump_horizon_s = float(jump_horizon_s)

        self._pb = pb
        self._cid = pb.connect(pb.DIRECT)
        text = resolved_urdf_text(model)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{model}.urdf"
            path.write_text(text)
            self._body = pb.loadURDF(
                str(path), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=self._cid,
            )  # fmt: skip
        n = pb.getNumJoints(self._body, physicsClientId=self._cid)
        self._link_index: dict[str, int] = {}
        joint_index: dict[str, int] = {}
        urdf_limits = {}
        for j in range(n):
            info = pb.getJointInfo(self._body, j, physicsClientId=self._cid)
            joint_index[info[1].decode()] = j
            self._link_index[info[12].decode()] = j
            urdf_limits[info[1].decode()] = (info[8], info[9])
        self._joints = [joint_index[name] for name in JOINT_NAMES]
        if joint_limits is None:
            joint_limits = np.array([urdf_limits[name] for name in JOINT_NAMES])
        self.joint_limits = np.asarray(joint_limits, dtype=np.float64)
        if self.joint_limits.shape != (6, 2) or np.any(
            self.joint_limits[:, 0] >= self.joint_limits[:, 1]
        ):
            raise ValueError(
                f"joint_limits must be (6, 2) with lower < upper, got {self.joint_limits!r}"
            )
        # Place the body so that the URDF's `base` link (the DH base) is the world frame.
        self._q = np.zeros(6)
        self._apply_q()
        T_world_base = self._link_pose("base")
        T_world_body = invert(T_world_base)
        pb.resetBasePositionAndOrientation(
            self._body, T_world_body[:3, 3].tolist(), _quat_xyzw(T_world_body[:3, :3]),
            physicsClientId=self._cid,
        )  # fmt: skip
        #: URDF ``base_link`` pose in the world (= DH base) frame, as found in the URDF.
        self.T_base_urdfbase = T_world_body

        self._qd = np.zeros(6)
        q0 = np.zeros(6) if q0 is None else self._check_q(q0, "q0")
        self.reset(q0)

    # ----- helpers -------------------------------------------------------------------------
    @staticmethod
    def _vec6(x, name: str) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.shape == ():
            a = np.full(6, float(a))
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be a finite (6,), got shape {a.shape}")
        return a

    @staticmethod
    def _check_q(q, name: str = "q") -> np.ndarray:
        a = np.asarray(q, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"{name} must be (6,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite")
        return a.copy()

    def _apply_q(self) -> None:
        for j, qj, vj in zip(self._joints, self._q, getattr(self, "_qd", np.zeros(6)), strict=True):
            self._pb.resetJointState(self._body, j, float(qj), float(vj), physicsClientId=self._cid)

    def _link_pose(self, name: str) -> np.ndarray:
        if name not in self._link_index:
            pos, orn = self._pb.getBasePositionAndOrientation(self._body, physicsClientId=self._cid)
            return _pose_matrix(pos, orn)
        s = self._pb.getLinkState(
            self._body, self._link_index[name], computeForwardKinematics=True,
            physicsClientId=self._cid,
        )  # fmt: skip
        return _pose_matrix(s[4], s[5])

    # ----- public API ----------------------------------------------------------------------
    @property
    def body_id(self) -> int:
        """PyBullet body id (in ``client_id``)."""
        return self._body

    @property
    def client_id(self) -> int:
        """PyBullet physics client id of this robot's private DIRECT world."""
        return self._cid

    @property
    def protective_stop(self) -> ProtectiveStop | None:
        """The active protective stop, or None."""
        return self._stop

    @property
    def steps(self) -> int:
        """Control periods stepped since the last ``reset``."""
        return self._step_count

    def reset(self, q: np.ndarray) -> None:
        """Teleport to ``q`` (6,) rad at rest, clearing targets, queue and protective stop."""
        q = self._check_q(q)
        self._check_limits(q)
        self._q = q
        self._qd = np.zeros(6)
        self._target = q.copy()
        self._target_qd = np.zeros(6)
        self._target_step = 0
        #: (effective step, q, stamp_ns, qd feed-forward, servoj (lookahead_s, gain) or None)
        self._queue: deque[tuple[int, np.ndarray, int, np.ndarray, tuple | None]] = deque()
        self._servoj_params: tuple[float, float] | None = None
        self._q_ref = q.copy()
        self._stop: ProtectiveStop | None = None
        self._step_count = 0
        self.last_applied_stamp_ns: int | None = None
        self._apply_q()

    def _check_limits(self, q: np.ndarray) -> None:
        lo, hi = self.joint_limits[:, 0], self.joint_limits[:, 1]
        bad = np.nonzero((q < lo) | (q > hi))[0]
        if bad.size:
            raise ValueError(f"q[{bad[0]}] = {q[bad[0]]:.4f} outside [{lo[bad[0]]}, {hi[bad[0]]}]")

    def command(
        self, q_target: np.ndarray, stamp_ns: int, qd_target: np.ndarray | None = None
    ) -> ProtectiveStop | None:
        """Ask the arm to move to ``q_target`` (6,) rad; effective after ``delay_cycles``.

        ``qd_target`` (6,) rad/s, optional: the set-point's own velocity (servoJ streams carry
        it implicitly), fed forward so a moving set-point is followed without the lag of
        braking toward each one; zeros (the default) brake to every set-point.

        Returns
        -------
        ProtectiveStop or None
            None when accepted. A refused command returns the (new or already active)
            protective stop; the arm then holds its position.
        """
        if self._stop is not None:
            return self._stop
        q = np.asarray(q_target, dtype=np.float64)
        if (stop := self._refuse(q, stamp_ns)) is not None:
            return stop
        qd = np.zeros(6) if qd_target is None else np.asarray(qd_target, dtype=np.float64)
        if qd.shape != (6,) or not np.all(np.isfinite(qd)):
            qd = np.zeros(6)  # a bad feed-forward is dropped, the position still counts
        qd = np.clip(qd, -self.v_max, self.v_max)
        self._queue.append(
            (self._step_count + self.delay_cycles, q.copy(), int(stamp_ns), qd.copy(), None)
        )
        return None

    def servoj(
        self,
        q_target: np.ndarray,
        stamp_ns: int,
        lookahead_time_s: float = 0.1,
        gain: float = 300.0,
    ) -> ProtectiveStop | None:
        """Servo to ``q_target`` (6,) rad as URScript's ``servoj`` does; effective after
        ``delay_cycles``. No velocity goes in: the controller sees positions only.

        UR does not publish servoj's control law. This model follows the manual's words (the
        lookahead time "smoothens the trajectory", the gain is the "proportional gain for
        following target position") and the measured behaviour (UR's client library, issue 86:
        on a UR10e ``servoj(..., lookahead_time=0.03, gain=1200)`` lags its set-points by about
        30 ms beyond the link's 4-6 ms, i.e. by about the lookahead time). Per control period:

        - the reference ``q_ref`` approaches the set-point as a first-order filter with time
          constant ``lookahead_time_s`` (exactly discretised: ``1 - exp(-dt / T)`` a period);
        - the joints follow ``q_ref`` proportionally, their error decaying as
          ``exp(-gain * dt)`` (the joint servos run far faster than the control period);
        - within the joint speed and acceleration limits.

        A ramp set-point is thus followed late by each stage's discrete lag ``dt a / (1 - a)``
        (``a`` its per-period decay): about ``lookahead_time_s + 1 / gain`` when the period is
        short against both, plus ``delay_cycles``.

        Parameters
        ----------
        q_target : (6,) float
            Joint set-point (rad).
        stamp_ns : int
            Stamp of the set-point (kept as ``last_applied_stamp_ns``).
        lookahead_time_s : float
            UR's range 0.03-0.2 s.
        gain : float
            UR's range 100-2000 (1/s here).

        Returns
        -------
        ProtectiveStop or None
            As :meth:`command`.
        """
        if not 0.03 <= lookahead_time_s <= 0.2:
            raise ValueError(f"lookahead_time_s must be in [0.03, 0.2], got {lookahead_time_s}")
        if not 100.0 <= gain <= 2000.0:
            raise ValueError(f"gain must be in [100, 2000], got {gain}")
        if self._stop is not None:
            return self._stop
        q = np.asarray(q_target, dtype=np.float64)
        if (stop := self._refuse(q, stamp_ns)) is not None:
            return stop
        self._queue.append(
            (
                self._step_count + self.delay_cycles,
                q.copy(),
                int(stamp_ns),
                np.zeros(6),
                (float(lookahead_time_s), float(gain)),
            )
        )
        return None

    def _refuse(self, q: np.ndarray, stamp_ns: int) -> ProtectiveStop | None:
        """The protective stop a set-point ``q`` triggers (then in effect), or None."""
        reason = None
        if q.shape != (6,):
            reason = f"target must be (6,), got {q.shape}"
        elif not np.all(np.isfinite(q)):
            reason = "target is not finite"
        else:
            lo, hi = self.joint_limits[:, 0], self.joint_limits[:, 1]
            bad = np.nonzero((q < lo) | (q > hi))[0]
            jump = np.abs(q - self._q) - self.v_max * self.jump_horizon_s
            if bad.size:
                i = bad[0]
                reason = f"joint {i} target {q[i]:.4f} rad outside [{lo[i]:.4f}, {hi[i]:.4f}]"
            elif np.any(jump > 0.0):
                i = int(np.argmax(jump))
                reason = (
                    f"joint {i} jump {abs(q[i] - self._q[i]):.4f} rad exceeds "
                    f"{self.v_max[i] * self.jump_horizon_s:.4f} rad "
                    f"({self.v_max[i]} rad/s x {self.jump_horizon_s} s)"
                )
        if reason is not None:
            self._stop = ProtectiveStop(reason, int(stamp_ns))
            self._qd = np.zeros(6)
            self._target = self._q.copy()
            self._target_qd = np.zeros(6)
            self._queue.clear()
            self._servoj_params = None
            self._apply_q()
            return self._stop
        return None

    def reset_protective_stop(self) -> None:
        """Clear the protective stop; the arm holds where it stopped until commanded."""
        self._stop = None
        self._target = self._q.copy()
        self._target_qd = np.zeros(6)
        self._servoj_params = None

    def step(self) -> None:
        """Advance one control period."""
        while self._queue and self._queue[0][0] <= self._step_count:
            _, self._target, self.last_applied_stamp_ns, self._target_qd, servoj = (
                self._queue.popleft()
            )
            if servoj is not None and self._servoj_params is None:
                self._q_ref = self._q.copy()  # entering servo mode: the filter starts here
            self._servoj_params = servoj
            self._target_step = self._step_count
        if self._step_count - self._target_step > FEED_FORWARD_CYCLES:
            # The stream stopped: the last set-point is a place to stop at, not a motion.
            self._target_qd = np.zeros(6)
        self._step_count += 1
        if self._stop is not None:
            return
        if self._servoj_params is not None:
            self._step_servoj(*self._servoj_params)
            return
        dt = self.dt
        e = self._target - self._q
        # Discrete braking curve: the largest speed from which decelerating by a*dt per period
        # stops within |e| (n periods with e = a dt^2 n (n + 1) / 2), so arrival is at <= a*dt.
        adt = self.a_max * dt
        n_brake = 0.5 * (np.sqrt(1.0 + 8.0 * np.abs(e) / (adt * dt)) - 1.0)
        v_ff = self._target_qd
        v_des = v_ff + np.sign(e) * np.minimum(
            np.minimum(self.v_max, adt * n_brake), np.abs(e) / dt
        )
        v_des = np.clip(v_des, -self.v_max, self.v_max)
        qd_prev = self._qd
        dv = np.clip(v_des - qd_prev, -adt, adt)
        self._qd = qd_prev + dv
        self._q = self._q + self._qd * dt
        # Arrived: within half a braking step of the target and slow enough to stop in one
        # period without exceeding the acceleration limit.
        done = (
            (np.abs(self._target - self._q) <= 0.5 * adt * dt)
            & (np.abs(qd_prev) <= adt)
            & (v_ff == 0.0)
        )
        self._q = np.where(done, self._target, self._q)
        self._qd = np.where(done, 0.0, self._qd)
        self._end_stops()
        self._apply_q()

    def _end_stops(self) -> None:
        """A joint driven past its limit stops at it (velocity 0), as at a mechanical end.

        Targets are inside the limits (:meth:`_refuse`), but a set-point's feed-forward
        velocity, or servoj's lag, can carry a joint a little past a target at the limit:
        wrist 3 reached -6.2856 rad against the UR5's -2 pi, and the joint state failed its
        own schema and ended the simulator.
        """
        lo, hi = self.joint_limits[:, 0], self.joint_limits[:, 1]
        out = (self._q < lo) | (self._q > hi)
        if out.any():
            self._q = np.clip(self._q, lo, hi)
            self._qd = np.where(out, 0.0, self._qd)

    def _step_servoj(self, lookahead_time_s: float, gain: float) -> None:
        """One control period of :meth:`servoj`'s law."""
        dt = self.dt
        self._q_ref = self._q_ref + (1.0 - np.exp(-dt / lookahead_time_s)) * (
            self._target - self._q_ref
        )
        q_next = self._q_ref - (self._q_ref - self._q) * np.exp(-gain * dt)
        v_des = np.clip((q_next - self._q) / dt, -self.v_max, self.v_max)
        adt = self.a_max * dt
        # No faster than can still stop at the set-point under the acceleration limit (as
        # direct mode's braking curve): a 0.1 rad step overshoots 0.14 mrad, not 28 mrad.
        e = self._target - self._q
        v_stop = adt * 0.5 * (np.sqrt(1.0 + 8.0 * np.abs(e) / (adt * dt)) - 1.0)
        v_des = np.where(v_des * e > 0, np.sign(v_des) * np.minimum(np.abs(v_des), v_stop), v_des)
        self._qd = self._qd + np.clip(v_des - self._qd, -adt, adt)
        self._q = self._q + self._qd * dt
        self._end_stops()
        self._apply_q()

    def q(self) -> np.ndarray:
        """Joint angles (6,) rad."""
        return self._q.copy()

    def qd(self) -> np.ndarray:
        """Joint velocities (6,) rad/s."""
        return self._qd.copy()

    def target(self) -> np.ndarray:
        """Joint target currently in effect (6,) rad."""
        return self._target.copy()

    def link_names(self) -> list[str]:
        """Names of all URDF links except the root (``world``)."""
        return list(self._link_index)

    def link_poses(self) -> dict[str, np.ndarray]:
        """World (= base B) pose (4, 4) of every URDF link frame."""
        return {name: self._link_pose(name) for name in self._link_index}

    def T_base_tool0(self) -> np.ndarray:
        """Flange (URDF ``tool0``) pose in the base frame B, from PyBullet (4, 4)."""
        return self._link_pose("tool0")

    def close(self) -> None:
        """Disconnect the private PyBullet client."""
        if self._cid is not None and self._pb.isConnected(self._cid):
            self._pb.disconnect(self._cid)
        self._cid = None

    def __enter__(self) -> SimRobot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
