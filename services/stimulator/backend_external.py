"""The external stimulator: pulses fired by the stimulator's own button or protocol, seen as
triggers (Lab Streaming Layer markers, or bytes on a serial/TTL line); the gate drives an
enable line (LSL markers ``enable``/``disable``, or the serial port's DTR line).

A trigger closer to the previous one than the device's maximum rate allows is no pulse the
device could have fired (a bouncing line, a loop): :class:`TriggerLimiter` refuses it and
counts it, and a burst of refusals is reported once as a trigger storm.
"""

from __future__ import annotations

import errno
import logging
import time
from dataclasses import dataclass, field

log = logging.getLogger("tmsbot.stimulator")


@dataclass
class TriggerLimiter:
    """Pure: ``admit(t_ns)`` is True for a trigger at least ``1 / max_rate_hz`` after the last
    admitted one. A storm is the refusals with less than ``quiet_s`` between them:
    :meth:`storm` returns its message (with the storm's running count) whenever it grew."""

    max_rate_hz: float
    quiet_s: float = 1.0
    refused: int = 0
    _last_ns: int | None = field(default=None, repr=False)
    _storm_count: int = field(default=0, repr=False)
    _storm_last_ns: int = field(default=0, repr=False)
    _reported: int = field(default=0, repr=False)

    def __post_init__(self) -> None:
        if not self.max_rate_hz > 0:
            raise ValueError(f"max_rate_hz must be > 0, got {self.max_rate_hz}")
        self._min_ns = round(1e9 / self.max_rate_hz)

    def admit(self, t_ns: int) -> bool:
        if self._last_ns is not None and t_ns - self._last_ns < self._min_ns:
            self.refused += 1
            if t_ns - self._storm_last_ns > self.quiet_s * 1e9:
                self._storm_count = self._reported = 0
            self._storm_count += 1
            self._storm_last_ns = t_ns
            return False
        self._last_ns = t_ns
        return True

    def storm(self) -> str | None:
        """The current storm's message if it grew since the last call, else None."""
        if self._storm_count == self._reported:
            return None
        self._reported = self._storm_count
        return (
            f"trigger storm: {self._storm_count} trigger(s) closer than {self._min_ns / 1e6:.1f}"
            f" ms (the device fires at most {self.max_rate_hz:g} Hz) refused, not recorded"
        )


class LslTriggers:
    """Triggers from an LSL marker stream named ``trigger_stream`` (each sample a pulse, at its
    LSL timestamp); the enable line an LSL marker outlet ``enable_stream``. pylsl is imported
    here only."""

    def __init__(self, trigger_stream: str, enable_stream: str) -> None:
        import pylsl

        self._lsl = pylsl
        self.trigger_stream = trigger_stream
        info = pylsl.StreamInfo(
            enable_stream,
            "Markers",
            1,
            pylsl.IRREGULAR_RATE,
            pylsl.cf_string,
            f"{enable_stream}_tmsbot",
        )
        self._outlet = pylsl.StreamOutlet(info)
        # Resolves in the background: poll() never waits for the trigger stream to appear.
        self._resolver = pylsl.ContinuousResolver(prop="name", value=trigger_stream)
        self._inlet = None
        self._correction_s = 0.0
        self._enabled: bool | None = None

    def _connect(self) -> None:
        found = self._resolver.results()
        if found:
            self._inlet = self._lsl.StreamInlet(found[0])
            self._inlet.open_stream(timeout=2.0)
            # The sender's clock offset, once (a round trip; it may time out: then none).
            try:
                self._correction_s = self._inlet.time_correction(timeout=1.0)
            except self._lsl.util.TimeoutError:
                self._correction_s = 0.0

    def set_enabled(self, enabled: bool) -> None:
        if enabled != self._enabled:
            self._enabled = enabled
            self._outlet.push_sample(["enable" if enabled else "disable"])

    def poll(self) -> list[int]:
        """Wall-clock stamps (ns) of the triggers received since the last call."""
        if self._inlet is None:
            self._connect()
            if self._inlet is None:
                return []
        _, stamps = self._inlet.pull_chunk(timeout=0.0)
        if not stamps:
            return []
        # LSL stamps are the sender's local_clock(); the correction maps them to ours.
        offset_s = time.time() - self._lsl.local_clock() + self._correction_s
        return [round((t + offset_s) * 1e9) for t in stamps]

    def close(self) -> None:
        if self._inlet is not None:
            self._inlet.close_stream()
        self._inlet = self._outlet = self._resolver = None


class SerialTriggers:
    """Triggers as bytes on a serial line (a TTL-to-serial box sends one per pulse), stamped
    when read; the enable line is the port's DTR. pyserial is imported here only."""

    def __init__(self, port: str) -> None:
        import serial

        self._serial = serial.Serial(port, baudrate=115200, timeout=0)
        #: False once the port turned out to have no DTR line (a pseudo-terminal).
        self.enable_line = True
        self._enabled: bool | None = None
        self.set_enabled(False)

    def set_enabled(self, enabled: bool) -> None:
        if enabled == self._enabled or not self.enable_line:
            return
        self._enabled = enabled
        try:
            self._serial.dtr = enabled
        except OSError as error:
            if error.errno != errno.ENOTTY:
                raise
            self.enable_line = False
            log.warning(
                "event=no_enable_line port=%s: pulses fired while disabled are still "
                "recorded as off target",
                self._serial.port,
            )

    def poll(self) -> list[int]:
        n = self._serial.in_waiting
        if not n:
            return []
        t_ns = time.time_ns()
        return [t_ns] * len(self._serial.read(n))

    def close(self) -> None:
        self._serial.close()
