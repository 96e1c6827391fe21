"""Tests of services/motion_compensator/node.py: a real compensator process on the bus."""

import asyncio
import json
import time

import numpy as np
import pytest

from tmsbot.schemas import (
    CoilGoal,
    EStop,
    HeadPose,
    Pose,
    SafetyEvent,
    Target,
    Transform,
)
from tmsbot.schemas.geometry import pose_from_vector
from tmsbot.services.bus import Bus

from support import fixed_calibration

T_BASE_CAM = np.array([[0, 0, 1, -0.3], [-1, 0, 0, 0.6], [0, -1, 0, 0.4], [0, 0, 0, 1.0]])
T_CAM_HEAD = np.array([[1, 0, 0, 0.0], [0, 1, 0, 0.0], [0, 0, 1, 0.8], [0, 0, 0, 1.0]])
TARGET = (0.0, 0.0, 0.125, 1.0, 0.0, 0.0, 0.0)  # on the crown, coil z pointing down into the head


def calibration_json() -> str:
    return fixed_calibration(T_BASE_CAM).model_dump_json()


@pytest.mark.slow
def test_compensator_process_tracks_gates_and_stops(listen_settings, port, processes, tmp_path):
    calib = tmp_path / "calibration.json"
    calib.write_text(calibration_json())

    async def main():
        async with Bus(listen_settings, "test") as bus:
            goals = bus.subscribe("motion_compensator/goal", CoilGoal, latest=False)
            events = bus.subscribe("motion_compensator/safety", SafetyEvent)
            target = bus.subscribe("motion_compensator/target", Target)
            health = bus.subscribe("motion_compensator/health")
            pose_pub = bus.publisher("head_tracker/pose")
            estop_pub = bus.publisher("operator/estop")
            processes.tmsbot(
                "run", "motion-compensator",
                "--set", f"calibration_file={calib}",
                "--set", f"target_T_head_coil={json.dumps(TARGET)}",
                "--set", "initial_mode=track", "--set", "predict=false",
                "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0",
            )  # fmt: skip
            await health.get(timeout=20)
            await asyncio.gather(pose_pub.wait_matched(10), estop_pub.wait_matched(10))
            published = await target.get(timeout=3)
            np.testing.assert_allclose(published.T_head_coil.position_m, TARGET[:3])
            offset = [0.0]

            def head(state="TRACKING", age_ns=0, dx=0.0):
                offset[0] += dx
                T = T_CAM_HEAD.copy()
                T[0, 3] += offset[0]
                stamp = time.time_ns() - age_ns
                pose_pub.put(
                    HeadPose(
                        header=pose_pub.header(stamp, "cam", source_stamp_ns=stamp - 5),
                        state=state,
                        T_cam_head=Pose.from_matrix(T) if state == "TRACKING" else None,
                    )
                )
                return stamp, T

            # Tracking: goal = T_base_cam @ T_cam_head @ T_head_coil, stamps carried over.
            for _ in range(5):
                stamp, T = head(dx=0.0005)
                goal = await goals.get(timeout=3)
                await asyncio.sleep(0.033)
            expected = T_BASE_CAM @ T @ pose_from_vector(TARGET)
            np.testing.assert_allclose(goal.T_base_coil.to_matrix(), expected, atol=1e-9)
            assert goal.header.stamp_ns == stamp and goal.header.source_stamp_ns == stamp - 5
            assert goal.mode == "track"

            async def refused(steps=(0.0,) * 4, **kw):
                """Goals answering the poses sent here (none expected), as (count, first)."""
                t0 = time.time_ns() - kw.get("age_ns", 0)
                for dx in steps:
                    head(dx=dx, **kw)
                    await asyncio.sleep(0.033)
                await asyncio.sleep(0.05)
                late = [g for g in iter(goals.poll, None) if g.header.stamp_ns >= t0]
                return len(late), (late[0] if late else None)

            # Each gate: no goal, one event per transition.
            for kw, kind in (
                ({"steps": (0.03, -0.03, 0.03, -0.03)}, "speed"),  # ~900 mm/s, back where it was
                ({"state": "LOST"}, "lost"),
                ({"age_ns": 500_000_000}, "stale"),
            ):
                _, leaked = await refused(**kw)
                assert leaked is None, f"a goal got through the {kind} gate: {leaked}"
                event = await events.get(timeout=2)
                assert (event.kind, event.action) == (kind, "hold"), event
            head()  # fresh, tracking, still, where it was: resumes
            assert (await events.get(timeout=2)).kind == "resume"
            last = await goals.get(timeout=2)

            # Step gate: after a pause longer than the last goal counts as a reference, the head
            # reappears 40 mm away (67 mm/s: a plausible speed); the coil is where it was.
            coil_pub = bus.publisher("robot_driver/coil_pose")
            for _ in range(6):
                coil_pub.put(
                    Transform(
                        header=coil_pub.header(time.time_ns(), "base"),
                        parent_frame="base",
                        child_frame="coil",
                        pose=last.T_base_coil,
                    )
                )
                await asyncio.sleep(0.1)
            # The pause itself is said: no head pose for longer than allowed.
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("stale", "hold"), event
            _, leaked = await refused(steps=(0.04,))
            assert leaked is None or leaked.mode == "approach", leaked
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("step", "hold"), event
            # ... and never taken as one step: it is approached, paced, then tracked again
            # (resume=auto). A stand-in arm reports the coil where each goal put it.
            coil = last.T_base_coil.to_matrix()
            approached = [g for g in [leaked] if g is not None]
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                if approached:
                    coil = approached[-1].T_base_coil.to_matrix()
                coil_pub.put(
                    Transform(
                        header=coil_pub.header(time.time_ns(), "base"),
                        parent_frame="base",
                        child_frame="coil",
                        pose=Pose.from_matrix(coil),
                    )
                )
                head()
                await asyncio.sleep(0.02)
                approached += list(iter(goals.poll, None))
                if approached and approached[-1].mode == "track":
                    break
            modes = [g.mode for g in approached]
            assert modes and modes[-1] == "track" and set(modes[:-1]) == {"approach"}, modes
            event = await events.get(timeout=2)
            assert event.kind == "resume" and "re-approach" in event.detail, event
            p = np.array([last.T_base_coil.position_m] + [g.T_base_coil.position_m
                                                          for g in approached])  # fmt: skip
            assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() < 0.005
            T_now = T_CAM_HEAD.copy()
            T_now[0, 3] += offset[0]
            np.testing.assert_allclose(
                approached[-1].T_base_coil.to_matrix(),
                T_BASE_CAM @ T_now @ pose_from_vector(TARGET),
                atol=1e-4,
            )

            # E-stop: nothing at all, then hold after release until asked.
            estop_pub.put(EStop(header=estop_pub.header(time.time_ns(), "none"), engaged=True))
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("estop", "stop")
            _, leaked = await refused()
            assert leaked is None
            estop_pub.put(EStop(header=estop_pub.header(time.time_ns(), "none"), engaged=False))
            assert (await events.get(timeout=2)).kind == "resume"
            _, leaked = await refused()
            assert leaked is None
            beat = await health.get(timeout=3)
            beat = await health.get(timeout=3)
            assert beat.detail["mode"] == "hold" and beat.detail["estop"] == "False"

    asyncio.run(main())


