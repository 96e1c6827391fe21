"""A test publisher process: publishes a known sequence and prints every message it sent.

Usage: python publisher_script.py PORT chain N       (depth -> pose -> goal -> command chains)
       python publisher_script.py PORT steady SECONDS (depth frames at 200 Hz)
Each sent message is printed as one JSON line {"key", "payload"} (payload with sent_ns filled).
"""

from __future__ import annotations

import asyncio
import json
import sys
import time

import numpy as np

from tmsbot.schemas import CoilGoal, DepthFrame, HeadPose, JointCommand, Pose, now_ns
from tmsbot.services.bus import Bus, BusSettings


def emit(bus: Bus, pub, message) -> None:
    pub.put(message)
    print(json.dumps({"key": pub.key_expr, "payload": message.to_json().decode()}), flush=True)


async def wait_for_subscriber(bus: Bus, timeout_s: float = 20.0) -> None:
    probe = bus.session.declare_publisher(bus.key("camera/depth"))
    deadline = time.monotonic() + timeout_s
    while not probe.matching_status.matching:
        if time.monotonic() > deadline:
            raise SystemExit("no subscriber matched")
        await asyncio.sleep(0.05)
    probe.undeclare()
    await asyncio.sleep(0.2)


async def chain(bus: Bus, n: int) -> None:
    depth = bus.publisher("camera/depth")
    pose = bus.publisher("head_tracker/pose")
    goal = bus.publisher("motion_compensator/goal")
    command = bus.publisher("ik_solver/joint_command")
    image = np.arange(64 * 48, dtype=np.uint16).reshape(48, 64)
    eye = Pose.from_matrix(np.eye(4))
    for i in range(n):
        stamp = now_ns()
        emit(bus, depth, DepthFrame.from_array(depth.header(stamp, "cam", stamp), image))
        await asyncio.sleep(0.001)
        pose_header = pose.header(stamp, "cam", stamp)
        if i % 10 != 5:  # a lost pose every 10 frames: seq jumps, the report counts gaps
            emit(bus, pose, HeadPose(header=pose_header, state="TRACKING", T_cam_head=eye))
        await asyncio.sleep(0.001)
        emit(
            bus,
            goal,
            CoilGoal(header=goal.header(stamp, "base", stamp), T_base_coil=eye, T_flange_coil=eye),
        )
        await asyncio.sleep(0.001)
        emit(
            bus,
            command,
            JointCommand(
                header=command.header(stamp, "base", stamp), status="ok", position_rad=(0.0,) * 6
            ),
        )
        await asyncio.sleep(0.006)
    depth.put_raw(b'{"header": "not a header"}')  # one invalid payload
    print(json.dumps({"key": depth.key_expr, "payload": None}), flush=True)


async def steady(bus: Bus, seconds: float) -> None:
    depth = bus.publisher("camera/depth")
    image = np.random.default_rng(0).integers(0, 4000, size=(120, 160)).astype(np.uint16)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        stamp = now_ns()
        emit(bus, depth, DepthFrame.from_array(depth.header(stamp, "cam", stamp), image))
        await asyncio.sleep(0.005)


async def main() -> None:
    port, mode, amount = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    settings = BusSettings(connect=[f"tcp/127.0.0.1:{port}"], listen=[], multicast_scouting=False)
    async with Bus(settings, service="test-publisher") as bus:
        await wait_for_subscriber(bus)
        print(json.dumps({"ready": now_ns()}), flush=True)
        if mode == "chain":
            await chain(bus, int(amount))
        else:
            await steady(bus, amount)
        await asyncio.sleep(0.3)


if __name__ == "__main__":
    asyncio.run(main())
