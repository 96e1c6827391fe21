"""An emulated Universal Robots controller: RTDE, script and dashboard servers over a simulated arm.

What a ``ur_rtde`` client (``rtde_control.RTDEControlInterface``,
``rtde_receive.RTDEReceiveInterface``) talks to on a real controller, emulated well enough for the
real, unmodified library to connect, stream and stop:

- **RTDE** (port 30004), as Universal Robots documents it: request protocol version ``V``,
  controller version ``v``, output set-up ``O`` (frequency + variable names; types or
  ``NOT_FOUND``), input set-up ``I`` (types or ``IN_USE`` when another client holds a register),
  start ``S``, pause ``P``, data packages ``U`` both ways, big-endian. Output recipes are sent at
  the frequency each client asked for (at most the controller rate: 125 Hz CB3, 500 Hz e-Series).
- **Script** (port 30003): the URScript program ``ur_rtde`` uploads. There is no URScript
  interpreter here: the program is recognised as ``ur_rtde``'s control script (``def
  rtde_control():`` with its command loop) and its register protocol is executed natively, as
  the script would run it: ``input_int_register_0`` is the command, ``input_double_register_0..``
  its arguments, ``output_int_register_0`` is 1 (ready) or 2 (done), commands are processed one
  per controller cycle and the blocking ones (``movej``, ``stopj``, ``servo_stop``'s ``stopl``)
  signal done when their motion has ended. Any other program is logged and not run.
- **Dashboard** (port 29999): the line commands ``ur_rtde`` sends (``PolyscopeVersion``, ``get
  serial number``, ``is in remote control``, ``stop``, ``unlock protective stop``, ``robotmode``,
  ``safetymode``, ``running``, ``programState``, power and popup commands, ``quit``).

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

The ports are fixed by ``ur_rtde``; several emulators on one machine listen on different
loopback addresses (``127.0.0.2``, ``127.0.0.3``...), which Linux routes to ``lo``.
"""

from __future__ import annotations

import contextlib
import logging
import re
import signal
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from tmsbot.services.service import Service

log = logging.getLogger("tmsbot.sim.ur_controller")

__all__ = [
    "EmulatedArm",
    "URController",
    "UREmulatorService",
    "UREmulatorSettings",
    "URServers",
]

RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT = 30004, 30003, 29999

# RTDE package types (UR's RTDE guide).
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

_VECTOR6D = (
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_qdd",
    "actual_current",
    "actual_moment",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "joint_temperatures",
    "actual_joint_voltage",
    "ft_raw_wrench",
    "payload_inertia",
    "actual_current_window",
    "actual_current_as_torque",
    "joint_position_deviation_ratio",
)
_VECTOR3D = (
    "actual_tool_accelerometer",
    "payload_cog",
    "elbow_position",
    "elbow_velocity",
)
_DOUBLE = (
    "timestamp",
    "actual_execution_time",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "payload",
    "tool_analog_input0",
    "tool_analog_input1",
    "tool_output_voltage",
    "tool_output_current",
    "tool_temperature",
    "tcp_force_scalar",
)
_UINT32 = (
    "runtime_state",
    "robot_status_bits",
    "safety_status_bits",
    "output_bit_registers0_to_31",
    "output_bit_registers32_to_63",
    "input_bit_registers0_to_31",
    "input_bit_registers32_to_63",
    "analog_io_types",
    "tool_analog_input_types",
)
OUTPUT_TYPES: dict[str, str] = (
    {name: "VECTOR6D" for name in _VECTOR6D}
    | {name: "VECTOR3D" for name in _VECTOR3D}
    | {name: "DOUBLE" for name in _DOUBLE}
    | {name: "UINT32" for name in _UINT32}
    | {
        "actual_digital_input_bits": "UINT64",
        "actual_digital_output_bits": "UINT64",
        "robot_mode": "INT32",
        "safety_mode": "INT32",
        "tool_mode": "UINT8",
        "joint_mode": "VECTOR6INT32",
    }
)
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}
_REGISTER = re.compile(r"(input|output)_(int|double)_register_(\d+)$")
N_REGISTERS = 48