@pytest.mark.slow
def test_a_head_too_fast_backs_the_coil_off_and_holds(listen_settings, port, processes, tmp_path):
    """With retract_on_kinds=["speed"], a speed violation backs the coil off, then holds."""
    calib = tmp_path / "calibration.json"
    calib.write_text(calibration_json())

    async def main():
        async with Bus(listen_settings, "test") as bus:
            goals = bus.subscribe("motion_compensator/goal", CoilGoal, latest=False)
            events = bus.subscribe("motion_compensator/safety", SafetyEvent)
            health = bus.subscribe("motion_compensator/health")
            target = bus.subscribe("motion_compensator/target", Target)
            pose_pub = bus.publisher("head_tracker/pose")
            processes.tmsbot(
                "run", "motion-compensator",
                "--set", f"calibration_file={calib}",
                "--set", f"target_T_head_coil={json.dumps(TARGET)}",
                "--set", "initial_mode=track", "--set", "predict=false",
                "--set", 'retract_on_kinds=["speed"]',
                "-e", f"tcp/127.0.0.1:{port}", "-l", "tcp/127.0.0.1:0",
            )  # fmt: skip
            await health.get(timeout=20)
            await pose_pub.wait_matched(10)
            await target.get(timeout=3)

            def head(dx=0.0, frame_id="cam"):
                T = T_CAM_HEAD.copy()
                T[0, 3] += dx
                stamp = time.time_ns()
                pose_pub.put(
                    HeadPose(
                        header=pose_pub.header(stamp, frame_id, source_stamp_ns=stamp),
                        state="TRACKING",
                        T_cam_head=Pose.from_matrix(T),
                    )
                )

            for _ in range(5):
                head()
                last = await goals.get(timeout=3)
                await asyncio.sleep(0.033)
            # A pose in the wrong frame is refused, never turned into a goal.
            head(frame_id="base")
            assert (await events.get(timeout=2)).kind == "invalid"
            head()
            assert (await events.get(timeout=2)).kind == "resume"
            while goals.poll() is not None:
                pass
            # 30 mm in one frame (~0.9 m/s): one retract goal 30 mm back along the coil axis.
            head(dx=0.03)
            event = await events.get(timeout=2)
            assert (event.kind, event.action) == ("speed", "retract")
            retract = await goals.get(timeout=2)
            while retract.mode == "track":
                # The still head's goal, still on its way when the queue was drained (it
                # raced the drain in one CI run); never a goal toward the moved head.
                still = retract.T_base_coil.to_matrix()[:3, 3]
                np.testing.assert_allclose(still, last.T_base_coil.to_matrix()[:3, 3], atol=1e-4)
                retract = await goals.get(timeout=2)
            assert retract.mode == "retract"
            T_last, T_back = last.T_base_coil.to_matrix(), retract.T_base_coil.to_matrix()
            np.testing.assert_allclose(
                T_back[:3, 3], T_last[:3, 3] - 0.03 * T_last[:3, 2], atol=1e-3
            )
            # Then it holds: normal poses give no goal until the operator asks again.
            for _ in range(5):
                head()
                await asyncio.sleep(0.033)
            await asyncio.sleep(0.1)
            assert goals.poll() is None
            assert (await health.get(timeout=3)).detail["mode"] == "hold"

    asyncio.run(main())
