"""robot-driver wiring: joint commands in, controller-rate set-points and the arm's state out.

Each control period: read the arm (backend), republish its state and the flange and coil poses,
then send one set-point on ``robot_driver/servo`` (and to the backend). The newest accepted
command is smoothed into a path (:class:`interpolate.CommandSmoother`, its coil speed capped at
``max_coil_speed_m_s``); the set-point is the path's point, or, where the joint speed and
acceleration limits cannot reach it, as far as all joints together can go
(:meth:`interpolate.Follower.step_together`). The set-point carries its velocity, as a servoJ
stream implies it, so the arm follows without braking toward every set-point.

Safety, announced once per transition on ``robot_driver/safety``:

* hold (keep sending set-points, braked to rest at the acceleration limit, never toward the
  refused command): a command whose status is not ``ok``, older than ``max_command_age_ms``,
  or further than ``max_command_step_rad`` from the current set-point;
* stop (send the measured position once, then nothing; ``servoStop`` on a UR): the e-stop,
  a protective stop of the arm, no joint state younger than ``max_state_age_ms``. After a stop
  the follower restarts from the measured position and waits for a fresh ``ok`` command. A
  protective stop is reset by the operator's next ``track``, ``approach`` or ``home`` request;
* end: a lost RTDE link (ur-rtde backend) is announced as a stop and ends the process with
  ``EXIT_LINK_LOST`` (75), for the supervisor to start it afresh.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time

import numpy as np

from tmsbot import robot
from tmsbot.schemas import (
    EStop,
    JointCommand,
    JointState,
    OperatorRequest,
    Pose,
    SafetyEvent,
    ServoCommand,
    Transform,
    Wrench,
    now_ns,
)
from tmsbot.schemas.geometry import pose_from_vector
from tmsbot.services.robot_driver.backend_rtde import EXIT_LINK_LOST, LinkLostError
from tmsbot.services.robot_driver.config import RobotDriverSettings
from tmsbot.services.robot_driver.interpolate import CommandSmoother, Follower
from tmsbot.services.safety_types import SafetyLatch, Verdict
from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.robot_driver")

#: Shortest step (s) between two set-points (a command arriving just after a period).
MIN_STEP_S = 1e-4

_STATUS_KIND = {"unreachable": "unreachable", "singular": "unreachable", "limits": "unreachable"}


class RobotDriverService(Service):
    name = "robot-driver"
    Settings = RobotDriverSettings

    def __init__(self, settings: RobotDriverSettings, bus) -> None:
        super().__init__(settings, bus)
        s = settings
        self.dt_s = s.control_period_ms * 1e-3
        self.follower = Follower(s.max_joint_speed_rad_s, s.max_joint_acc_rad_s2, self.dt_s)
        self.smoother = CommandSmoother(s.command_smoothing_ms * 1e-3, self.dt_s)
        #: (6, 2) rad: no set-point goes past a joint's limit (see _within_limits).
        self.joint_limits = robot.get_model(s.model).joint_limits_rad.copy()
        self.T_flange_coil = pose_from_vector(s.T_flange_coil, "T_flange_coil")
        self.latch = SafetyLatch()
        self.estop = False
        self.protective = False
        self.stopped = True  # nothing sent yet: the follower starts from the measured state
        self.target: np.ndarray | None = None
        self.target_qd = np.zeros(6)
        self.target_recv_ns = 0
        self.last_cmd_source = ""  # goal_source of the command being followed
        self.last_cmd: tuple[int, np.ndarray] | None = None  # (stamp_ns, q) of last accepted
        self.source_stamp_ns = 0
        self.reset_requested = False
        self.sent = 0
        self._last_state_stamp = -1
        self._last_state_pub_ns = 0
        self._last_wrench_stamp = -1

    async def run(self) -> None:
        b, s = self.bus, self.settings
        if s.backend == "sim":
            from tmsbot.services.robot_driver.backend_sim import SimBackend

            self.backend = SimBackend(b)
        else:
            from tmsbot.services.robot_driver.backend_rtde import RtdeBackend

            self.backend = RtdeBackend.connect(
                s.rtde_host,
                s.rtde_frequency_hz,
                lookahead_time_s=s.rtde_lookahead_time_s,
                gain=s.rtde_gain,
                velocity=s.rtde_velocity,
                acceleration=s.rtde_acceleration,
                stop_acc_rad_s2=s.rtde_stop_acc_rad_s2,
                T_flange_tool=self.T_flange_coil,
                T_flange_tcp=pose_from_vector(s.rtde_T_flange_tcp, "rtde_T_flange_tcp"),
            )
            self.backend.watch_link(lambda detail: self._end_on_lost_link(LinkLostError(detail)))
        self.servo_pub = b.publisher("robot_driver/servo", ServoCommand)
        self.state_pub = b.publisher("robot_driver/joint_state", JointState)
        self.flange_pub = b.publisher("robot_driver/flange_pose", Transform)
        self.coil_pub = b.publisher("robot_driver/coil_pose", Transform)
        self.safety_pub = b.publisher("robot_driver/safety", SafetyEvent)
        self.wrench_pub = b.publisher("robot_driver/wrench", Wrench)
        self.commands = b.subscribe("ik_solver/joint_command", JointCommand)
        self.estops = b.subscribe("operator/estop", EStop)
        self.requests = b.subscribe("operator/request", OperatorRequest)
        try:
            next_s = time.monotonic()
            last_s: float | None = None
            while True:
                t_s = time.monotonic()
                # The step is the time since the last set-point, at most one period: a command
                # that arrived between periods is stepped on at once (a shorter step), a late
                # period does not move the set-point further than one period would.
                dt_s = (
                    self.dt_s if last_s is None else min(max(t_s - last_s, MIN_STEP_S), self.dt_s)
                )
                try:
                    self.cycle(now_ns(), dt_s)
                except LinkLostError as error:
                    self._end_on_lost_link(error)
                last_s = t_s
                next_s += self.dt_s
                delay = next_s - time.monotonic()
                if delay < -self.dt_s:  # fell behind (a slow period): do not burst to catch up
                    next_s, delay = time.monotonic(), 0.0
                if not s.step_on_command:
                    await asyncio.sleep(max(delay, 0.0))
                elif await self.commands.wait(max(delay, 0.0)):
                    next_s = time.monotonic()  # re-phase the periods to the command
        finally:
            self.backend.close()

    # ----------------------------------------------------------------- one period
    def cycle(self, t_now_ns: int, dt_s: float | None = None) -> None:
        """One set-point: ``dt_s`` (s) since the last one, default one control period."""
        s = self.settings
        dt_s = self.dt_s if dt_s is None else dt_s
        while (message := self.estops.poll()) is not None:
            self.on_estop(message, t_now_ns)
        while (request := self.requests.poll()) is not None:
            if request.action in ("track", "approach", "home") and self.protective:
                self.reset_requested = True
        for reason in self.backend.safety_reasons():
            self.protective = True
            self._stop(Verdict("protective_stop", reason), t_now_ns)
        state = self.backend.read()
        if state is not None:
            self._publish_state(state, t_now_ns)
        self._publish_wrench()
        if self.estop:
            return
        if state is None or t_now_ns - state.stamp_ns > s.max_state_age_ms * 1e6:
            age = "none" if state is None else f"{(t_now_ns - state.stamp_ns) / 1e6:.0f} ms old"
            if self.sent or not self.stopped:  # say so only once something was moving
                self._stop(Verdict("stale", f"joint state {age}"), t_now_ns, send=False)
            self.stopped = True
            return
        if state.protective_stop or self.protective:
            if self.reset_requested:
                self.reset_requested = False
                self.protective = False
                self.backend.reset_protective_stop()
                self._put_servo(state.q, np.zeros(6), t_now_ns, reset=True)
                self._restart(state.q)
                return
            self.protective = True
            self._stop(Verdict("protective_stop", "arm reports a protective stop"), t_now_ns)
            return
        if self.stopped:
            self._restart(state.q)
        verdict = self._take_command(t_now_ns)
        if verdict is not None:
            self._announce(verdict, t_now_ns)
        if self.target is None:
            self.smoother.reset()
            q, qd = self.follower.hold(dt_s)
        else:
            ahead_s = min((t_now_ns - self.target_recv_ns) * 1e-9, s.extrapolate_max_ms * 1e-3)
            target = self.target + self.target_qd * max(ahead_s, 0.0)
            q_before = self.follower.q.copy()
            if self.smoother.q is None:  # after a hold or a stop: blend in from here
                self.smoother.reset(q_before)
            if self.smoother.alpha < 1.0:
                # The set-point is the smoothed path's point, its coil speed capped; where the
                # joint limits cannot reach it, every joint slows by the same fraction and the
                # path is held back to the set-point (it is followed later, never left). Per-joint
                # limiting instead let joints fall out of step: the coil left its line by up to
                # 8 mm under load, and on fast turns fell ever further behind.
                path_before = self.smoother.q.copy()
                q_path, _ = self.smoother.step(target, dt_s)
                k = self._coil_step_scale(path_before, q_path, dt_s)
                q_path = path_before + k * (q_path - path_before)
                q, qd, _ = self.follower.step_together(q_path, dt_s)
                self.smoother.q = q.copy()
            else:  # no smoothing: each command is a step, limited where the follower takes it
                q, qd = self.follower.step(target, self.target_qd, dt_s)
                k = self._coil_step_scale(q_before, q, dt_s)
                q, qd = q_before + k * (q - q_before), k * qd
                self.follower.q, self.follower.qd = q.copy(), qd.copy()
        q, qd = self._within_limits(q, qd)
        self._put_servo(q, qd, t_now_ns)
        self.backend.servo(q, qd)

    def _within_limits(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The set-point (6,) rad and its velocity (6,) rad/s held at the joint limits.

        A command at a limit (the IK keeps every goal inside them) was extrapolated by its own
        velocity for up to ``extrapolate_max_ms``, and the smoothing and acceleration limits can
        carry a set-point a little past its target: wrist 3 reached -6.285 rad against the
        UR5's -2 pi during a calibration, the set-point failed its own schema and the driver
        died. A joint at its limit stops there (velocity 0); the follower and the smoother are
        held with it, so the next period starts from the held point.
        """
        lo, hi = self.joint_limits[:, 0], self.joint_limits[:, 1]
        out = (q < lo) | (q > hi)
        if not out.any():
            return q, qd
        q, qd = np.clip(q, lo, hi), np.where(out, 0.0, qd)
        self.follower.q, self.follower.qd = q.copy(), qd.copy()
        if self.smoother.q is not None:
            self.smoother.q = q.copy()
        return q, qd

    def _coil_step_scale(self, q_before: np.ndarray, q: np.ndarray, dt_s: float) -> float:
        """The factor in (0, 1] for the step ``q_before -> q`` (6,) rad that keeps the coil
        within ``max_coil_speed_m_s`` (the calibrator's own limit while it drives) in a step
        of ``dt_s`` s.

        Joint limits alone let the coil, half a metre out, sweep at metres per second when the
        arm catches up with a command that jumped (an ik-solver back after a restart, say).
        """
        s = self.settings
        step_m = np.linalg.norm(
            (robot.forward(q, s.model) @ self.T_flange_coil)[:3, 3]
            - (robot.forward(q_before, s.model) @ self.T_flange_coil)[:3, 3]
        )
        speed = (
            s.max_coil_speed_calibration_m_s
            if self.last_cmd_source == "calibrator"
            else s.max_coil_speed_m_s
        )
        limit_m = speed * dt_s
        return 1.0 if step_m <= limit_m else limit_m / step_m

    def _take_command(self, t_now_ns: int) -> Verdict | None:
        """Accept the newest joint command, or say why not (the follower then brakes)."""
        s = self.settings
        command = self.commands.poll()
        if command is None:
            return None
        verdict = None
        age_ms = (t_now_ns - command.header.stamp_ns) / 1e6
        if command.header.frame_id != "joints":
            verdict = Verdict("invalid", f"command in frame {command.header.frame_id!r}")
        elif command.status != "ok":
            kind = _STATUS_KIND.get(
                command.status, "stale" if "stale" in command.detail else "step"
            )
            verdict = Verdict(kind, f"ik-solver {command.status}: {command.detail}")
        elif age_ms > s.max_command_age_ms:
            verdict = Verdict("stale", f"command {age_ms:.0f} ms old > {s.max_command_age_ms} ms")
        else:
            q = np.asarray(command.position_rad)
            step = np.abs(q - self.follower.q)
            limit = (
                s.max_calibration_step_rad
                if command.goal_source == "calibrator"
                else s.max_command_step_rad
            )
            if step.max() > limit:
                j = int(np.argmax(step))
                verdict = Verdict("step", f"joint {j} step {step[j]:.3f} rad > {limit} rad")
        if verdict is not None:
            self.target, self.target_qd, self.last_cmd = None, np.zeros(6), None
            return verdict
        qd = np.zeros(6)
        if s.extrapolate and self.last_cmd is not None:
            dt_s = (command.header.stamp_ns - self.last_cmd[0]) * 1e-9
            if 0 < dt_s <= 0.2:
                v = np.asarray(self.follower.v_max)
                qd = np.clip((q - self.last_cmd[1]) / dt_s, -v, v)
        self.target, self.target_qd, self.target_recv_ns = q, qd, t_now_ns
        self.last_cmd_source = command.goal_source
        self.last_cmd = (command.header.stamp_ns, q)
        self.source_stamp_ns = command.header.source_stamp_ns
        self._announce(None, t_now_ns)
        return None

    def on_estop(self, message: EStop, t_now_ns: int) -> None:
        if message.engaged and not self.estop:
            self._stop(Verdict("estop", message.reason or "operator e-stop"), t_now_ns)
            self.estop = True
        elif not message.engaged and self.estop:
            self.estop = False
            self.latch.update(None)
            self._event("resume", "resume", "e-stop released; waiting for a command", t_now_ns)

    def _end_on_lost_link(self, error: LinkLostError) -> None:
        """Announce the lost link as a stop and end the process at once (``EXIT_LINK_LOST``),
        for the supervisor to start it with fresh interfaces (``backend_rtde``'s docstring says
        why not in this process). Nothing is sent to the arm: its link is gone. Called from the
        backend's link watcher (its own thread) or from a period that read a lost link."""
        detail = f"{error}; robot-driver exits ({EXIT_LINK_LOST}) to be started afresh"
        log.error(detail)
        self.stopped = True
        self._event("stale", "stop", detail, now_ns())  # always said, whatever was latched
        time.sleep(0.0005)  # the put leaves the session; the library's threads run on meanwhile
        os._exit(EXIT_LINK_LOST)  # no clean-up: they must not get further

    # ----------------------------------------------------------------- helpers
    def _restart(self, q: np.ndarray) -> None:
        self.follower.reset(q)
        self.target, self.target_qd, self.last_cmd = None, np.zeros(6), None
        self.stopped = False

    def _stop(self, verdict: Verdict, t_now_ns: int, send: bool = True) -> None:
        """Stop now: the measured position once (if known and still sending), then nothing."""
        if not self.stopped and send:
            state = self.backend.read()
            if state is not None:
                self._put_servo(state.q, np.zeros(6), t_now_ns)
            self.backend.stop()
        self.stopped = True
        self.target = None
        self._announce(verdict, t_now_ns, action="stop")

    def _put_servo(self, q, qd, t_now_ns: int, reset: bool = False) -> None:
        self.servo_pub.put(
            ServoCommand(
                header=self.servo_pub.header(
                    stamp_ns=t_now_ns, frame_id="joints", source_stamp_ns=self.source_stamp_ns
                ),
                model=self.settings.model,
                position_rad=tuple(float(x) for x in q),
                velocity_rad_s=tuple(float(x) for x in qd),
                reset_protective_stop=reset,
            )
        )
        self.sent += 1

    def _publish_state(self, state, t_now_ns: int) -> None:
        if state.stamp_ns == self._last_state_stamp:
            return
        if t_now_ns - self._last_state_pub_ns < 1e9 / self.settings.state_rate_hz:
            return
        self._last_state_stamp, self._last_state_pub_ns = state.stamp_ns, t_now_ns
        s = self.settings
        self.state_pub.put(
            JointState(
                header=self.state_pub.header(stamp_ns=state.stamp_ns, frame_id="joints"),
                model=s.model,
                position_rad=tuple(float(x) for x in state.q),
                velocity_rad_s=tuple(float(x) for x in state.qd),
                protective_stop=state.protective_stop,
                settled=state.settled,
            )
        )
        T_base_flange = robot.forward(state.q, s.model)
        for pub, child, T in (
            (self.flange_pub, "flange", T_base_flange),
            (self.coil_pub, "coil", T_base_flange @ self.T_flange_coil),
        ):
            pub.put(
                Transform(
                    header=pub.header(stamp_ns=state.stamp_ns, frame_id="base"),
                    parent_frame="base",
                    child_frame=child,
                    pose=Pose.from_matrix(T),
                )
            )

    def _publish_wrench(self) -> None:
        """The flange force/torque sensor's newest reading, once, on ``robot_driver/wrench``
        (a backend without a sensor has no ``read_wrench``)."""
        read = getattr(self.backend, "read_wrench", None)
        wrench = read() if read is not None else None
        if wrench is None or wrench.header.stamp_ns == self._last_wrench_stamp:
            return
        self._last_wrench_stamp = wrench.header.stamp_ns
        self.wrench_pub.put(
            wrench.model_copy(
                update={"header": self.wrench_pub.header(wrench.header.stamp_ns, "flange")}
            )
        )

    def _announce(self, verdict: Verdict | None, t_now_ns: int, action: str = "hold") -> None:
        transition = self.latch.update(verdict, action)
        if transition is not None:
            self._event(transition.kind, transition.action, transition.detail, t_now_ns)

    def _event(self, kind: str, action: str, detail: str, t_now_ns: int) -> None:
        log.info("event=safety kind=%s action=%s detail=%r", kind, action, detail)
        self.safety_pub.put(
            SafetyEvent(
                header=self.safety_pub.header(stamp_ns=t_now_ns, frame_id="joints"),
                source="robot_driver",
                kind=kind,
                action=action,
                detail=detail[:512],
            )
        )

    def detail(self) -> dict[str, str]:
        counts = ",".join(f"{k}:{v}" for k, v in sorted(self.latch.counts.items()))
        return {
            "backend": self.settings.backend,
            "estop": str(self.estop),
            "stopped": str(self.stopped),
            "protective_stop": str(self.protective),
            "servo_sent": str(self.sent),
            "safety_events": str(self.latch.events),
            "refused": counts or "-",
            "holding": self.latch.active or "-",
        }
