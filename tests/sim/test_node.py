"""Tests of sim/node.py: a real simulator process on the bus, and who may read its truth."""

import ast
import asyncio
import json
import time
from pathlib import Path

import numpy as np
import pytest

from tmsbot.schemas import (
    CameraIntrinsics,
    DepthFrame,
    Health,
    InfraredFrame,
    JointState,
    OperatorRequest,
    SafetyEvent,
    ServoCommand,
    SimTruth,
)
from tmsbot.services.bus import Bus
from tmsbot.sim.world import Q_HOME

from support import REPO

pytestmark = pytest.mark.slow


async def rate_hz(sub, seconds: float) -> float:
    await sub.get(timeout=30)
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < seconds:
        await sub.get(timeout=2)
        n += 1
    return n / (time.monotonic() - t0)


def test_sim_process_streams_moves_and_refuses(listen_settings, port, processes):
    async def main():
        async with Bus(listen_settings, "test") as bus:
            depth = bus.subscribe("sim/depth", DepthFrame)
            ir = bus.subscribe("sim/ir", InfraredFrame)
            state = bus.subscribe("sim/joint_state", JointState)
            truth = bus.subscribe("sim/truth/state", SimTruth)
            safety = bus.subscribe("sim/safety", SafetyEvent)
            health = bus.subscribe("sim/health", Health)
            servo = bus.publisher("robot_driver/servo")
            requests = bus.publisher("operator/request")
            proc = processes.tmsbot(
                "run", "sim", "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0"
            )

            # Streams: depth at the camera rate with intrinsics, joint state at 125 Hz.
            assert 25 <= await rate_hz(depth, 2.0) <= 35
            assert 100 <= await rate_hz(state, 1.0) <= 135, proc.pid
            frame = await depth.get(timeout=2)
            assert (frame.width, frame.height, frame.encoding) == (512, 424, "16UC1")
            assert isinstance(frame.intrinsics, CameraIntrinsics)
            assert frame.header.source_stamp_ns == frame.header.stamp_ns
            valid = frame.to_array() > 0
            assert 2_000 < valid.sum() < 100_000  # the head (and coil), not an empty frame
            t = await truth.get(timeout=2)
            assert t.coil_error_mm is not None and t.T_base_target is not None
            np.testing.assert_allclose((await state.get(timeout=1)).position_rad, Q_HOME, atol=1e-6)

            def command(q, **kw):
                servo.put(
                    ServoCommand(
                        header=servo.header(time.time_ns(), "joints"),
                        position_rad=tuple(float(x) for x in q),
                        **kw,
                    )
                )

            # A small step is followed within the controller's limits.
            q_goal = Q_HOME + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.05])
            for _ in range(40):
                command(q_goal)
                await asyncio.sleep(0.008)
            await asyncio.sleep(0.3)
            np.testing.assert_allclose((await state.get(timeout=1)).position_rad, q_goal, atol=1e-4)

            # A jump beyond what the speed limit allows: protective stop, no motion.
            before = np.asarray((await state.get(timeout=1)).position_rad)
            command(q_goal + np.array([1.5, 0, 0, 0, 0, 0]))
            event = await safety.get(timeout=3)
            assert (event.kind, event.action) == ("protective_stop", "stop")
            await asyncio.sleep(0.3)
            after = await state.get(timeout=1)
            assert after.protective_stop
            np.testing.assert_allclose(after.position_rad, before, atol=1e-9)
            # Out-of-limit targets are refused the same way and nothing moves.
            command(q_goal, reset_protective_stop=True)
            resumed = await safety.get(timeout=3)
            assert resumed.action == "resume"
            await asyncio.sleep(0.2)
            # Out-of-limit joints never reach the arm: the schema refuses them at decode (a
            # ServoCommand of 7 rad cannot even be built, so it is sent as a plain client would).
            valid = ServoCommand(
                header=servo.header(time.time_ns(), "joints"), position_rad=tuple(q_goal)
            )
            raw = json.loads(valid.to_json())
            raw["position_rad"] = [7.0] * 6
            servo.put_raw(json.dumps(raw).encode())
            deadline = time.monotonic() + 5
            invalid = 0
            while invalid == 0 and time.monotonic() < deadline:
                beat = await health.get(timeout=3)
                invalid = beat.invalid.get(servo.key_expr, 0)
            assert invalid >= 1, "the sim did not count the out-of-limit set-point"
            np.testing.assert_allclose((await state.get(timeout=1)).position_rad, q_goal, atol=1e-4)
            assert not (await state.get(timeout=1)).protective_stop

            # The operator's requests: head motion starts from where the head is, smoothly.
            head0 = (await truth.get(timeout=2)).T_base_head.to_matrix()
            requests.put(
                OperatorRequest(
                    header=requests.header(time.time_ns(), "base"),
                    action="head_motion",
                    detail="random_smooth",
                )
            )
            await asyncio.sleep(2.0)
            poses = []
            for _ in range(10):
                poses.append((await truth.get(timeout=1)).T_base_head.to_matrix())
            moved_mm = 1000 * np.linalg.norm(poses[-1][:3, 3] - head0[:3, 3])
            assert moved_mm > 0.5
            steps_mm = [
                1000 * np.linalg.norm(b[:3, 3] - a[:3, 3])
                for a, b in zip(poses[:-1], poses[1:], strict=True)
            ]
            assert max(steps_mm) < 30 / 30 * 1.5 + 0.1  # <= 30 mm/s at 30 Hz, with slack

            # Tool swap: the board shows in infrared at ~10 Hz.
            requests.put(
                OperatorRequest(
                    header=requests.header(time.time_ns(), "base"),
                    action="mount_tool",
                    detail="board",
                )
            )
            await asyncio.sleep(2.0)
            assert 7 <= await rate_hz(ir, 2.0) <= 13
            t = await truth.get(timeout=2)
            assert t.coil_error_mm is None  # no coil, no coil error
            assert proc.poll() is None

    asyncio.run(main())


