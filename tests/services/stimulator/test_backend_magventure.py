"""Tests of services/stimulator/backend_magventure.py through the real magicpy, against the
MagVenture serial-protocol emulator on a pseudo-terminal (services/stimulator/emulators.py)."""

import time

import pytest
import serial

from tmsbot.services.stimulator.device import StimulatorError
from tmsbot.services.stimulator.emulators import (
    MagVentureEmulator,
    PtyDevice,
    PtyModemLines,
    maxim_crc8,
)

magicpy = pytest.importorskip("magicpy")

from tmsbot.services.stimulator.backend_magventure import MagVentureBackend  # noqa: E402


@pytest.fixture
def device():
    pty = PtyDevice(MagVentureEmulator())
    try:
        with PtyModemLines():
            yield pty
    finally:
        pty.close()


def test_our_crc_is_magicpys():
    for command in (["01", "32"], ["02", "01"], ["03", "01"], ["00"], ["09", "00", "05"]):
        ours = maxim_crc8(bytes(int(c, 16) for c in command))
        assert ours == int(magicpy.MagVenture.calc_crc(command), 16)


def test_enable_set_amplitude_fire_and_disable_through_magicpy(device):
    emu = device.emulator
    backend = MagVentureBackend(device.path, reply_wait_s=0.02)
    try:
        backend.connect(0)
        status = backend.status()
        assert status["Model"] == "X100" and status["Status"] == "Disabled"
        backend.arm(time.time_ns())
        backend.set_intensity(37, time.time_ns())
        assert emu.enabled and emu.amplitude == 37
        for _ in range(3):
            backend.fire(time.time_ns())
            time.sleep(0.02)
        deadline = time.monotonic() + 2
        while len(emu.pulses) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [a for _, a in emu.pulses] == [37, 37, 37]
        backend.disarm(0)
        assert not emu.enabled and emu.bad_frames == 0
    finally:
        backend.close()


def test_a_device_that_does_not_answer_and_a_lost_link_are_errors(device):
    backend = MagVentureBackend(device.path, reply_wait_s=0.02)
    backend._device.port.timeout = 0.2
    try:
        backend.connect(0)
        device.emulator.reply = lambda frame, t_s: b""  # a device that stopped answering
        with pytest.raises(StimulatorError, match="enable failed: Empty"):
            backend.arm(0)
        device.unplug()  # the line hangs up: the next write fails
        with pytest.raises(serial.SerialException, match="Input/output error"):
            backend.fire(0)
    finally:
        backend.close()


def test_no_port_is_a_clear_error():
    with pytest.raises(StimulatorError, match="serial_port is not set"):
        MagVentureBackend("")
