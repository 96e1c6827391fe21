"""What every stimulator backend offers the node, its errors, and the limits of the devices
we know (the protocol check and the simulated device use them)."""

from __future__ import annotations

from typing import Protocol as Interface

from tmsbot.services.stimulator.protocols import DeviceLimits


class StimulatorError(RuntimeError):
    """The device refused a command, reported an error, or its link is gone: the session
    stops (nothing more fires) and the message says which."""


class Backend(Interface):
    """A stimulator the node commands. ``t_ns`` is the wall-clock time of the call (the sim
    backend's only clock); real backends talk to their device at once.

    ``fire`` returns the pulse's stamp (ns): when the trigger left us (serial write, TTL) or,
    for the simulated device, the call's time. It raises :class:`StimulatorError` when the
    device cannot fire (not armed, recharging, link lost).
    """

    name: str
    limits: DeviceLimits

    def connect(self, t_ns: int) -> None: ...

    def arm(self, t_ns: int) -> None: ...

    def set_intensity(self, pct_mso: float, t_ns: int) -> None: ...

    def ready_ns(self) -> int:
        """Earliest time the device can fire again (ns); 0 when the backend cannot tell."""
        ...

    def fire(self, t_ns: int) -> int: ...

    def disarm(self, t_ns: int) -> None: ...

    def close(self) -> None: ...


#: MagVenture MagPro X100 class: up to 100 Hz (theta burst capable); the recharge figure is a
#: model (50 Hz bursts possible up to ~89 %MSO), not a datasheet value.
MAGPRO_X100 = DeviceLimits("MagPro X100 (model)", max_rate_hz=100.0, recharge_full_s=0.025)
#: MagVenture MagPro R30: up to 30 Hz.
MAGPRO_R30 = DeviceLimits("MagPro R30 (model)", max_rate_hz=30.0, recharge_full_s=0.033)
#: Magstim 200^2 (single pulse): one pulse every 4 s at full output (magpy drives it by
#: serial commands, one pulse a command).
MAGSTIM_200 = DeviceLimits(
    "Magstim 200^2 (model)", max_rate_hz=1.0, recharge_full_s=4.0, arm_delay_s=1.1
)
#: Magstim Rapid^2: up to 100 Hz at low output; magpy's own tables bound the rate by power.
MAGSTIM_RAPID = DeviceLimits("Magstim Rapid^2 (model)", max_rate_hz=100.0, recharge_full_s=0.04)
#: The simulated device: an X100-like machine.
SIM = DeviceLimits("sim (X100-like)", max_rate_hz=100.0, recharge_full_s=0.025, arm_delay_s=0.2)