def subscribed_truth_keys(path: Path) -> bool:
    """Does this module subscribe to (or name) a ``sim/truth`` key?"""
    tree = ast.parse(path.read_text())
    return any(
        isinstance(node, ast.Constant) and isinstance(node.value, str) and "sim/truth" in node.value
        for node in ast.walk(tree)
    )


def test_only_recorder_report_and_the_operator_read_ground_truth():
    """Truth is for evaluation: no service of the loop may look at it."""
    allowed = {
        "schemas/keys.py",  # declares it
        "services/recorder/report_data.py",  # collects it for the report
        "services/recorder/play.py",  # can skip it on playback
        "services/recorder/cli.py",  # the play command's --skip-truth
        "services/recorder/foxglove.py",  # draws the true frames beside the tracked ones
        "services/recorder/export_ros2.py",  # exports the true frames of a recording
        "services/recorder/force_report.py",  # evaluates the contact force against the truth
        "services/recorder/pulse_report.py",  # scores each pulse's coil error against it
        "services/recorder/navigation_report.py",  # scores the registration and the plan
        "services/demo/operator.py",  # the neuronavigation stand-in, once, at teach time
    }
    readers = set()
    for path in list((REPO / "services").rglob("*.py")) + list((REPO / "schemas").rglob("*.py")):
        if subscribed_truth_keys(path):
            readers.add(str(path.relative_to(REPO)))
    assert readers <= allowed, f"ground truth read by {sorted(readers - allowed)}"


def test_sim_process_in_the_clinic_streams_whole_frames_and_keeps_its_control_rate(
    listen_settings, port, processes
):
    async def main():
        async with Bus(listen_settings, "test") as bus:
            depth = bus.subscribe("sim/depth", DepthFrame)
            state = bus.subscribe("sim/joint_state", JointState)
            truth = bus.subscribe("sim/truth/state", SimTruth)
            processes.tmsbot(
                "run", "sim", "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0",
                "--set", "scene=clinic", "--set", "scene_seed=3", "--set", "noise=nominal",
            )  # fmt: skip
            frame = await depth.get(timeout=30)
            # The room fills the image: the frame is sent whole (no crop), nearly all measured.
            assert frame.roi is None
            assert (frame.to_array() > 0).mean() > 0.9
            # The frames go to a thread, the arm's control loop keeps (close to) its 125 Hz;
            # bounds loose for a shared machine.
            assert await rate_hz(depth, 2.0) >= 3  # 30 on a quiet machine, 9 at load 10
            assert await rate_hz(state, 1.0) >= 90
            t = await truth.get(timeout=2)
            assert t.T_base_head is not None and t.coil_error_mm is not None

    asyncio.run(main())