# runtime_state, robot_mode, safety_mode values (UR's RTDE guide).
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP = 1, 3
JOINT_MODE_RUNNING = 253
#: safety_status_bits: bit 0 normal mode, bit 2 protective stopped.
SAFETY_BIT_NORMAL, SAFETY_BIT_PROTECTIVE = 1 << 0, 1 << 2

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


def output_type(name: str) -> str | None:
    """RTDE type of an output variable the emulator serves, or None (``NOT_FOUND``)."""
    if (m := _REGISTER.match(name)) and int(m.group(3)) < N_REGISTERS:
        return "INT32" if m.group(2) == "int" else "DOUBLE"
    return OUTPUT_TYPES.get(name)


def input_type(name: str) -> str | None:
    """RTDE type of an input variable a client may set, or None (``NOT_FOUND``)."""
    if (m := _REGISTER.match(name)) and m.group(1) == "input" and int(m.group(3)) < N_REGISTERS:
        return "INT32" if m.group(2) == "int" else "DOUBLE"
    return INPUT_TYPES.get(name)


def ur_pose(T: np.ndarray) -> list[float]:
    """UR pose ``[x, y, z, rx, ry, rz]`` (m, rotation vector rad) of a (4, 4) transform."""
    from scipy.spatial.transform import Rotation

    return [*T[:3, 3].tolist(), *Rotation.from_matrix(T[:3, :3]).as_rotvec().tolist()]


