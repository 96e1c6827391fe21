"""Magstim stimulators through magpy-tms (``magpy.magstim``, serial at 9600 baud): connect
(remote control), arm, set power, fire, disarm; every command with the device's receipt, so
a refused command or a lost link raises :class:`StimulatorError` and the session stops.

magpy runs the serial port in a child process (``multiprocessing``, forked) that also keeps
remote control alive by polling; its replies come back through a queue. When the link goes
(the port's I/O fails), that process ends without a word and magpy's caller waits on the
queue for ever: every call here runs in a helper thread, watched for the serial process's
end and for ``timeout_s``, either of which is a :class:`StimulatorError`.

Tested against :class:`emulators.MagstimEmulator` on a pseudo-terminal, through the real
magpy. What only a real device has, and is not tested here:

- the charging and the discharge themselves: arming takes ~1 s, a power change 10 ms a unit
  up and 100 ms a unit down (magpy's docs; modelled in ``device.MAGSTIM_200``'s limits, not
  read from the device), the coil's temperature (magpy ``getTemperature``) and its cut-out
  at 40 C, the disarm after a minute without a pulse;
- the Rapid^2 and BiStim^2 classes (version query, rTMS mode, train validation, the unlock
  code), which need their own replies: only the 200^2 base class is driven here;
- ``quickFire`` (the RTS line, lower latency than the serial fire command) and any trigger
  input: pulses are fired by the ``EH`` command, stamped when the command is sent.
"""

from __future__ import annotations

import contextlib
import threading
import time

from tmsbot.services.stimulator.device import MAGSTIM_200, StimulatorError
from tmsbot.services.stimulator.protocols import DeviceLimits


class MagstimBackend:
    name = "magstim"

    def __init__(
        self, port: str, limits: DeviceLimits = MAGSTIM_200, timeout_s: float = 2.0
    ) -> None:
        if not port:
            raise StimulatorError("magstim: serial_port is not set")
        from magpy import magstim

        self._magstim_module = magstim
        self.limits = limits
        self._device = magstim.Magstim(port)
        self.timeout_s = timeout_s
        self._ready_ns = 0
        self._intensity = 0.0
        self._lost = False

    def _checked(self, what: str, call, *args, **kwargs) -> dict:
        """``call(*args, **kwargs)`` of magpy, its (error, message) turned into a message or a
        :class:`StimulatorError`; a serial process that ends, or no reply, also raise."""
        if self._lost:
            raise StimulatorError(f"magstim: {what}: the serial link is lost")
        out: list = []
        worker = threading.Thread(target=lambda: out.append(call(*args, **kwargs)), daemon=True)
        worker.start()
        deadline = time.monotonic() + self.timeout_s
        connection = self._device._connection
        while worker.is_alive():
            worker.join(0.005)
            if worker.is_alive() and connection.pid is not None and not connection.is_alive():
                self._lost = True
                # Unblock magpy's waiting caller with the error its serial process never sent.
                self._device._receiveQueue.put(
                    self._magstim_module.serialPortController.SERIAL_READ_ERR
                )
                raise StimulatorError(
                    f"magstim: {what}: serial link lost (magpy's serial "
                    f"process ended, exit code {connection.exitcode})"
                )
            if time.monotonic() > deadline:
                raise StimulatorError(f"magstim: {what}: no reply within {self.timeout_s:g} s")
        if not out:
            raise StimulatorError(f"magstim: {what} failed in magpy")
        error, message = out[0]
        if error:
            raise StimulatorError(f"magstim: {what} refused: {message}")
        return message

    def connect(self, t_ns: int) -> None:
        del t_ns
        try:
            self._checked("connect", lambda: (self._device.connect(), (0, None))[1])
        except self._magstim_module.MagstimError as error:
            raise StimulatorError(f"magstim: {error}") from error

    def arm(self, t_ns: int) -> None:
        self._checked("arm", self._device.arm, receipt=True)
        self._ready_ns = max(self._ready_ns, t_ns + round(self.limits.arm_delay_s * 1e9))

    def set_intensity(self, pct_mso: float, t_ns: int) -> None:
        self._checked("set power", self._device.setPower, round(pct_mso), receipt=True)
        change_s = self.limits.intensity_change_s(self._intensity, pct_mso)
        self._intensity = pct_mso
        self._ready_ns = max(self._ready_ns, t_ns + round(change_s * 1e9))

    def ready_ns(self) -> int:
        return self._ready_ns

    def status(self) -> dict:
        """The instrument status bits (armed, ready, coilPresent, remoteStatus, ...)."""
        return self._checked("status", self._device.remoteControl, enable=True, receipt=True)[
            "instr"
        ]

    def fire(self, t_ns: int) -> int:
        del t_ns
        stamp_ns = time.time_ns()
        self._checked("fire", self._device.fire, receipt=True)
        self._ready_ns = stamp_ns + round(self.limits.min_interval_s(self._intensity) * 1e9)
        return stamp_ns

    def disarm(self, t_ns: int) -> None:
        del t_ns
        self._checked("disarm", self._device.disarm, receipt=True)

    def close(self) -> None:
        connection = self._device._connection
        if connection.pid is None:
            return
        if not self._lost and connection.is_alive():
            with contextlib.suppress(StimulatorError):
                self._checked("disconnect", lambda: (self._device.disconnect(), (0, None))[1])
        if connection.is_alive():
            connection.terminate()
        connection.join(timeout=2.0)
