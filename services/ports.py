"""Loopback ports for a run of the stack: the demo's router, UR emulators, tests and benchmarks."""

from __future__ import annotations

import random
import socket


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the OS picks it; another process may take it
    before it is bound again, so bind soon)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The ports a UR controller serves (RTDE, the real-time URScript interface, the dashboard);
#: the emulator binds the same ones, on its own loopback address.
UR_CONTROLLER_PORTS = (30004, 30003, 29999)


def free_loopback_host(ports: tuple[int, ...] = UR_CONTROLLER_PORTS, tries: int = 50) -> str:
    """A ``127.x.y.z`` address on which all of ``ports`` are free (for one more UR emulator).

    Raises
    ------
    RuntimeError
        If ``tries`` random loopback addresses all had one of ``ports`` taken.
    """
    for _ in range(tries):
        host = f"127.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(2, 254)}"
        try:
            for port in ports:
                with socket.create_server((host, port)):
                    pass
        except OSError:
            continue
        return host
    raise RuntimeError(f"no loopback address with ports {ports} free after {tries} tries")
