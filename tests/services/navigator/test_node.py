"""Tests of services/navigator/node.py: a real navigator process on a loopback bus, fed depth
frames and head poses of a simulated head (hair on) by this test, registering the example MRI
without a human, reporting the live error, and flagging the tracker re-initialised 3 mm off."""

import asyncio
import time

import numpy as np
import pytest
from navigator_scene import depth_images

from tmsbot.schemas import (
    CalibrationResult,
    CameraIntrinsics,
    DepthFrame,
    HeadPose,
    Pose,
    SafetyEvent,
    Transform,
)
from tmsbot.schemas.geometry import invert, make_transform
from tmsbot.schemas.navigation import (
    NavigationError,
    NavigationPlan,
    NavigationRegistration,
    ScalpMesh,
)
from tmsbot.services.bus import Bus
from tmsbot.services.navigator.targets import T_mri_c_m, load_targets
from tmsbot.sim.head_library import head_shape
from tmsbot.sim.mri_example import write_example
from tmsbot.sim.mri_phantom import default_T_mri_head

from support import endpoints, fixed_calibration

#: The tracker's head frame against the true one (where its reference put H).
T_HTRUE_HTRACK = make_transform(np.eye(3), np.array([0.006, -0.004, 0.009]))
REFERENCE_NS = 123_456


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    files = write_example(tmp_path_factory.mktemp("plan"), "average")
    images, k, T_cam_htrue = depth_images(head_shape("average"), n=24, seed=5)
    return files, images, k, T_cam_htrue


@pytest.mark.slow
def test_the_navigator_registers_reports_the_error_and_flags_a_slip(scene, listen_settings, port,
                                                                    processes):  # fmt: skip
    files, images, k, T_cam_htrue = scene
    T_cam_htrack = T_cam_htrue @ T_HTRUE_HTRACK
    T_htrack_mri = invert(T_HTRUE_HTRACK) @ invert(default_T_mri_head())
    M = load_targets(files["target"])[0].matsimnibs
    T_htrack_coil = T_htrack_mri @ T_mri_c_m(M)
    # The room's up: the head's +z (the library head sits upright in the simulator).
    T_base_cam = invert(T_cam_htrue)
    intrinsics = CameraIntrinsics(width=k.width, height=k.height, fx=k.fx, fy=k.fy, cx=k.cx,
                                  cy=k.cy)  # fmt: skip

    async def main():
        async with Bus(listen_settings, "test") as bus:
            plans = bus.subscribe("navigator/plan", NavigationPlan)
            scalps = bus.subscribe("navigator/scalp", ScalpMesh)
            regs = bus.subscribe("navigator/registration", NavigationRegistration, latest=False)
            errors = bus.subscribe("navigator/error", NavigationError)
            safety = bus.subscribe("navigator/safety", SafetyEvent, latest=False)
            health = bus.subscribe("navigator/health")
            depth_pub = bus.publisher("camera/depth", DepthFrame)
            pose_pub = bus.publisher("head_tracker/pose", HeadPose)
            calib_pub = bus.publisher("calibrator/result", CalibrationResult)
            coil_pub = bus.publisher("robot_driver/coil_pose", Transform)
            processes.tmsbot(
                "run", "navigator",
                "--set", f"head_model={files['mri']}", "--set", f"target_file={files['target']}",
                *endpoints(port),
            )  # fmt: skip
            await health.get(timeout=30)
            plan = await plans.get(timeout=30)
            assert plan.targets[0].name == "C3" and plan.has_nose and not plan.defaced
            np.testing.assert_allclose(
                plan.targets[0].T_mri_coil.to_matrix(), T_mri_c_m(M), atol=1e-9
            )
            # The scalp a viewer draws: the plan's surface, decimated, in MRI metres.
            scalp = await scalps.get(timeout=10)
            assert scalp.header.frame_id == "mri" and 1000 < scalp.triangle_count <= 10_000
            v, _ = scalp.to_arrays()
            assert 0.1 < float(np.ptp(v[:, 1])) < 0.3, np.ptp(v, axis=0)  # a head, in metres
            await asyncio.gather(depth_pub.wait_matched(10), pose_pub.wait_matched(10))
            state = {"T_cam_head": T_cam_htrack, "i": 0}

            def coil_on_plan():
                T = T_base_cam @ T_cam_htrue @ T_HTRUE_HTRACK @ T_htrack_coil
                header = coil_pub.header(time.time_ns(), "base")
                return Transform(header=header, parent_frame="base", child_frame="coil",
                                 pose=Pose.from_matrix(T))  # fmt: skip

            async def stream(seconds: float):
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    stamp = time.time_ns()
                    img = images[state["i"] % len(images)]
                    state["i"] += 1
                    header = depth_pub.header(stamp, "cam", stamp)
                    depth_pub.put(DepthFrame.from_array(header, img, intrinsics=intrinsics))
                    await asyncio.sleep(0.004)
                    pose_pub.put(
                        HeadPose(
                            header=pose_pub.header(stamp, "cam", source_stamp_ns=stamp),
                            state="TRACKING",
                            T_cam_head=Pose.from_matrix(state["T_cam_head"]),
                            reference_stamp_ns=REFERENCE_NS,
                        )
                    )
                    if state["i"] % 10 == 0:
                        calib_pub.put(fixed_calibration(T_base_cam, calib_pub.header(1, "base")))
                        coil_pub.put(coil_on_plan())
                    await asyncio.sleep(0.029)

            # Registration without a human, on the tracker's frame.
            t0 = time.monotonic()
            accepted = None
            streamer = asyncio.ensure_future(stream(60.0))
            try:
                while accepted is None and time.monotonic() - t0 < 40:
                    reg = await regs.get(timeout=40)
                    assert reg.state in ("registering", "accepted"), reg.reason
                    if reg.state == "accepted":
                        accepted = reg
                assert accepted is not None and accepted.reference_stamp_ns == REFERENCE_NS
                q = np.append(plan.targets[0].cortex_mm, 1000.0) * 1e-3
                tre_mm = 1e3 * np.linalg.norm(
                    (accepted.T_head_mri.to_matrix() @ q - T_htrack_mri @ q)[:3]
                )
                assert tre_mm < 2.0, tre_mm
                assert accepted.predicted_tre_target_mm < 2.0 and accepted.frames == 10
                # The coil held on the true plan: the live error is the registration's.
                try:
                    e = await errors.get(timeout=5)
                except TimeoutError:
                    beat = health.peek()
                    raise AssertionError(f"no live error: {beat.detail}") from None
                e = await errors.get(timeout=5)
                assert e.target_error_mm < 2.5 and e.angle_from_normal_deg < 1.5
                # The tracker re-initialised 3 mm off (same reference stamp): a slip.
                await asyncio.sleep(2.0)  # still re-fits first: no event
                assert safety.peek() is None
                state["T_cam_head"] = T_cam_htrack @ make_transform(
                    np.eye(3), np.array([0.003, 0.0, 0.0])
                )
                t_slip = time.monotonic()
                event = await safety.get(timeout=10)
                detected_s = time.monotonic() - t_slip
                assert event.kind == "slip" and event.action == "hold", event
                slipped = None
                while slipped is None:
                    reg = await regs.get(timeout=5)
                    slipped = reg if reg.state == "slipped" else None
                assert slipped.T_head_mri is None
                print(f"slip detected after {detected_s:.2f} s")
                # 4 re-fits of 5 fresh frames each, 0.45 s apart, on a shared machine.
                assert detected_s < 4.0
                assert not streamer.done(), streamer.exception()
            finally:
                streamer.cancel()

    asyncio.run(main())


