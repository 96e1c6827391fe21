"""MagVenture stimulators through magicpy (``magicpy.MagVenture``, serial at 38400 baud):
connect (status), enable, set amplitude, fire, disable. Commands that change the device's
state wait for its reply, so a refusal or a lost link raises :class:`StimulatorError`.

``fire`` sends the serial fire command without waiting for the reply (magicpy's default;
waiting costs ``wait_s`` a pulse, which would cap trains at a few Hz); a lost link fails the
write, and the node stops the session.

Tested against :class:`emulators.MagVentureEmulator` on a pseudo-terminal, through the real
magicpy. What only a real device has, and is not tested here:

- the pulse itself: the serial fire command has a high, uneven latency (magicpy's docs);
  precise trains want the TTL trigger input (magicpy's ``TriggerPort`` on a parallel port,
  not available here), or the device's own train (``set_train``/``send_train``), neither
  driven here;
- the realised di/dt reply (read by :meth:`MagVentureBackend.status`, not yet recorded per
  pulse), the coil's type and temperature, the page the front panel shows, waveforms,
  burst and twin/dual modes;
- the X100's limits at each waveform and the coil's heating over a session: modelled by
  ``device.MAGPRO_X100`` (100 Hz), not read from the device.
"""

from __future__ import annotations

import time

from tmsbot.services.stimulator.device import MAGPRO_X100, StimulatorError
from tmsbot.services.stimulator.protocols import DeviceLimits


class MagVentureBackend:
    name = "magventure"

    def __init__(
        self, port: str, limits: DeviceLimits = MAGPRO_X100, reply_wait_s: float = 0.05
    ) -> None:
        if not port:
            raise StimulatorError("magventure: serial_port is not set")
        from magicpy import MagVenture

        self.limits = limits
        self._device = MagVenture(
            port, flush_before_cmd=False, wait_s=reply_wait_s, wait_l=reply_wait_s
        )
        self._ready_ns = 0
        self._intensity = 0.0

    def _checked(self, what: str, call, *args, **kwargs) -> dict:
        """A magicpy command that waits for its reply. The fire commands' replies (not
        waited for) are dropped first, or magicpy would read them as this one's."""
        if self._device.port.is_open:
            self._device.port.reset_input_buffer()
        response, error = call(*args, **kwargs)
        if error:
            raise StimulatorError(f"magventure: {what} failed: {response}")
        return response

    def connect(self, t_ns: int) -> None:
        del t_ns
        self._device.connect()
        self.status()

    def status(self) -> dict:
        """The device's status reply (Status, Model, Mode, Waveform, amplitudes, coil)."""
        return self._checked("status", self._device.get_status)

    def arm(self, t_ns: int) -> None:
        response = self._checked("enable", self._device.arm, get_response=True)
        if response.get("Status") != "Enabled":
            raise StimulatorError(f"magventure: enable not confirmed: {response}")
        self._ready_ns = max(self._ready_ns, t_ns + round(self.limits.arm_delay_s * 1e9))

    def set_intensity(self, pct_mso: float, t_ns: int) -> None:
        amplitude = round(pct_mso)
        response = self._checked(
            "set amplitude", self._device.set_amplitude, amplitude, get_response=True
        )
        if response.get("amplitudePercentage_A") != amplitude:
            raise StimulatorError(f"magventure: amplitude {amplitude} not confirmed: {response}")
        change_s = self.limits.intensity_change_s(self._intensity, pct_mso)
        self._intensity = pct_mso
        self._ready_ns = max(self._ready_ns, t_ns + round(change_s * 1e9))

    def ready_ns(self) -> int:
        return self._ready_ns

    def fire(self, t_ns: int) -> int:
        del t_ns
        stamp_ns = time.time_ns()
        self._device.fire(use_ttl=False, get_response=False)
        self._ready_ns = stamp_ns + round(self.limits.min_interval_s(self._intensity) * 1e9)
        return stamp_ns

    def disarm(self, t_ns: int) -> None:
        del t_ns
        self._checked("disable", self._device.disarm, get_response=True)

    def close(self) -> None:
        if self._device.port.is_open:
            self._device.disconnect()
