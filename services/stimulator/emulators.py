"""Emulators of the Magstim and MagVenture serial protocols on a pseudo-terminal, standing in
for the devices in tests (as the UR emulator stands in for the arm's controller).

Each emulator is a pure protocol handler (``reply(command) -> bytes``, clocked by the caller)
and :class:`PtyDevice` runs one on a pty's master side in a thread; the backend opens the
slave's path as it would open ``/dev/ttyUSB0``. What they model, from the drivers' code:

- Magstim (magpy ``magstim.py``, 200^2 base class): commands of one command byte, data
  bytes and a CRC (``~sum & 0xff``); ``Q@``/``R@`` remote control on/off, ``EB``/``EA`` arm/
  disarm, ``EH`` fire, ``@NNN`` power, ``J@`` parameters; replies echo the command byte, then
  the instrument status byte (bit 0 standby, 1 armed, 2 ready, 3 coil present, 7 remote),
  data and a CRC; ``?`` for an unknown command or bad CRC, ``S`` in second place for a
  command that conflicts with the state (fire while disarmed or recharging).
- MagVenture (magicpy ``magicpy.py``): frames ``FE len cmd.. crc FF`` with a Dallas/Maxim
  CRC-8 over the command bytes; ``00`` status (13-byte reply), ``01 aa`` amplitude, ``02 01``
  / ``02 00`` enable/disable (the X100 answers three 8-byte replies), ``03 01`` fire (replies
  the realised di/dt).

What only the real devices have is listed in ``backend_magstim.py`` and
``backend_magventure.py``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field


def magstim_crc(data: bytes) -> int:
    return ~sum(data) & 0xFF


@dataclass
class MagstimEmulator:
    """A Magstim 200^2's serial protocol; ``recharge_s`` after each pulse it is not ready."""

    arm_delay_s: float = 0.05
    recharge_s: float = 0.2
    power: int = 30
    armed: bool = False
    remote: bool = False
    ready_at_s: float = 0.0
    pulses: list[tuple[float, int]] = field(default_factory=list)

    @staticmethod
    def command_length(first: int) -> int:
        return 5 if first == ord("@") else 3

    def _status(self, t_s: float) -> int:
        ready = self.armed and t_s >= self.ready_at_s
        return self.armed << 1 | ready << 2 | 1 << 3 | self.remote << 7 | (not self.armed)

    def _ok(self, cmd: int, t_s: float, data: bytes = b"") -> bytes:
        body = bytes([cmd, self._status(t_s)]) + data
        return body + bytes([magstim_crc(body)])

    def _conflict(self, cmd: int) -> bytes:
        body = bytes([cmd]) + b"S"
        return body + bytes([magstim_crc(body)])

    def reply(self, command: bytes, t_s: float) -> bytes:
        if magstim_crc(command[:-1]) != command[-1]:
            return b"?"
        cmd, data = command[0], command[1:-1]
        if cmd == ord("Q"):
            self.remote = True
        elif cmd == ord("R"):
            self.remote = self.armed = False
        elif cmd == ord("E") and data == b"B":
            if not self.armed:
                self.armed, self.ready_at_s = True, t_s + self.arm_delay_s
        elif cmd == ord("E") and data == b"A":
            self.armed = False
        elif cmd == ord("E") and data == b"H":
            if not self.armed or t_s < self.ready_at_s:
                return self._conflict(cmd)
            self.pulses.append((t_s, self.power))
            self.ready_at_s = t_s + self.recharge_s
        elif cmd == ord("@") and data.isdigit() and 0 <= int(data) <= 100:
            self.power = int(data)
        elif cmd == ord("J"):
            return self._ok(cmd, t_s, f"{self.power:03d}".encode() + b"000000")
        else:
            return b"?"
        return self._ok(cmd, t_s)