@pytest.mark.slow
def test_another_subjects_mri_is_refused_and_never_gives_a_target(scene, tmp_path,
                                                                  listen_settings, port,
                                                                  processes):  # fmt: skip
    _, images, k, T_cam_htrue = scene
    other = write_example(tmp_path, "small_round")
    intrinsics = CameraIntrinsics(width=k.width, height=k.height, fx=k.fx, fy=k.fy, cx=k.cx,
                                  cy=k.cy)  # fmt: skip

    async def main():
        async with Bus(listen_settings, "test") as bus:
            regs = bus.subscribe("navigator/registration", NavigationRegistration, latest=False)
            errors = bus.subscribe("navigator/error", NavigationError)
            health = bus.subscribe("navigator/health")
            depth_pub = bus.publisher("camera/depth", DepthFrame)
            pose_pub = bus.publisher("head_tracker/pose", HeadPose)
            processes.tmsbot(
                "run", "navigator",
                "--set", f"head_model={other['mri']}", "--set", f"target_file={other['target']}",
                "--set", "retry_s=1", *endpoints(port),
            )  # fmt: skip
            await health.get(timeout=30)
            await asyncio.gather(depth_pub.wait_matched(10), pose_pub.wait_matched(10))
            states = []
            end = time.monotonic() + 25.0
            i = 0
            while time.monotonic() < end and states.count("refused") < 2:
                stamp = time.time_ns()
                header = depth_pub.header(stamp, "cam", stamp)
                depth_pub.put(DepthFrame.from_array(header, images[i % len(images)],
                                                    intrinsics=intrinsics))  # fmt: skip
                i += 1
                await asyncio.sleep(0.004)
                pose_pub.put(
                    HeadPose(
                        header=pose_pub.header(stamp, "cam", source_stamp_ns=stamp),
                        state="TRACKING",
                        T_cam_head=Pose.from_matrix(T_cam_htrue),
                        reference_stamp_ns=REFERENCE_NS,
                    )
                )
                await asyncio.sleep(0.029)
                try:
                    reg = await regs.get(timeout=0.001)
                except TimeoutError:
                    continue
                states.append(reg.state)
                assert reg.T_head_mri is None
                if reg.state == "refused":
                    print(reg.reason)
                    assert "poor registration" in reg.reason or "mirrored" in reg.reason
            assert states.count("refused") >= 2 and "accepted" not in states, states
            assert errors.peek() is None  # no live error without a registration in use

    asyncio.run(main())
