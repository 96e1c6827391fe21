"""The simulated stimulator: fires on command with the timing a real machine imposes (arming
delay, recharge after each pulse growing with the intensity squared, intensity changes that
take time, a maximum rate), refusing what the machine would refuse. Pure: every call is
given its time."""

from __future__ import annotations

from tmsbot.services.stimulator.device import SIM, StimulatorError
from tmsbot.services.stimulator.protocols import DeviceLimits


class SimStimulator:
    name = "sim"

    def __init__(self, limits: DeviceLimits = SIM) -> None:
        self.limits = limits
        self.connected = False
        self.armed = False
        self.intensity_pct_mso = 0.0
        self.pulses = 0
        self._ready_ns = 0

    def connect(self, t_ns: int) -> None:
        del t_ns
        self.connected = True

    def arm(self, t_ns: int) -> None:
        if not self.connected:
            raise StimulatorError("sim: not connected")
        self.armed = True
        self._ready_ns = max(self._ready_ns, t_ns + round(self.limits.arm_delay_s * 1e9))

    def set_intensity(self, pct_mso: float, t_ns: int) -> None:
        if not 0.0 <= pct_mso <= self.limits.max_intensity_pct_mso:
            raise StimulatorError(
                f"sim: intensity {pct_mso:g} %MSO outside 0-{self.limits.max_intensity_pct_mso:g}"
            )
        change_s = self.limits.intensity_change_s(self.intensity_pct_mso, pct_mso)
        self.intensity_pct_mso = pct_mso
        self._ready_ns = max(self._ready_ns, t_ns + round(change_s * 1e9))

    def ready_ns(self) -> int:
        return self._ready_ns

    def fire(self, t_ns: int) -> int:
        if not self.armed:
            raise StimulatorError("sim: fire while disarmed")
        if t_ns < self._ready_ns:
            raise StimulatorError(
                f"sim: not ready, recharging for another {(self._ready_ns - t_ns) / 1e6:.1f} ms"
            )
        self.pulses += 1
        self._ready_ns = t_ns + round(self.limits.min_interval_s(self.intensity_pct_mso) * 1e9)
        return t_ns

    def disarm(self, t_ns: int) -> None:
        del t_ns
        self.armed = False

    def close(self) -> None:
        self.armed = self.connected = False
