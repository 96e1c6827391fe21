"""Tests of services/service.py: a service runs as its own process, beats, and stops on SIGTERM."""

import asyncio
import signal
import time

import pytest

from tmsbot.schemas import Health
from tmsbot.services.bus import Bus
from tmsbot.services.service import SERVICES, load_service


def test_service_process_heartbeat_and_sigterm(listen_settings, port, processes):
    async def main():
        async with Bus(listen_settings, "test") as bus:
            health = bus.subscribe("ik_solver/health", Health)
            proc = processes.tmsbot(
                "run", "ik-solver", "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0"
            )
            beat = await health.get(timeout=20)
            assert beat.service == "ik-solver" and beat.pid == proc.pid
            assert beat.state == "running" and beat.rss_bytes > 0
            second = await health.get(timeout=3)
            assert second.header.seq == beat.header.seq + 1
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            code = await asyncio.to_thread(proc.wait, 5)
            elapsed = time.monotonic() - t0
            assert code == 0, proc.stdout.read().decode()
            assert elapsed < 2.0, f"took {elapsed:.2f} s to stop"
            log = proc.stdout.read().decode()
            assert "event=service_stop service=ik-solver code=0" in log

    asyncio.run(main())


def test_unknown_service_is_refused():
    with pytest.raises(ValueError, match="unknown service 'nope'; known: sim"):
        load_service("nope")


def test_every_registered_service_names_a_module_path():
    for name, path in SERVICES.items():
        module, _, cls = path.partition(":")
        assert module.startswith("tmsbot.") and cls.endswith("Service"), name
