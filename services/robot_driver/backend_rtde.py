"""The Universal Robots backend: servoJ set-points and the measured joints over RTDE (ur_rtde).

``ur_rtde`` is an optional extra, imported only by :meth:`RtdeBackend.connect`. The backend
takes the ``RTDEControlInterface`` and ``RTDEReceiveInterface`` objects by injection, so tests
pass a stand-in with the same methods (there is no robot here).

Holding on a UR: URScript's ``servoj`` keeps servoing to the last target it was given, so
merely ceasing to send does not stop a moving arm cleanly, and a long silence trips the RTDE
watchdog. The driver therefore keeps sending the held (braked) set-point on a hold, and on a
stop (e-stop, lost state) calls ``servoStop(a)``, which decelerates the arm and leaves servo
mode; the next ``servoJ`` re-enters it. After a protective stop (``isProtectiveStopped()``),
once the operator has unlocked it (pendant or dashboard), ``reuploadScript()`` restarts the
control script before motion resumes.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from tmsbot.services.robot_driver.backend_sim import ArmState

__all__ = ["RtdeBackend"]

#: ur_rtde getSafetyMode(): 1 NORMAL, 2 REDUCED; anything else stops motion.
SAFETY_MODES_OK = (1, 2)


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
        self._stopped = False
        self._reported_mode: int | None = None

    @classmethod
    def connect(cls, host: str, frequency_hz: float = 125.0, **kwargs) -> RtdeBackend:
        """Open RTDE control and receive interfaces to ``host`` (needs the ``ur_rtde`` package)."""
        try:
            import rtde_control
            import rtde_receive
        except ImportError as error:  # pragma: no cover - optional extra
            raise RuntimeError(
                "backend ur-rtde needs the ur_rtde package (pip install ur_rtde)"
            ) from error
        control = rtde_control.RTDEControlInterface(host, frequency_hz)
        receive = rtde_receive.RTDEReceiveInterface(host, frequency_hz)
        return cls(control, receive, period_s=1.0 / frequency_hz, **kwargs)

    def read(self) -> ArmState | None:
        q = np.asarray(self.receive.getActualQ(), dtype=np.float64)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            return None
        qd = np.asarray(self.receive.getActualQd(), dtype=np.float64)
        protective = bool(self.receive.isProtectiveStopped())
        settled = bool(np.abs(qd).max() < 2e-3)
        return ArmState(q, qd, time.time_ns(), protective, settled)

    def safety_reasons(self) -> list[str]:
        """A new safety mode other than normal/reduced, reported once per change."""
        mode = int(self.receive.getSafetyMode())
        if mode == self._reported_mode:
            return []
        self._reported_mode = mode
        return [] if mode in SAFETY_MODES_OK else [f"protective_stop: safety mode {mode}"]

    def servo(self, q: np.ndarray, qd: np.ndarray) -> None:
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

    def reset_protective_stop(self) -> None:
        """Restart the control script after the operator has unlocked the protective stop."""
        self.control.reuploadScript()
        self._stopped = True

    def close(self) -> None:
        for call in (lambda: self.control.servoStop(self.stop_acc), self.control.stopScript):
            with contextlib.suppress(Exception):  # closing must go on
                call()
