"""Two machines on one: sessions that meet only through a router process on loopback.

Each side is a zenoh *client* (clients never talk to each other directly and multicast is off),
so anything that crosses went through the ``tmsbot router`` process.
"""

from __future__ import annotations

import json
import os
import queue
import signal

import zenoh

from tmsbot.schemas.system import Health
from tmsbot.services.bus_config import BusSettings, zenoh_config

from support import wait_until


def _client(port: int) -> zenoh.Session:
    settings = BusSettings(
        mode="client", connect=[f"tcp/127.0.0.1:{port}"], listen=[], multicast_scouting=False
    )
    return zenoh.open(zenoh_config(settings))


def _router(processes, port: int):
    router = processes.tmsbot("router", "-l", f"tcp/127.0.0.1:{port}")
    import socket

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    assert wait_until(listening, 15), "router did not start"
    return router


def test_messages_cross_only_through_the_router(processes, port):
    router = _router(processes, port)
    received: queue.Queue = queue.Queue()
    with _client(port) as camera_pc, _client(port) as robot_pc:
        robot_pc.declare_subscriber("tmsbot/bench/**", lambda s: received.put(str(s.key_expr)))
        pub = camera_pc.declare_publisher("tmsbot/bench/head_tracker/pose")

        def crossed() -> bool:
            pub.put(b"{}")
            try:
                return received.get(timeout=0.1) == "tmsbot/bench/head_tracker/pose"
            except queue.Empty:
                return False

        assert wait_until(crossed, 10)

        os.killpg(router.pid, signal.SIGKILL)
        router.wait(5)
        wait_until(lambda: False, 0.5)  # let in-flight samples land
        while not received.empty():
            received.get_nowait()
        for _ in range(20):
            pub.put(b"{}")
        assert wait_until(lambda: not received.empty(), 1.5) is False


def test_ik_solver_process_heartbeat_crosses_to_the_other_side(processes, port):
    _router(processes, port)
    env = {
        "TMSBOT_BUS_MODE": "client",
        "TMSBOT_BUS_CONNECT": json.dumps([f"tcp/127.0.0.1:{port}"]),
        "TMSBOT_BUS_LISTEN": "[]",
        "TMSBOT_BUS_MULTICAST_SCOUTING": "false",
    }
    solver = processes.tmsbot("run", "ik-solver", env=env)
    beats: queue.Queue = queue.Queue()
    with _client(port) as other_pc:
        other_pc.declare_subscriber(
            "tmsbot/bench/ik_solver/health", lambda s: beats.put(s.payload.to_bytes())
        )
        health = Health.from_json(beats.get(timeout=20))
    assert health.service == "ik-solver"
    assert health.pid == solver.pid