# ----- motions the controller generates --------------------------------------------------------
@dataclass
class _Ramp:
    """Joints toward velocity ``qd_target`` (rad/s) at ``acc`` (rad/s^2) of the leading joint."""

    qd_target: np.ndarray
    acc: float
    #: Done when the target velocity is reached (stops); speedJ runs until replaced.
    finishes: bool

    def advance(self, q: np.ndarray, qd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        dv = self.qd_target - qd
        scale = min(1.0, self.acc * dt / max(float(np.abs(dv).max()), 1e-12))
        qd_next = qd + dv * scale
        return q + 0.5 * (qd + qd_next) * dt, qd_next

    def done(self, qd: np.ndarray) -> bool:
        return self.finishes and bool(np.all(np.abs(qd - self.qd_target) < 1e-9))


@dataclass
class _MoveJ:
    """Trapezoidal joint move: all joints start and end together; the leading joint moves at
    ``speed`` (rad/s) and ``acc`` (rad/s^2), as URScript's ``movej(q, a, v)`` from rest."""

    q_start: np.ndarray
    q_goal: np.ndarray
    speed: float
    acc: float
    t_s: float = 0.0
    t_acc: float = field(init=False)
    t_total: float = field(init=False)

    def __post_init__(self) -> None:
        d = float(np.abs(self.q_goal - self.q_start).max())
        self.t_acc = self.speed / self.acc
        if d < self.speed * self.t_acc:  # triangular: never reaches the speed
            self.t_acc = float(np.sqrt(d / self.acc))
            self.t_total = 2.0 * self.t_acc
        else:
            self.t_total = d / self.speed + self.t_acc
        self._d = max(d, 1e-12)

    def _s(self, t: float) -> tuple[float, float]:
        """Path fraction (0..1) and its rate (1/s) at time ``t``."""
        a, ta, T = self.acc / self._d, self.t_acc, self.t_total
        v = a * ta
        if t <= 0.0:
            return 0.0, 0.0
        if t >= T:
            return 1.0, 0.0
        if t < ta:
            return 0.5 * a * t * t, a * t
        if t <= T - ta:
            return 0.5 * a * ta * ta + v * (t - ta), v
        r = T - t
        return 1.0 - 0.5 * a * r * r, a * r

    def advance(self, q: np.ndarray, qd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        self.t_s += dt
        s, ds = self._s(self.t_s)
        span = self.q_goal - self.q_start
        return self.q_start + s * span, ds * span

    def done(self, qd: np.ndarray) -> bool:
        return self.t_s >= self.t_total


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
            self._motion = _Ramp(np.zeros(6), float(np.min(self.robot.a_max)), finishes=True)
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
        m = _REGISTER.match(name)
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
            self._motion = _Ramp(qd, max(acc, 1e-6), finishes=False)
        elif cmd == CMD_MOVEJ:
            q = self._in_doubles(0, 6)
            speed, acc = (float(x) for x in self._in_doubles(6, 2))
            self._servo = None
            start = self._set_q if self._motion is not None and self._set_q is not None else q_now
            self._motion = _MoveJ(start, q, max(speed, 1e-6), max(acc, 1e-6))
            if self._in_int(1) != 1:  # synchronous: done when the arm has arrived
                self._blocking = self._motion
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOPJ, CMD_STOPL):
            dec = max(float(self._in_doubles(0, 1)[0]), 1e-6)
            if self._servo is not None or self._motion is None:
                self._set_q, self._set_qd = q_now, qd_now
            self._servo = None
            self._motion = _Ramp(np.zeros(6), dec, finishes=True)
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
            if isinstance(self._motion, _Ramp) and not self._motion.finishes:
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
        if (m := _REGISTER.match(name)) is not None:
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


# ----- servers ------------------------------------------------------------------------------
def _recv_exact(conn: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise ConnectionError("peer closed")
        data += chunk
    return data


def _package(kind: int, payload: bytes) -> bytes:
    return struct.pack(">HB", 3 + len(payload), kind) + payload


@dataclass
class _Recipe:
    names: list[str]
    types: list[str]

    @property
    def fmt(self) -> str:
        return ">" + "".join(FORMATS[t] for t in self.types)


class _RtdeSession:
    """One RTDE client connection: its recipes, its output stream."""

    def __init__(self, servers: URServers, conn: socket.socket) -> None:
        self.servers, self.conn = servers, conn
        self.controller = servers.controller
        self.outputs: dict[int, tuple[_Recipe, float]] = {}
        self.inputs: dict[int, _Recipe] = {}
        self.protocol = 1
        self.started = threading.Event()
        self.send_lock = threading.Lock()
        self.closed = False

    def send(self, kind: int, payload: bytes) -> None:
        with self.send_lock:
            self.conn.sendall(_package(kind, payload))

    def serve(self) -> None:
        sender = threading.Thread(target=self._stream, daemon=True, name="rtde-out")
        sender.start()
        try:
            while not self.closed:
                size, kind = struct.unpack(">HB", _recv_exact(self.conn, 3))
                self._handle(kind, _recv_exact(self.conn, size - 3))
        except (ConnectionError, OSError):
            pass
        finally:
            self.close()
            sender.join(timeout=1.0)

    def close(self) -> None:
        self.closed = True
        self.started.clear()
        self.servers.release_inputs(self)
        with contextlib.suppress(OSError):
            self.conn.shutdown(socket.SHUT_RDWR)
        self.conn.close()

    def _handle(self, kind: int, payload: bytes) -> None:
        if kind == REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            ok = version in (1, 2)
            if ok:
                self.protocol = version
            self.send(kind, struct.pack(">B", ok))
        elif kind == GET_URCONTROL_VERSION:
            self.send(kind, struct.pack(">IIII", *self.controller.version))
        elif kind == SETUP_OUTPUTS:
            self._setup_outputs(payload)
        elif kind == SETUP_INPUTS:
            self._setup_inputs(payload)
        elif kind == START:
            self.send(kind, struct.pack(">B", 1))
            self.started.set()
        elif kind == PAUSE:
            self.started.clear()
            self.send(kind, struct.pack(">B", 1))
        elif kind == DATA_PACKAGE:
            recipe = self.inputs.get(payload[0])
            if recipe is None:
                return
            values = struct.unpack(recipe.fmt, payload[1 : 1 + struct.calcsize(recipe.fmt)])
            with self.controller.lock:
                i = 0
                for name, kind_ in zip(recipe.names, recipe.types, strict=True):
                    n = 6 if kind_.startswith("VECTOR6") else 3 if kind_ == "VECTOR3D" else 1
                    self.controller.write_input(name, values[i] if n == 1 else values[i : i + n])
                    i += n

    def _setup_outputs(self, payload: bytes) -> None:
        if self.protocol >= 2:
            (frequency,) = struct.unpack(">d", payload[:8])
            payload = payload[8:]
        else:
            frequency = self.controller.max_frequency_hz
        names = [n for n in payload.decode().split(",") if n]
        types = [output_type(n) or "NOT_FOUND" for n in names]
        ok = "NOT_FOUND" not in types and 0 < frequency <= self.controller.max_frequency_hz + 1e-9
        recipe_id = len(self.outputs) + 1 if ok else 0
        if ok:
            self.outputs[recipe_id] = (_Recipe(names, types), frequency)
        else:
            log.warning("event=output_setup_refused frequency=%s types=%s", frequency, types)
        self.send(SETUP_OUTPUTS, struct.pack(">B", recipe_id) + ",".join(types).encode())

    def _setup_inputs(self, payload: bytes) -> None:
        names = [n for n in payload.decode().split(",") if n]
        types = [input_type(n) or "NOT_FOUND" for n in names]
        in_use = self.servers.claim_inputs(self, names)
        types = ["IN_USE" if n in in_use else t for n, t in zip(names, types, strict=True)]
        ok = all(t in FORMATS for t in types)
        recipe_id = len(self.inputs) + 1 if ok else 0
        if ok:
            self.inputs[recipe_id] = _Recipe(names, types)
        self.send(SETUP_INPUTS, struct.pack(">B", recipe_id) + ",".join(types).encode())

    def _stream(self) -> None:
        """Output packages at each recipe's frequency while started."""
        next_due: dict[int, float] = {}
        while not self.closed:
            if not self.started.wait(0.05):
                next_due.clear()
                continue
            now = time.monotonic()
            for rid in self.outputs:
                next_due.setdefault(rid, now)
            due = [rid for rid, t in next_due.items() if t <= now]
            if due:
                snapshot = self.controller.snapshot
                try:
                    for rid in due:
                        recipe, frequency = self.outputs[rid]
                        values: list = []
                        for name in recipe.names:
                            v = self.controller.output_value(name, snapshot)
                            values.extend(v if isinstance(v, (list, tuple)) else [v])
                        self.send(DATA_PACKAGE, bytes([rid]) + struct.pack(recipe.fmt, *values))
                        next_due[rid] += 1.0 / frequency
                        if next_due[rid] < now - 0.1:  # far behind: do not burst
                            next_due[rid] = now
                except OSError:
                    return
            wait = min(next_due.values(), default=now + 0.01) - time.monotonic()
            time.sleep(max(wait, 0.0002))


class URServers:
    """The RTDE, script and dashboard servers of one emulated controller on ``host``.

    Parameters
    ----------
    controller : URController
    host : str
        Loopback address to listen on (``127.0.0.1``; other ``127.x.y.z`` for more emulators).
    ports : (rtde, script, dashboard)
        ``ur_rtde`` uses 30004, 30003 and 29999 and cannot be told otherwise.
    """

    def __init__(
        self,
        controller: URController,
        host: str = "127.0.0.1",
        ports: tuple[int, int, int] = (RTDE_PORT, SCRIPT_PORT, DASHBOARD_PORT),
    ) -> None:
        self.controller, self.host, self.ports = controller, host, ports
        self._listeners: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._sessions: list[_RtdeSession] = []
        self._conns: list[socket.socket] = []
        self._claims: dict[str, _RtdeSession] = {}
        self._lock = threading.Lock()
        self._closed = False

    def start(self) -> URServers:
        for port, handler in zip(
            self.ports, (self._rtde, self._script, self._dashboard), strict=True
        ):
            listener = socket.create_server((self.host, port), reuse_port=False)
            listener.settimeout(0.2)
            self._listeners.append(listener)
            thread = threading.Thread(
                target=self._accept, args=(listener, handler), daemon=True, name=f"ur-{port}"
            )
            thread.start()
            self._threads.append(thread)
        log.info("event=ur_emulator_listening host=%s ports=%s", self.host, self.ports)
        return self

    def _accept(self, listener: socket.socket, handler) -> None:
        while not self._closed:
            try:
                conn, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(None)
            with self._lock:
                self._conns.append(conn)
            threading.Thread(target=handler, args=(conn,), daemon=True).start()

    # RTDE --------------------------------------------------------------------------------
    def _rtde(self, conn: socket.socket) -> None:
        session = _RtdeSession(self, conn)
        with self._lock:
            self._sessions.append(session)
        session.serve()
        with self._lock:
            self._sessions.remove(session)

    def claim_inputs(self, session: _RtdeSession, names: list[str]) -> set[str]:
        """Claim input variables for ``session``; the names another client holds."""
        with self._lock:
            taken = {n for n in names if self._claims.get(n, session) is not session}
            if not taken:
                for n in names:
                    self._claims[n] = session
            return taken

    def release_inputs(self, session: _RtdeSession) -> None:
        with self._lock:
            self._claims = {n: s for n, s in self._claims.items() if s is not session}

    # script ------------------------------------------------------------------------------
    def _script(self, conn: socket.socket) -> None:
        buffer = ""
        try:
            while not self._closed:
                data = conn.recv(65536)
                if not data:
                    return
                buffer += data.decode(errors="replace")
                # A program is complete at the top-level "end" closing its "def".
                while m := re.search(r"^def\s+\w+\s*\(\s*\)\s*:.*?^end\s*$", buffer, re.M | re.S):
                    self.controller.load_program(m.group(0))
                    buffer = buffer[m.end() :]
        except OSError:
            return
        finally:
            conn.close()

    # dashboard ---------------------------------------------------------------------------
    def _dashboard(self, conn: socket.socket) -> None:
        c = self.controller
        try:
            conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
            reader = conn.makefile("r", encoding="utf-8", newline="\n")
            for line in reader:
                command = line.strip()
                reply = self.dashboard_reply(command)
                conn.sendall((reply + "\n").encode())
                if command == "quit":
                    return
        except OSError:
            return
        finally:
            conn.close()
        del c

    def dashboard_reply(self, command: str) -> str:
        """The dashboard server's answer to one command line."""
        c = self.controller
        with c.lock:
            protective = c.protective_since is not None
            running = c.program_running
        lower = command.lower()
        replies = {
            "polyscopeversion": c.polyscope,
            "get serial number": "20235500001",
            "is in remote control": "true",
            "robotmode": "Robotmode: RUNNING",
            "safetymode": f"Safetymode: {'PROTECTIVE_STOP' if protective else 'NORMAL'}",
            "safetystatus": f"Safetystatus: {'PROTECTIVE_STOP' if protective else 'NORMAL'}",
            "running": f"Program running: {'true' if running else 'false'}",
            "programstate": f"{'PLAYING' if running else 'STOPPED'} "
            f"{c.program_name or '<unnamed>'}",
            "get robot model": c.model,
            "get loaded program": "No program loaded",
            "isprogramsaved": "false <unnamed>",
            "power on": "Powering on",
            "power off": "Powering off",
            "brake release": "Brake releasing",
            "close popup": "closing popup",
            "close safety popup": "closing safety popup",
            "restart safety": "Restarting safety",
            "quit": "Disconnected",
            "shutdown": "Shutting down",
        }
        if lower == "stop":
            c.stop_program("dashboard stop")
            return "Stopped"
        if lower == "unlock protective stop":
            return c.unlock_protective_stop()
        if lower in ("play", "pause") or lower.startswith("load "):
            return f"Failed to execute: {command}"
        if lower.startswith(("popup ", "addtolog ", "setuserrole ")):
            return "ok"
        return replies.get(lower, f"could not understand: '{command}'")

    # control -----------------------------------------------------------------------------
    def drop_connections(self) -> None:
        """Close every client connection (a network loss); the servers keep listening. The
        dropped sessions' input registers are free at once, for the clients' reconnection."""
        with self._lock:
            conns, self._conns = self._conns, []
            for session in self._sessions:
                session.closed = True
            self._claims.clear()
        for conn in conns:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
            conn.close()

    def close(self) -> None:
        self._closed = True
        for listener in self._listeners:
            listener.close()
        self.drop_connections()
        for thread in self._threads:
            thread.join(timeout=1.0)


def run_cycles(arm: EmulatedArm, stop: threading.Event) -> None:
    """Step ``arm`` one control period at a time in real time until ``stop`` is set."""
    dt = arm.dt
    t_next = time.monotonic()
    while not stop.is_set():
        t_next += dt
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -10 * dt:  # far behind (the CPU was taken): skip, do not burst
            t_next = time.monotonic()
        arm.step()


# ----- the service ---------------------------------------------------------------------------
class UREmulatorSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="TMSBOT_UR_EMULATOR_", extra="forbid")

    host: str = "127.0.0.1"
    series: Literal["e-series", "cb3"] = "e-series"
    model: Literal["ur3", "ur5", "ur10"] = "ur5"
    #: Controller cycle (s); default the series' own (e-Series 0.002, CB3 0.008).
    control_period_s: float | None = Field(default=None, gt=0)
    #: Seconds before a protective stop may be unlocked (5 on a real controller).
    unlock_delay_s: float = Field(default=5.0, ge=0)
    max_joint_speed_rad_s: float = Field(default=3.14, gt=0)
    max_joint_acc_rad_s2: float = Field(default=20.0, gt=0)
    #: A constant external wrench on the tool (N, N m at tool0, base axes), reported as
    #: ``actual_TCP_force``: this arm has no scalp to touch (tests of a driver's force path).
    tcp_force: tuple[float, float, float, float, float, float] = (0.0,) * 6
    q0: tuple[float, float, float, float, float, float] = (
        0.0,
        -1.5708,
        1.5708,
        -1.5708,
        -1.5708,
        0.0,
    )


def make_controller(settings: UREmulatorSettings, q0=None) -> URController:
    """A controller over a fresh simulated arm of ``settings``."""
    from tmsbot.sim.robot import SimRobot

    period = settings.control_period_s or CONTROLLERS[settings.series][1]
    robot = SimRobot(
        settings.model,
        control_period_s=period,
        max_joint_speed_rad_s=(settings.max_joint_speed_rad_s,) * 6,
        max_joint_acc_rad_s2=(settings.max_joint_acc_rad_s2,) * 6,
        q0=np.asarray(settings.q0 if q0 is None else q0),
    )
    controller = URController(
        robot, settings.series, settings.unlock_delay_s, model=settings.model.upper()
    )
    controller.tcp_force = [float(x) for x in settings.tcp_force]
    return controller


class UREmulatorService(Service):
    """``tmsbot run ur-emulator``: a controller over its own simulated arm, stepped in real time.

    A plain arm with no head or camera: for a ``robot-driver --set backend=ur-rtde`` (or any
    ``ur_rtde`` program) to talk to. ``tmsbot demo --robot ur-emulator`` instead runs the
    emulator inside the simulator, over the arm the camera sees.
    """

    name = "ur-emulator"
    Settings = UREmulatorSettings
    controller: URController | None = None

    async def run(self) -> None:
        import asyncio

        controller = await asyncio.to_thread(make_controller, self.settings)
        self.controller = controller
        servers = URServers(controller, self.settings.host).start()
        # SIGUSR1 drops every client connection, as a pulled network cable would (tests).
        asyncio.get_running_loop().add_signal_handler(signal.SIGUSR1, servers.drop_connections)
        stop = threading.Event()
        stepper = threading.Thread(
            target=run_cycles, args=(EmulatedArm(controller), stop), daemon=True
        )
        stepper.start()
        try:
            while True:
                await asyncio.sleep(3600)
        finally:
            stop.set()
            stepper.join(timeout=1.0)
            servers.close()
            controller.robot.close()

    def detail(self) -> dict[str, str]:
        c = self.controller
        if c is None:
            return {}
        return {
            "program_running": str(c.program_running),
            "protective_stop": str(c.protective_since is not None),
            **{k: str(v) for k, v in c.counts.items()},
        }
