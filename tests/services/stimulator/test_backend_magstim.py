"""Tests of services/stimulator/backend_magstim.py through the real magpy-tms, against the
Magstim serial-protocol emulator on a pseudo-terminal (services/stimulator/emulators.py)."""

import time

import pytest

from tmsbot.services.stimulator.device import StimulatorError
from tmsbot.services.stimulator.emulators import (
    MagstimEmulator,
    PtyDevice,
    PtyModemLines,
    magstim_crc,
)

pytest.importorskip("magpy.magstim")

from tmsbot.services.stimulator.backend_magstim import MagstimBackend  # noqa: E402


@pytest.fixture
def device():
    pty = PtyDevice(MagstimEmulator(arm_delay_s=0.05, recharge_s=0.2))
    try:
        with PtyModemLines():
            yield pty
    finally:
        pty.close()


def test_emulator_answers_as_magpy_expects():
    emu = MagstimEmulator()
    q = b"Q@" + bytes([magstim_crc(b"Q@")])
    reply = emu.reply(q, 0.0)
    assert reply[0] == ord("Q") and reply[1] >> 7 == 1 and reply[2] == magstim_crc(reply[:2])
    assert emu.reply(b"Q@\x00", 0.0) == b"?"  # bad CRC


def test_arm_set_power_fire_and_refusals_through_magpy(device):
    emu = device.emulator
    backend = MagstimBackend(device.path)
    try:
        backend.connect(0)
        assert emu.remote
        # Fire before arming: the device says the command conflicts; magpy reports it.
        with pytest.raises(StimulatorError, match="fire refused: COMMAND_CONFLICT_ERR"):
            backend.fire(0)
        backend.arm(time.time_ns())
        backend.set_intensity(42, time.time_ns())
        assert emu.armed and emu.power == 42
        time.sleep(0.06)
        assert backend.status()["ready"] == 1
        stamp = backend.fire(time.time_ns())
        assert len(emu.pulses) == 1 and emu.pulses[0][1] == 42
        assert abs(stamp - time.time_ns()) < 1e9
        # Recharging: the emulated device refuses a second pulse 0.2 s later.
        with pytest.raises(StimulatorError, match="COMMAND_CONFLICT_ERR"):
            backend.fire(time.time_ns())
        with pytest.raises(StimulatorError, match="PARAMETER_RANGE_ERR"):
            backend.set_intensity(120, 0)
        backend.disarm(0)
        assert not emu.armed
    finally:
        backend.close()


def test_a_lost_link_fails_the_next_command_within_the_timeout(device):
    """The emulator stops answering (magpy's forked serial process keeps a copy of the pty's
    master, so the line never hangs up: as a serial adapter whose cable was pulled)."""
    backend = MagstimBackend(device.path, timeout_s=0.5)
    try:
        backend.connect(0)
        backend.arm(time.time_ns())
        device.unplug()
        t0 = time.monotonic()
        with pytest.raises(StimulatorError, match="no reply within 0.5 s|serial link lost"):
            backend.fire(time.time_ns())
        assert time.monotonic() - t0 < 2.0
    finally:
        backend.close()


def test_no_port_is_a_clear_error():
    with pytest.raises(StimulatorError, match="serial_port is not set"):
        MagstimBackend("")
