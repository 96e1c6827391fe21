"""The Universal Robots backend: servoJ set-points and the measured joints over RTDE (ur_rtde).

``ur_rtde`` is an optional extra (``pip install tmsbot[ur]``), imported only by
:meth:`RtdeBackend.connect`. Tested with the real library against ``sim/ur_controller.py``'s
emulated controller (``tests/services/robot_driver/test_backend_rtde_emulator.py``); the unit
tests pass stand-ins with the same methods.

No velocity goes to the arm: UR's ``servoJ(q, speed, acceleration, time, lookahead_time, gain)``
takes positions only (URScript's ``servoj`` ignores ``speed`` and ``acceleration``) and smooths
them with its lookahead filter, so the velocity the driver hands :meth:`RtdeBackend.servo` is
dropped here. The simulator's own arm follows that velocity unless it runs in servoj mode;
README gives the coil figures both ways.

Holding on a UR: URScript's ``servoj`` keeps servoing to the last target it was given, so
merely ceasing to send does not stop a moving arm cleanly, and a long silence trips the RTDE
watchdog. The driver therefore keeps sending the held (braked) set-point on a hold, and on a
stop (e-stop, lost state) calls ``servoStop(a)``, which decelerates the arm and leaves servo
mode; the next ``servoJ`` re-enters it. After a protective stop (``isProtectiveStopped()``),
the operator's next request unlocks it through the dashboard server (``unlock protective
stop``, which the controller refuses for 5 s after the stop) and ``reuploadScript()`` restarts
the control script before motion resumes.

A lost connection ends the process, by design: :meth:`RtdeBackend.read` raises
:class:`LinkLostError` and the driver exits (``EXIT_LINK_LOST``) for its supervisor to start it
afresh, with new interfaces. Re-opening in the same process is not safe with ur_rtde 1.6.5:
``RTDEControlInterface`` reconnects from inside its own receive thread and leaves that thread
running beside the new one it starts, two threads reading one socket; when either next closes
it, the other dereferences the closed socket. In our emulator runs that ended 1 of 6 dropped
links in a segmentation fault (gdb: ``RTDE::isDataAvailable`` in a receive thread started by the
library's reconnect, while the first thread was in ``reconnect()`` again), and it took a whole
CI run down with it. A fresh process costs a second or two of holding; the arm's own servoJ
watchdog stops it meanwhile. The library's reconnection starts the moment its receive thread
sees the drop and crashes once it has succeeded (tens of ms on loopback), so the driver does
not wait for its next period to notice: :meth:`RtdeBackend.watch_link` polls both interfaces
every millisecond on a thread of its own and hands a loss over at once (a clean-clone CI run,
whose driver noticed only at its next read and then waited 20 ms to flush its event, crashed in
1 of 3 drops). The library can still crash inside its first reconnection before anything of
ours runs (2 of 90 emulator drops with the watcher): that ends the process too, and the
supervisor restarts it the same way.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable

import numpy as np

from tmsbot.schemas import Header, Wrench
from tmsbot.schemas.force import wrench_in_frame
from tmsbot.schemas.geometry import invert, rotation_from_vector
from tmsbot.services.robot_driver.backend_sim import ArmState

__all__ = ["EXIT_LINK_LOST", "LinkLostError", "RtdeBackend"]

#: ur_rtde getSafetyMode(): 1 NORMAL, 2 REDUCED; anything else stops motion.
SAFETY_MODES_OK = (1, 2)
#: The controller's dashboard server port (fixed on every UR).
DASHBOARD_PORT = 29999
#: The driver's exit status after a lost link (EX_TEMPFAIL: start me again).
EXIT_LINK_LOST = 75


class LinkLostError(RuntimeError):
    """The RTDE connection to the controller dropped; the process must end (module docstring)."""


def dashboard_command(host: str, command: str, timeout_s: float = 2.0) -> str:
    """Send one line to the UR dashboard server on ``host``; its one-line reply."""
    with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as conn:
        reader = conn.makefile("r", encoding="utf-8", newline="\n")
        reader.readline()  # "Connected: Universal Robots Dashboard Server"
        conn.sendall((command + "\n").encode())
        return reader.readline().strip()


class RtdeBackend:
    """servoJ over RTDE.

    Parameters
    ----------
    control, receive
        ``rtde_control.RTDEControlInterface`` and ``rtde_receive.RTDEReceiveInterface`` (or
        stand-ins with ``servoJ``, ``servoStop``, ``reuploadScript``, ``isProtectiveStopped``,
        ``getSafetyMode``, ``getActualQ``, ``getActualQd``).
    period_s : float
        servoJ ``time`` argument: the control period (0.008 CB3, 0.002 e-Series).
    lookahead_time_s, gain : float
        servoJ smoothing (0.03-0.2 s) and proportional gain (100-2000).
    velocity, acceleration : float
        servoJ speed and acceleration arguments.
    stop_acc_rad_s2 : float
        Deceleration of ``servoStop``.
    host : str, optional
        The controller's address, for its dashboard server (unlocking a protective stop).
    T_flange_tool : (4, 4) float64, optional
        The tool (coil) in the flange, for the wrench in the tool frame; the flange's own
        frame when None.
    T_flange_tcp : (4, 4) float64, optional
        The TCP configured on the controller, in the flange (the controller's TCP force is
        given at it); the flange (UR's default, no TCP offset) when None.
    """

    name = "ur-rtde"

    def __init__(
        self,
        control,
        receive,
        period_s: float = 0.008,
        lookahead_time_s: float = 0.1,
        gain: float = 300.0,
        velocity: float = 0.5,
        acceleration: float = 0.5,
        stop_acc_rad_s2: float = 10.0,
        host: str | None = None,
        T_flange_tool: np.ndarray | None = None,
        T_flange_tcp: np.ndarray | None = None,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if not 0.03 <= lookahead_time_s <= 0.2:
            raise ValueError(f"lookahead_time_s must be in [0.03, 0.2], got {lookahead_time_s}")
        if not 100 <= gain <= 2000:
            raise ValueError(f"gain must be in [100, 2000], got {gain}")
        self.control, self.receive = control, receive
        self.period_s = float(period_s)
        self.lookahead_time_s, self.gain = float(lookahead_time_s), float(gain)
        self.velocity, self.acceleration = float(velocity), float(acceleration)
        self.stop_acc = float(stop_acc_rad_s2)
        self.host = host
        self.T_flange_tool = np.eye(4) if T_flange_tool is None else np.asarray(T_flange_tool)
        self.T_tcp_flange = np.eye(4) if T_flange_tcp is None else invert(T_flange_tcp)
        self._stopped = False
        self._reported_mode: int | None = None
        self._last_timestamp: float | None = None
        self._stamp_ns = 0

    @classmethod
    def connect(
        cls, host: str, frequency_hz: float = 125.0, connect_timeout_s: float = 30.0, **kwargs
    ) -> RtdeBackend:
        """Open RTDE receive and control interfaces to ``host`` (needs the ``ur_rtde``
        package), retrying for ``connect_timeout_s`` while the controller refuses."""
        try:
            import rtde_control
            import rtde_receive
        except ImportError as error:  # pragma: no cover - optional extra
            raise RuntimeError(
                "backend ur-rtde needs the ur_rtde package (pip install ur_rtde)"
            ) from error
        deadline = time.monotonic() + connect_timeout_s
        while True:  # the controller may still be booting (or the emulator starting)
            try:
                receive = rtde_receive.RTDEReceiveInterface(host, frequency_hz)
                control = rtde_control.RTDEControlInterface(host, frequency_hz)
                break
            except RuntimeError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        return cls(control, receive, period_s=1.0 / frequency_hz, host=host, **kwargs)

    def _link_detail(self, receive_ok: bool, control_ok: bool) -> str:
        return (
            f"RTDE link to {self.host or 'the controller'} lost (receive connected: "
            f"{receive_ok}, control connected: {control_ok})"
        )

    def watch_link(self, on_lost: Callable[[str], None], period_s: float = 0.001) -> None:
        """Call ``on_lost(detail)`` once, from a daemon thread of its own, as soon as either
        interface is down (polled every ``period_s`` s): the driver's period is too long to
        notice a drop before ur_rtde's own reconnection does harm (module docstring)."""

        def watch() -> None:
            while True:
                receive_ok, control_ok = self.receive.isConnected(), self.control.isConnected()
                if not (receive_ok and control_ok):
                    on_lost(self._link_detail(receive_ok, control_ok))
                    return
                time.sleep(period_s)

        threading.Thread(target=watch, name="rtde-link-watch", daemon=True).start()

    def read(self) -> ArmState | None:
        """The newest state (None on an invalid reading); its stamp is when the controller's
        ``timestamp`` last moved on. Raises :class:`LinkLostError` once either interface is down."""
        receive_ok, control_ok = self.receive.isConnected(), self.control.isConnected()
        if not (receive_ok and control_ok):
            raise LinkLostError(self._link_detail(receive_ok, control_ok))
        q = np.asarray(self.receive.getActualQ(), dtype=np.float64)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            return None
        qd = np.asarray(self.receive.getActualQd(), dtype=np.float64)
        protective = bool(self.receive.isProtectiveStopped())
        settled = bool(np.abs(qd).max() < 2e-3)
        timestamp = float(self.receive.getTimestamp())
        if timestamp != self._last_timestamp:
            self._last_timestamp, self._stamp_ns = timestamp, time.time_ns()
        return ArmState(q, qd, self._stamp_ns, protective, settled)

    def read_wrench(self) -> Wrench | None:
        """The controller's wrench at the TCP (``getActualTCPForce``: force N and torque N m on
        the tool, about the TCP, in base axes; payload-compensated, on an e-Series from its
        flange sensor, on a CB3 estimated from the joint currents) in the flange and tool
        frames, stamped as the last state (:meth:`read` first). Not zeroed: the compensator
        zeroes it in free air. None before a state, on a non-finite reading or one beyond the
        schema's bounds (the consumer then sees the wrench go stale)."""
        if self._last_timestamp is None:
            return None
        w_base = np.asarray(self.receive.getActualTCPForce(), dtype=np.float64)
        tcp = np.asarray(self.receive.getActualTCPPose(), dtype=np.float64)
        if w_base.shape != (6,) or tcp.shape != (6,) or not np.all(np.isfinite([*w_base, *tcp])):
            return None
        # The wrench acts at the TCP in base axes: a frame at the TCP with the base's axes.
        T_at_tcp_tcp = np.eye(4)
        T_at_tcp_tcp[:3, :3] = rotation_from_vector(tcp[3:])
        w_flange = wrench_in_frame(w_base, T_at_tcp_tcp @ self.T_tcp_flange)
        w_tool = wrench_in_frame(w_flange, self.T_flange_tool)
        try:
            return Wrench(
                header=Header(stamp_ns=self._stamp_ns, seq=0, frame_id="flange"),
                force_n=tuple(w_flange[:3].tolist()),
                torque_n_m=tuple(w_flange[3:].tolist()),
                force_tool_n=tuple(w_tool[:3].tolist()),
                torque_tool_n_m=tuple(w_tool[3:].tolist()),
                zeroed=False,
            )
        except ValueError:  # beyond the schema's bounds: no reading (the wrench goes stale)
            return None

    def safety_reasons(self) -> list[str]:
        """A new safety mode other than normal/reduced, reported once per change."""
        mode = int(self.receive.getSafetyMode())
        if mode == self._reported_mode:
            return []
        self._reported_mode = mode
        return [] if mode in SAFETY_MODES_OK else [f"protective_stop: safety mode {mode}"]

    def servo(self, q: np.ndarray, qd: np.ndarray) -> None:
        """servoJ to ``q`` (6,) rad; ``qd`` is dropped (servoJ has no velocity input)."""
        self._stopped = False
        self.control.servoJ(
            [float(x) for x in q],
            self.velocity,
            self.acceleration,
            self.period_s,
            self.lookahead_time_s,
            self.gain,
        )

    def stop(self) -> None:
        """Decelerate and leave servo mode (once per stop)."""
        if not self._stopped:
            self.control.servoStop(self.stop_acc)
            self._stopped = True

    def reset_protective_stop(self) -> bool:
        """Unlock the protective stop (dashboard) and restart the control script; False when
        the controller refused (within 5 s of the stop, or the cause persists)."""
        if self.host is not None:
            reply = dashboard_command(self.host, "unlock protective stop")
            if reply != "Protective stop releasing":
                return False
            deadline = time.monotonic() + 1.0
            while self.receive.isProtectiveStopped() and time.monotonic() < deadline:
                time.sleep(0.01)
        self._stopped = True
        if not self.control.reuploadScript():
            return False
        deadline = time.monotonic() + 2.0
        while not self.control.isProgramRunning() and time.monotonic() < deadline:
            time.sleep(0.01)
        return bool(self.control.isProgramRunning())

    def close(self) -> None:
        for call in (lambda: self.control.servoStop(self.stop_acc), self.control.stopScript):
            with contextlib.suppress(Exception):  # closing must go on
                call()
