"""The emulated Universal Robots controller's state: its RTDE registers, ``ur_rtde``'s control
script run natively, the motions it generates and its protective stop.

What a ``ur_rtde`` client (``rtde_control.RTDEControlInterface``,
``rtde_receive.RTDEReceiveInterface``) talks to on a real controller, emulated well enough for the
real, unmodified library to connect, stream and stop: the servers it connects to are
``sim.ur_servers`` (RTDE, script and dashboard), the wire format ``sim.ur_rtde_protocol``, the
``tmsbot run ur-emulator`` service ``sim.ur_emulator``, the trajectories it generates
``sim.ur_motions``.

- **Script** (port 30003): the URScript program ``ur_rtde`` uploads. There is no URScript
  interpreter here: the program is recognised as ``ur_rtde``'s control script (``def
  rtde_control():`` with its command loop) and its register protocol is executed natively, as
  the script would run it: ``input_int_register_0`` is the command, ``input_double_register_0..``
  its arguments, ``output_int_register_0`` is 1 (ready) or 2 (done), commands are processed one
  per controller cycle and the blocking ones (``movej``, ``stopj``, ``servo_stop``'s ``stopl``)
  signal done when their motion has ended. Any other program is logged and not run.

Motion: ``servoJ`` goes to :meth:`tmsbot.sim.robot.SimRobot.servoj` (UR's lookahead time and
gain; no velocity); ``speedJ``, ``moveJ`` (trapezoidal, synchronised joints, its speed and
acceleration), ``stopJ``, ``servoStop``/``speedStop`` and stopping the program become per-cycle
set-points the emulator generates, as a controller's trajectory generator does. A set-point the
arm refuses (a jump, a joint limit), ``triggerProtectiveStop`` or
:meth:`URController.protective_stop` make a protective stop: the arm halts, the program stops,
``safety_mode`` is 3 and bit 2 of ``safety_status_bits`` is set until the dashboard's ``unlock
protective stop`` (refused for the first ``unlock_delay_s``, 5 s as on a real controller); the
client then re-uploads the script.

Only a real controller has (missing here): a URScript interpreter (custom scripts,
``sendCustomScript*``, ``movePath``, the ``$x.y`` version-gated functions beyond the command
numbers above), ``movel``/``servoL``/``speedL``/``servoC`` and anything Cartesian (tool-space
stops are emulated as joint-space ones: ``stopl(a)`` decelerates the joints at ``a`` rad/s^2, not
the tool at ``a`` m/s^2), force mode, the inverse kinematics and Jacobian calls, I/O, the joints'
dynamics, currents, temperatures and voltages (sent as zeros), safety limits other than the
arm's joint limits and jump check, the RTDE ``Text message`` warnings, the primary/secondary
interfaces (30001/30002) and the real controller's exact ``servoj`` law (see ``SimRobot.servoj``).
"""

from __future__ import annotations

import logging
import re
import threading
import time
from typing import Literal

import numpy as np

from tmsbot.sim.ur_motions import MoveJ, Ramp
from tmsbot.sim.ur_rtde_protocol import (
    JOINT_MODE_RUNNING,
    N_REGISTERS,
    OUTPUT_TYPES,
    REGISTER,
    ROBOT_MODE_RUNNING,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_BIT_NORMAL,
    SAFETY_BIT_PROTECTIVE,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    ur_pose,
)

log = logging.getLogger("tmsbot.sim.ur_controller")

__all__ = ["EmulatedArm", "URController"]

# ur_rtde's control-script command numbers (its rtde_control.script's process_cmd).
CMD_MOVEJ, CMD_SPEEDJ, CMD_SERVOJ = 1, 9, 11
CMD_SPEED_STOP, CMD_SERVO_STOP = 15, 16
CMD_PROTECTIVE_STOP, CMD_STOPL, CMD_STOPJ = 31, 33, 34
CMD_SET_WATCHDOG, CMD_STOP_SCRIPT = 35, 255
#: Commands the script processes every cycle and answers with "ready" (not "done").
REALTIME_COMMANDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66})
READY, DONE = 1, 2

CONTROLLERS = {
    # series: (controller version major, minor, bugfix, build), cycle (s), PolyScope string
    "e-series": ((5, 11, 6, 108249), 0.002, "URSoftware 5.11.6.108249 (Apr 13 2023)"),
    "cb3": ((3, 15, 8, 106339), 0.008, "URSoftware 3.15.8.106339 (Jul 19 2023)"),
}


