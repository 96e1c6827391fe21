"""How soon a consumer takes a key from a producer's successor after the producer is SIGKILLed.

A producer process (a bus of the robot driver's, publishing ``robot_driver/joint_state`` at
100 Hz) is killed with SIGKILL while this process's subscription is locked to it, and a new one
started at once; measured per run: kill -> the old session's liveliness token withdrawn here,
kill -> the successor's first message admitted, and the successor's messages refused meanwhile
(``second_publisher``; none expected once its token is gone). Loopback, a router of our own.

    python tests/bench/producer_takeover.py [--runs 5]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np

from tmsbot.schemas import JointState
from tmsbot.services.bus import Bus, BusSettings

PRODUCER = """
import asyncio, sys, time
from tmsbot.schemas import JointState
from tmsbot.services.bus import Bus, BusSettings

async def main():
    settings = BusSettings(connect=[sys.argv[1]], listen=[], multicast_scouting=False)
    async with Bus(settings, "robot-driver") as bus:
        pub = bus.publisher("robot_driver/joint_state")
        print("up", flush=True)
        while True:
            pub.put(JointState(header=pub.header(time.time_ns(), "joints"),
                               position_rad=(0.1, 0, 0, 0, 0, 0)))
            await asyncio.sleep(0.01)

asyncio.run(main())
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_producer(endpoint: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", PRODUCER, endpoint], stdout=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    assert proc.stdout.readline().strip() == "up"
    return proc


async def one_run(bus: Bus, sub, endpoint: str) -> dict[str, float]:
    old = start_producer(endpoint)
    while sub.admission.lock.owner is None or not bus.sessions.has_token(sub.admission.lock.owner):
        await sub.get(timeout=10)
    old_zid = sub.admission.lock.owner
    refused_before = bus.counters.snapshot()["refused"].get(sub.key_expr, {})
    killed = time.monotonic()
    os.killpg(old.pid, signal.SIGKILL)
    old.wait()
    new = start_producer(endpoint)
    token_gone_s = None
    try:
        while True:
            if token_gone_s is None and not bus.sessions.has_token(old_zid):
                token_gone_s = time.monotonic() - killed
            message = await sub.get(timeout=10)
            if sub.admission.lock.owner != old_zid and message is not None:
                taken_s = time.monotonic() - killed
                break
        refused = bus.counters.snapshot()["refused"].get(sub.key_expr, {})
        second = refused.get("second_publisher", 0) - refused_before.get("second_publisher", 0)
    finally:
        os.killpg(new.pid, signal.SIGKILL)
        new.wait()
    await asyncio.sleep(0.5)  # the last session's token goes before the next run
    return {"token_gone_s": token_gone_s, "taken_s": taken_s, "refused_meanwhile": second}


async def main(runs: int) -> dict:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = BusSettings(connect=[], listen=[endpoint], multicast_scouting=False)
    results = []
    async with Bus(settings, "consumer") as bus:
        sub = bus.subscribe("robot_driver/joint_state", JointState)
        for _ in range(runs):
            results.append(await one_run(bus, sub, endpoint))
    taken = np.array([r["taken_s"] for r in results])
    gone = np.array([r["token_gone_s"] or np.nan for r in results])
    return {
        "runs": runs,
        "what": "SIGKILL of the producer -> its successor's first message admitted (s)",
        "taken_s_median": round(float(np.median(taken)), 3),
        "taken_s_max": round(float(taken.max()), 3),
        "token_gone_s_max": round(float(np.nanmax(gone)), 3),
        "refused_meanwhile": [r["refused_meanwhile"] for r in results],
        "load_1min": round(os.getloadavg()[0], 1),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    print(json.dumps(asyncio.run(main(parser.parse_args().runs))))
