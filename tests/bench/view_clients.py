"""What each Foxglove subprotocol costs ``tmsbot view``: CPU of the view process, and per client
the messages, bytes and delay (view's bus arrival -> client receipt) with no client, one
``foxglove.sdk.v1`` client (foxglove-sdk's server, behind the front's byte copy), one
``foxglove.websocket.v1`` client (our server on the websockets library), and both at once.

The view, the simulator and the camera run as real processes on a loopback bus; each client
subscribes to every channel (clouds, depth and IR images included) and only counts what it
receives. The delay is the client's clock at receipt minus the message's log time, which the
view sets to the sample's arrival from the bus, so it includes the pump's period (1/30 s).
Prints one JSON object.

    python tests/bench/view_clients.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import psutil
import websockets

from tmsbot.services.ports import free_port
from tmsbot.services.view import ws_protocol as wsp

PHASES = {
    "none": (),
    "sdk": ("foxglove.sdk.v1",),
    "websocket_v1": (wsp.SUBPROTOCOL,),
    "both": ("foxglove.sdk.v1", wsp.SUBPROTOCOL),
}
WARMUP_S = 25.0


def tmsbot(*args: str, env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tmsbot.services.cli", *args],
        env=dict(os.environ, PYTHONUNBUFFERED="1", **env),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


async def client(url: str, subprotocol: str, seconds: float) -> dict:
    """Subscribe to every channel for ``seconds``; messages, MB and delays received."""
    delays_ms, n_bytes = [], 0
    async with websockets.connect(url, subprotocols=[subprotocol], max_size=None) as ws:
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        next_id = 0
        while loop.time() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), max(0.01, end - loop.time()))
            except TimeoutError:
                break
            now_ns = time.time_ns()
            if isinstance(frame, str):
                message = json.loads(frame)
                if message["op"] == "advertise":
                    subscriptions = []
                    for channel in message["channels"]:
                        subscriptions.append({"id": next_id, "channelId": channel["id"]})
                        next_id += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                continue
            _, log_time_ns, payload = wsp.parse_message_data(frame)
            n_bytes += len(frame)
            delays_ms.append((now_ns - log_time_ns) / 1e6)
    d = np.asarray(delays_ms)
    return {
        "subprotocol": subprotocol,
        "messages_per_s": round(len(d) / seconds, 1),
        "mb_per_s": round(n_bytes / seconds / 1e6, 2),
        "delay_p50_ms": round(float(np.percentile(d, 50)), 2) if d.size else None,
        "delay_p99_ms": round(float(np.percentile(d, 99)), 2) if d.size else None,
    }


async def phase(url: str, view: psutil.Process, subprotocols, seconds: float) -> dict:
    before, t0 = view.cpu_times(), time.monotonic()
    if subprotocols:
        results = await asyncio.gather(*(client(url, s, seconds) for s in subprotocols))
    else:
        results = []
        await asyncio.sleep(seconds)
    after, wall_s = view.cpu_times(), time.monotonic() - t0
    cpu_s = (after.user - before.user) + (after.system - before.system)
    return {"view_cpu_percent": round(100 * cpu_s / wall_s, 1), "clients": results}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each phase")
    args = parser.parse_args()
    bus_port, ws_port = free_port(), free_port()
    bus_env = {
        "TMSBOT_BUS_CONNECT": json.dumps([f"tcp/127.0.0.1:{bus_port}"]),
        "TMSBOT_BUS_MULTICAST_SCOUTING": "false",
    }
    processes = [
        tmsbot(
            "view",
            "--port",
            str(ws_port),
            "-l",
            f"tcp/127.0.0.1:{bus_port}",
            env={"TMSBOT_BUS_CONNECT": "[]", "TMSBOT_BUS_MULTICAST_SCOUTING": "false"},
        ),
        tmsbot("run", "sim", env=bus_env),
        tmsbot("run", "camera", env=bus_env),
    ]
    try:
        time.sleep(WARMUP_S)  # imports, the simulator's first frames, the camera's relay
        view = psutil.Process(processes[0].pid)
        url = f"ws://127.0.0.1:{ws_port}"
        results = {
            name: asyncio.run(phase(url, view, subprotocols, args.seconds))
            for name, subprotocols in PHASES.items()
        }
    finally:
        for proc in processes:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    print(
        json.dumps(
            {
                "bench": "view_clients",
                "seconds_per_phase": args.seconds,
                "cpus": os.cpu_count(),
                "phases": results,
            }
        )
    )


if __name__ == "__main__":
    main()