class URController:
    """The controller's state: the arm, the RTDE registers, the control script's loop, safety.

    One :meth:`cycle` per control period, before the arm steps (:class:`EmulatedArm` does both);
    the servers call the other methods from their threads, under :attr:`lock`.

    Parameters
    ----------
    robot : tmsbot.sim.robot.SimRobot
        The arm (its ``dt`` is the controller cycle).
    series : {"e-series", "cb3"}
        Which controller version, maximum RTDE rate and PolyScope string to report.
    unlock_delay_s : float
        A protective stop cannot be unlocked for this long (5 s on a real controller).
    model : str
        Robot model the dashboard reports (``"UR5"``).
    clock : callable, optional
        Seconds of the controller's own clock, for RTDE's ``timestamp`` (time since the
        controller started); ``time.monotonic`` when None. A simulated arm stepped in bursts
        passes its own time (control periods stepped), so each state carries the instant it
        stands for, as a real controller's does.
    """

    def __init__(
        self,
        robot,
        series: Literal["e-series", "cb3"] = "e-series",
        unlock_delay_s: float = 5.0,
        model: str = "UR5",
        clock=None,
    ) -> None:
        self.robot = robot
        self.clock = time.monotonic if clock is None else clock
        self.version, self.nominal_cycle_s, self.polyscope = CONTROLLERS[series]
        self.max_frequency_hz = 1.0 / self.nominal_cycle_s
        self.unlock_delay_s = float(unlock_delay_s)
        self.model = model
        self.lock = threading.RLock()
        self.inputs_int = np.zeros(N_REGISTERS, dtype=np.int64)
        self.inputs_double = np.zeros(N_REGISTERS)
        self.outputs_int = np.zeros(N_REGISTERS, dtype=np.int64)
        self.outputs_double = np.zeros(N_REGISTERS)
        self.program_running = False
        self.program_name = ""
        self.reg_offset = 0
        self._executing = False
        self._blocking = None  # a motion whose end the script waits for
        self._motion = None  # the trajectory the controller generates, if any
        self._servo: tuple[np.ndarray, float, float] | None = None  # q, lookahead, gain
        self._servo_fresh = False
        self._set_q: np.ndarray | None = None
        self._set_qd: np.ndarray | None = None
        self.protective_since: float | None = None
        self.protective_reason = ""
        self._watchdog_hz = 0.0
        self._last_command_write = time.monotonic()
        self._start_s = self.clock()
        #: The external wrench on the tool at the TCP (tool0 here), base axes (N, N m): RTDE's
        #: ``actual_TCP_force``. The simulator sets it from its flange sensor's reading.
        self.tcp_force: list[float] = [0.0] * 6
        self.cycles = 0
        self.counts = {"servoj": 0, "commands": 0, "protective_stops": 0, "programs": 0}
        self._unknown_reported: set[int] = set()
        self.snapshot: dict[str, object] = {}
        self._take_snapshot()

    # ----- script -------------------------------------------------------------------------
    def load_program(self, text: str) -> bool:
        """Start a program received on the script port; True when it is ur_rtde's control
        script (the only kind run here)."""
        name = re.search(r"^def\s+(\w+)\s*\(\s*\)\s*:", text, re.M)
        if name is None or "def process_cmd" not in text or "read_input_integer_reg" not in text:
            log.warning(
                "event=script_not_run reason=not ur_rtde's control script bytes=%d", len(text)
            )
            return False
        offset = re.search(
            r"reg_offset_int\s*=\s*#[^\n]*\n?\s*(\d+)|reg_offset_int\s*=\s*(\d+)", text
        )
        with self.lock:
            if self.protective_since is not None:
                log.warning("event=script_not_run reason=protective stop")
                return False
            self.reg_offset = int(next(g for g in offset.groups() if g)) if offset else 0
            self.program_name = name.group(1)
            self.program_running = True
            self._executing = False
            self._blocking = None
            self._servo = None
            self._watchdog_hz = 0.0
            self.outputs_int[self.reg_offset + 0] = READY
            self.counts["programs"] += 1
        log.info("event=program_started name=%s reg_offset=%d", self.program_name, self.reg_offset)
        return True

    def stop_program(self, reason: str = "stopped") -> None:
        """End the running program; the arm brakes to rest (joint deceleration at its limit)."""
        with self.lock:
            if not self.program_running:
                return
            self.program_running = False
            self._servo, self._blocking = None, None
            self._motion = Ramp(np.zeros(6), float(np.min(self.robot.a_max)), finishes=True)
        log.info("event=program_stopped reason=%s", reason)

    # ----- safety -------------------------------------------------------------------------
    def protective_stop(self, reason: str) -> None:
        """A protective stop: the arm halts where it is, the program stops."""
        with self.lock:
            if self.protective_since is not None:
                return
            if self.robot.protective_stop is None:
                # Through the arm's own path, so it refuses set-points until unlocked.
                self.robot.command(np.full(6, np.nan), time.time_ns())
            self._enter_protective(reason)

    def _enter_protective(self, reason: str) -> None:
        self.protective_since = time.monotonic()
        self.protective_reason = reason
        self.counts["protective_stops"] += 1
        self.program_running = False
        self._servo = self._blocking = self._motion = None
        log.warning("event=protective_stop reason=%r", reason)

    def unlock_protective_stop(self) -> str:
        """The dashboard's ``unlock protective stop``: its reply line."""
        with self.lock:
            if self.protective_since is None:
                return "Protective stop releasing"
            if time.monotonic() - self.protective_since < self.unlock_delay_s:
                return (
                    f"Cannot unlock protective stop until {self.unlock_delay_s:g}s after "
                    "occurrence. Always inspect cause of protective stop before unlocking"
                )
            self.robot.reset_protective_stop()
            self.protective_since = None
            self._set_q = self._set_qd = None
            return "Protective stop releasing"

    # ----- RTDE inputs --------------------------------------------------------------------
    def write_input(self, name: str, value) -> None:
        """One input variable from a client's data package (registers; others are ignored)."""
        m = REGISTER.match(name)
        if m is None:
            return
        i = int(m.group(3))
        if m.group(2) == "int":
            self.inputs_int[i] = int(value)
            if i == self.reg_offset:
                self._last_command_write = time.monotonic()
        else:
            self.inputs_double[i] = float(value)

    def _in_int(self, i: int) -> int:
        return int(self.inputs_int[self.reg_offset + i])

    def _in_doubles(self, first: int, n: int) -> np.ndarray:
        start = self.reg_offset + first
        return self.inputs_double[start : start + n].copy()

    # ----- one controller cycle -----------------------------------------------------------
    def cycle(self) -> None:
        """The script's loop body and the generated trajectory for one control period; then
        the caller steps the arm."""
        with self.lock:
            self.cycles += 1
            if self.robot.protective_stop is not None and self.protective_since is None:
                self._enter_protective(self.robot.protective_stop.reason)
            if self.program_running:
                self._script_cycle()
            self._move_cycle()
            self._take_snapshot()

    def _script_cycle(self) -> None:
        if (
            self._watchdog_hz > 0.0
            and time.monotonic() - self._last_command_write > 1.0 / self._watchdog_hz
        ):
            self.stop_program("RTDE watchdog: input_int_register_0 not written in time")
            return
        out0 = self.reg_offset
        if self._blocking is not None:
            set_qd = self._set_qd if self._set_qd is not None else np.zeros(6)
            at_rest = float(np.abs(self.robot.qd()).max()) < 1e-3
            if not (self._blocking.done(set_qd) and at_rest):
                return
            self._blocking = None
            self.outputs_int[out0] = DONE
            return
        cmd = self._in_int(0)
        if cmd in REALTIME_COMMANDS:
            self._process(cmd)
            self.outputs_int[out0] = READY
        elif cmd == 0:
            self._executing = False
            self.outputs_int[out0] = READY
        elif not self._executing:
            self._executing = True
            self._process(cmd)
            if cmd == CMD_STOP_SCRIPT:
                self.stop_program("stop script command")
            elif self._blocking is None:
                self.outputs_int[out0] = DONE

    def _process(self, cmd: int) -> None:
        self.counts["commands"] += 1
        q_now, qd_now = self.robot.q(), self.robot.qd()
        if cmd == CMD_SERVOJ:
            q = self._in_doubles(0, 6)
            lookahead, gain = self._in_doubles(9, 2)
            self._servo = (q, float(np.clip(lookahead, 0.03, 0.2)), float(np.clip(gain, 100, 2000)))
            self._servo_fresh = True
            self._motion = None
        elif cmd == CMD_SPEEDJ:
            qd = self._in_doubles(0, 6)
            acc = float(self._in_doubles(6, 1)[0])
            self._servo = None
            self._motion = Ramp(qd, max(acc, 1e-6), finishes=False)
        elif cmd == CMD_MOVEJ:
            q = self._in_doubles(0, 6)
            speed, acc = (float(x) for x in self._in_doubles(6, 2))
            self._servo = None
            start = self._set_q if self._motion is not None and self._set_q is not None else q_now
            self._motion = MoveJ(start, q, max(speed, 1e-6), max(acc, 1e-6))
            if self._in_int(1) != 1:  # synchronous: done when the arm has arrived
                self._blocking = self._motion
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOPJ, CMD_STOPL):
            dec = max(float(self._in_doubles(0, 1)[0]), 1e-6)
            if self._servo is not None or self._motion is None:
                self._set_q, self._set_qd = q_now, qd_now
            self._servo = None
            self._motion = Ramp(np.zeros(6), dec, finishes=True)
            if cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP) or self._in_int(1) != 1:
                self._blocking = self._motion
        elif cmd == CMD_PROTECTIVE_STOP:
            self.protective_stop("triggerProtectiveStop (protective_stop() in the script)")
        elif cmd == CMD_SET_WATCHDOG:
            self._watchdog_hz = float(self._in_doubles(0, 1)[0])
            self._last_command_write = time.monotonic()
        elif cmd != CMD_STOP_SCRIPT and cmd not in self._unknown_reported:
            self._unknown_reported.add(cmd)
            log.warning("event=command_not_emulated cmd=%d (done without effect)", cmd)

    def _move_cycle(self) -> None:
        robot = self.robot
        if self.protective_since is not None:
            return
        if self._servo is not None:
            q, lookahead, gain = self._servo
            if self._servo_fresh:
                self.counts["servoj"] += 1
                self._servo_fresh = False
            robot.servoj(q, time.time_ns(), lookahead, gain)
            self._set_q = self._set_qd = None
            return
        if self._motion is None:
            return
        if self._set_q is None:
            self._set_q, self._set_qd = robot.q(), robot.qd()
        self._set_q, self._set_qd = self._motion.advance(self._set_q, self._set_qd, robot.dt)
        robot.command(self._set_q, time.time_ns(), self._set_qd)
        if self._motion.done(self._set_qd):
            if isinstance(self._motion, Ramp) and not self._motion.finishes:
                return  # speedJ goes on at its speed
            self._motion = None
            robot.command(self._set_q, time.time_ns())  # hold there

    # ----- RTDE outputs -------------------------------------------------------------------
    def _take_snapshot(self) -> None:
        robot = self.robot
        q, qd = robot.q(), robot.qd()
        tcp = ur_pose(robot.T_base_tool0())
        protective = self.protective_since is not None
        zeros6 = [0.0] * 6
        self.snapshot = {
            "timestamp": self.clock() - self._start_s,
            "actual_q": q.tolist(),
            "actual_qd": qd.tolist(),
            "target_q": robot.target().tolist(),
            "target_qd": (self._set_qd if self._set_qd is not None else qd).tolist(),
            "actual_TCP_pose": tcp,
            "target_TCP_pose": tcp,
            "actual_TCP_force": list(self.tcp_force),
            "robot_mode": ROBOT_MODE_RUNNING,
            "joint_mode": [JOINT_MODE_RUNNING] * 6,
            "safety_mode": SAFETY_PROTECTIVE_STOP if protective else SAFETY_NORMAL,
            "safety_status_bits": SAFETY_BIT_PROTECTIVE if protective else SAFETY_BIT_NORMAL,
            "runtime_state": RUNTIME_PLAYING if self.program_running else RUNTIME_STOPPED,
            "robot_status_bits": 1 | (2 if self.program_running else 0),
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
            "actual_execution_time": 0.0,
            "_zeros6": zeros6,
            "_outputs_int": self.outputs_int.copy(),
            "_outputs_double": self.outputs_double.copy(),
            "_inputs_int": self.inputs_int.copy(),
            "_inputs_double": self.inputs_double.copy(),
        }

    def output_value(self, name: str, snapshot: dict):
        """Value of output variable ``name`` in a snapshot (zeros for what is not modelled)."""
        if (m := REGISTER.match(name)) is not None:
            return snapshot[f"_{m.group(1)}s_{m.group(2)}"][int(m.group(3))]
        if name in snapshot:
            return snapshot[name]
        kind = OUTPUT_TYPES[name]
        if kind == "VECTOR6D":
            return snapshot["_zeros6"]
        if kind == "VECTOR3D":
            return [0.0, 0.0, 0.0]
        if kind == "VECTOR6INT32":
            return [0] * 6
        return 0.0 if kind == "DOUBLE" else 0


class EmulatedArm:
    """A :class:`~tmsbot.sim.robot.SimRobot` stand-in whose ``step()`` runs the controller's
    cycle first: put it where the simulator steps its arm (``world.robot``)."""

    def __init__(self, controller: URController) -> None:
        self.controller = controller
        self._robot = controller.robot

    def step(self) -> None:
        self.controller.cycle()
        self._robot.step()

    def __getattr__(self, name: str):
        return getattr(self._robot, name)
