"""Tests of services/stimulator/cli.py: check, emulate (through the real magicpy)."""

import subprocess
import time

import pytest

from support import tmsbot_command


def run(*args, timeout=60):
    return subprocess.run([*tmsbot_command(), "stimulator", *args], capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip


def test_check_accepts_and_refuses_with_the_reason():
    ok = run("check", "itbs", "--intensity", "60")
    assert ok.returncode == 0 and "ok: itbs 600 pulses at 60 %MSO" in ok.stdout
    refused = run("check", "rtms10", "--intensity", "50", "--backend", "magstim")
    assert refused.returncode == 1
    assert "refused: protocol 'rtms_10hz' asks 10 Hz; Magstim 200^2 (model) fires at most 1 Hz" in (
        refused.stderr
    )


def test_emulate_serves_a_port_the_magventure_backend_drives(processes):
    pytest.importorskip("magicpy")
    from tmsbot.services.stimulator.backend_magventure import MagVentureBackend

    proc = processes.tmsbot("stimulator", "emulate", "magventure", "--seconds", "4", text=True)
    port = proc.stdout.readline().strip().removeprefix("port=")
    backend = MagVentureBackend(port, reply_wait_s=0.05)
    try:
        backend.connect(0)
        backend.arm(time.time_ns())
        backend.set_intensity(30, time.time_ns())
        backend.fire(time.time_ns())
        time.sleep(0.1)
    finally:
        backend.close()
    out, _ = proc.communicate(timeout=15)
    assert "pulses=1" in out