def maxim_crc8(data: bytes) -> int:
    """Dallas/Maxim CRC-8 (reflected polynomial 0x8C, initial 0)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8C if crc & 1 else crc >> 1
    return crc


@dataclass
class MagVentureEmulator:
    """A MagPro X100's serial protocol (standard mode, biphasic)."""

    amplitude: int = 0
    enabled: bool = False
    didt_per_pct: float = 1.4
    pulses: list[tuple[float, int]] = field(default_factory=list)
    bad_frames: int = 0

    def _mode_byte(self) -> int:
        # bits (MSB first): model 3 (X100 = 1), status 1, waveform 2 (biphasic = 1), mode 2.
        return 0b001 << 5 | self.enabled << 4 | 0b01 << 2 | 0b00

    def _frame(self, body: bytes) -> bytes:
        return bytes([0xFE, len(body)]) + body + bytes([maxim_crc8(body), 0xFF])

    def _short(self, kind: int, a: int, b: int) -> bytes:
        return self._frame(bytes([kind, a, b, self._mode_byte()]))

    def reply(self, frame: bytes, t_s: float) -> bytes:
        """The reply to one whole frame (``FE len cmd.. crc FF``); b"" to a bad frame."""
        body = frame[2:-2]
        if (
            frame[0] != 0xFE
            or frame[-1] != 0xFF
            or frame[1] != len(body)
            or (maxim_crc8(body) != frame[-2])
        ):
            self.bad_frames += 1
            return b""
        cmd = body[0]
        if cmd == 0x00:
            data = bytes([self._mode_byte(), 0x01, 0x02, 0x03, 25, 73, self.amplitude, 0])
            return self._frame(bytes([0x00]) + data)
        if cmd == 0x01 and len(body) >= 2 and body[1] <= 100:
            self.amplitude = body[1]
            return self._short(0x01, self.amplitude, 0)
        if cmd == 0x02 and len(body) == 2:
            self.enabled = body[1] == 0x01
            if self.enabled:  # status, coil (temperature, type), status
                return (self._short(0x01, self.amplitude, 0) + self._short(0x03, 25, 73)
                        + self._short(0x01, self.amplitude, 0))  # fmt: skip
            return self._short(0x01, self.amplitude, 0)
        if cmd == 0x03 and self.enabled:
            self.pulses.append((t_s, self.amplitude))
            didt = min(254, round(self.amplitude * self.didt_per_pct))
            return self._short(0x02, didt, 0)
        self.bad_frames += 1
        return b""


class PtyModemLines:
    """A pseudo-terminal has no modem control lines: pyserial's RTS/DTR ioctls fail on it
    (ENOTTY), and magpy sets RTS at the start of its serial process. Inside this context
    (a forked child inherits it) pyserial's line updates on a pty are recorded in
    ``lines[port] = {"rts": bool, "dtr": bool}`` instead, where an emulator (or a test) can
    read them; on a real port the patched calls still reach the device."""

    def __init__(self) -> None:
        self.lines: dict[str, dict[str, bool]] = {}

    def __enter__(self) -> PtyModemLines:
        import serial.serialposix as posix

        self._posix = posix
        self._saved = (posix.Serial._update_rts_state, posix.Serial._update_dtr_state)
        lines = self.lines

        def patched(name: str, original):
            def update(port) -> None:
                try:
                    original(port)
                except OSError as error:
                    if error.errno != errno.ENOTTY:
                        raise
                    state = port._rts_state if name == "rts" else port._dtr_state
                    lines.setdefault(port.port, {})[name] = bool(state)

            return update

        posix.Serial._update_rts_state = patched("rts", self._saved[0])
        posix.Serial._update_dtr_state = patched("dtr", self._saved[1])
        return self

    def __exit__(self, *exc: object) -> None:
        self._posix.Serial._update_rts_state, self._posix.Serial._update_dtr_state = self._saved


class PtyDevice:
    """Runs an emulator on a pseudo-terminal in a thread: ``path`` is the port to open.
    :meth:`unplug` closes the master side (the backend's next read or write fails, as with a
    pulled cable); :meth:`close` stops the thread."""

    def __init__(self, emulator) -> None:
        self.emulator = emulator
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _frames(self, buffer: bytearray):
        """Whole commands at the start of ``buffer`` (taken out of it)."""
        emu = self.emulator
        while buffer:
            if isinstance(emu, MagstimEmulator):
                n = emu.command_length(buffer[0])
            else:
                if buffer[0] != 0xFE:
                    del buffer[0]
                    continue
                if len(buffer) < 2:
                    return
                n = buffer[1] + 4
            if len(buffer) < n:
                return
            frame = bytes(buffer[:n])
            del buffer[:n]
            yield frame

    def _run(self) -> None:
        buffer = bytearray()
        while not self._stop.is_set():
            try:
                if not select.select([self._master], [], [], 0.05)[0]:
                    continue
                chunk = os.read(self._master, 256)
            except (OSError, ValueError):  # closed by unplug()
                return
            buffer += chunk
            for frame in self._frames(buffer):
                answer = self.emulator.reply(frame, time.monotonic())
                if answer:
                    os.write(self._master, answer)

    def unplug(self) -> None:
        # The thread first: a select() in progress holds the master open past its close.
        self._stop.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1

    def close(self) -> None:
        if self._master >= 0:
            self.unplug()
