"""Tests for services/head_tracker/node.py: camera and head-tracker processes on loopback zenoh.

The test session plays the simulator: it publishes rendered Kinect-like depth frames of the head
model on ``sim/depth``; the camera process turns them into ``camera/depth``; the head-tracker
process answers on ``head_tracker/pose``.
"""

import asyncio
import json
import math

import numpy as np
import pytest

from tmsbot.schemas import (
    CameraIntrinsics,
    DepthFrame,
    Header,
    HeadPose,
    Health,
    OperatorRequest,
    Pose,
    now_ns,
)
from tmsbot.services.bus import Bus
from tmsbot.services.head_tracker.config import HeadTrackerSettings
from tmsbot.services.head_tracker.node import HeadTrackerService, depth_mm_of
from tmsbot.services.head_tracker.tracker import TrackerSettings
from tmsbot.services.recorder.evaluate import head_offset, tracking_error
from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import DepthRenderer, Intrinsics, KinectNoise

from support import beat_where, connected, endpoints, ready, turning_head_pose

K = Intrinsics()
INTRINSICS = CameraIntrinsics(
    width=K.width, height=K.height, fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy, camera_id="test-sim"
)
PERIOD_S = 1 / 30


@pytest.fixture(scope="module")
def frames():
    """Pre-rendered (depth_mm, T_cam_head): 10 still frames, then 45 moving ones (1.5 s)."""
    V, F = head_mesh()
    r = DepthRenderer(K, KinectNoise(), seed=5)
    r.add_mesh("head", V, F)
    out = {"still": [], "moving": []}
    for name, times in (("still", [0.0] * 10), ("moving", np.arange(1, 46) * PERIOD_S)):
        for t in times:
            T = turning_head_pose(t)
            r.set_pose("head", T)
            out[name].append((r.render(np.eye(4), with_truth=False).depth_mm, T))
    return out


def frame_msg(seq, stamp_ns, depth_mm, intrinsics=INTRINSICS):
    header = Header(stamp_ns=stamp_ns, seq=seq, frame_id="kinect", source_stamp_ns=stamp_ns)
    return DepthFrame.from_array(header, depth_mm, intrinsics=intrinsics)


class Sim:
    """Publishes frames on ``sim/depth`` at 30 Hz and remembers the truth by stamp."""

    def __init__(self, bus):
        self.pub = bus.publisher("sim/depth")
        self.seq = 0
        self.truth: dict[int, np.ndarray] = {}

    async def send(self, depth_mm, T=None, stamp_ns=None):
        stamp = now_ns() if stamp_ns is None else stamp_ns
        self.pub.put_raw(frame_msg(self.seq, stamp, depth_mm).to_json())
        self.seq += 1
        if T is not None:
            self.truth[stamp] = T
        await asyncio.sleep(PERIOD_S)
        return stamp


async def until_pose(poses, predicate, timeout):
    async with asyncio.timeout(timeout):
        while True:
            pose = await poses.get()
            if predicate(pose):
                return pose


@pytest.mark.slow
def test_camera_and_tracker_processes_track_a_moving_head(frames, listen_settings, port, processes):
    async def main():
        async with Bus(listen_settings, "test") as bus:
            poses = bus.subscribe("head_tracker/pose", HeadPose, latest=False)
            cam_health = bus.subscribe("camera/health", Health)
            ht_health = bus.subscribe("head_tracker/health", Health)
            requests = bus.publisher("operator/request")
            camera = processes.tmsbot("run", "camera", "--set", "source=sim", *endpoints(port))
            tracker = processes.tmsbot(
                "run", "head-tracker", "--set", "max_frame_age_ms=400", *endpoints(port)
            )
            await asyncio.gather(ready(cam_health), ready(ht_health))
            sim = Sim(bus)

            async def still_until_tracking():
                sender = asyncio.create_task(send_still())
                try:
                    return await until_pose(poses, lambda p: p.state == "TRACKING", 20)
                finally:
                    sender.cancel()

            async def send_still():
                k = 0
                while True:
                    depth, T = frames["still"][k % len(frames["still"])]
                    await sim.send(depth, T)
                    k += 1

            first = await still_until_tracking()
            assert first.header.source_stamp_ns in sim.truth
            # Moving head: collect the poses of every moving frame that was tracked.
            sent = [await sim.send(depth, T) for depth, T in frames["moving"]]
            got: dict[int, HeadPose] = {}
            try:
                async with asyncio.timeout(3):
                    while sent[-1] not in got:
                        p = await poses.get()
                        got[p.header.source_stamp_ns] = p
            except TimeoutError:
                pass
            tracked = [s for s in sent if s in got and got[s].state == "TRACKING"]
            assert len(tracked) >= len(sent) // 2, [got[s].state for s in sent if s in got]
            for s in tracked:
                p = got[s]
                # Stamps chained: the pose carries the sim frame's stamp, end to end.
                assert p.header.stamp_ns == s and p.header.source_stamp_ns == s
                assert p.header.frame_id == "cam" and p.compute_ns > 0 and p.fitness > 0.45
            a, b = tracked[0], tracked[-1]
            T_a, T_b = got[a].T_cam_head.to_matrix(), got[b].T_cam_head.to_matrix()
            X = head_offset(T_a, sim.truth[a])  # tracked head frame vs the true one
            mm, deg = tracking_error(T_b, sim.truth[b], X)
            assert mm < 1.0 and deg < 0.5, (mm, deg)
            # Displacement of the tracked head origin: tracked against true.
            moved_true = (sim.truth[b] @ X)[:3, 3] - (sim.truth[a] @ X)[:3, 3]
            assert np.linalg.norm(moved_true) > 0.01  # the head really moved (> 10 mm)
            np.testing.assert_allclose(T_b[:3, 3] - T_a[:3, 3], moved_true, atol=1e-3)

            # Empty frames give LOST.
            empty = np.zeros((K.height, K.width), np.uint16)
            stamps = [await sim.send(empty) for _ in range(3)]
            lost = await until_pose(poses, lambda p: p.header.source_stamp_ns in stamps, 5)
            assert lost.state == "LOST" and lost.T_cam_head is None

            # A stale frame is dropped, never tracked.
            await sim.send(frames["still"][0][0], stamp_ns=now_ns() - 2_000_000_000)
            beat = await beat_where(ht_health, lambda b: int(b.detail["stale"]) >= 1)
            assert beat.detail["lost"] != "0"

            # Malformed frames, on the camera's input and on the tracker's: counted, survived.
            good = json.loads(frame_msg(0, now_ns(), empty).to_json())
            bad = [
                json.dumps(dict(good, data=good["data"][:-12])).encode(),  # wrong length
                json.dumps(dict(good, intrinsics=dict(good["intrinsics"], fx=math.nan))).encode(),
                b"\x89PNG garbage \x00\xff",
            ]
            raw_camera_depth = bus.publisher("camera/depth")
            cam_key, ht_key = bus.key("sim/depth"), bus.key("camera/depth")
            for i, payload in enumerate(bad, start=1):
                sim.pub.put_raw(payload)
                raw_camera_depth.put_raw(payload)
                # One at a time: a stream subscription decodes only the newest sample.
                cam_beat = await beat_where(
                    cam_health, lambda b, i=i: b.invalid.get(cam_key, 0) >= i
                )
                ht_beat = await beat_where(ht_health, lambda b, i=i: b.invalid.get(ht_key, 0) >= i)
            assert cam_beat.invalid[cam_key] == 3 and ht_beat.invalid[ht_key] == 3
            assert camera.poll() is None and tracker.poll() is None

            # rebuild_reference: a new reference is built (INITIALISING), then TRACKING again.
            requests.put(
                OperatorRequest(
                    header=requests.header(now_ns(), "none"), action="rebuild_reference"
                )
            )
            await asyncio.sleep(0.2)
            sender = asyncio.create_task(send_still())
            try:
                await until_pose(poses, lambda p: p.state == "INITIALISING", 10)
                await until_pose(poses, lambda p: p.state == "TRACKING", 10)
            finally:
                sender.cancel()
            beat = await beat_where(ht_health, lambda b: b.detail["resets"] == "1")
            assert beat.state == "running" and int(beat.detail["tracking"]) > 0

    asyncio.run(main())


def test_pose_for_counts_skipped_stale_and_unusable_frames(frames, listen_settings):
    async def main():
        async with Bus(listen_settings, "test") as bus:
            svc = HeadTrackerService(HeadTrackerSettings(max_frame_age_ms=50), bus)
            depth = frames["still"][0][0]
            t = 10_000_000_000
            p0 = svc.pose_for(frame_msg(0, t, depth), t + 1_000_000)
            assert p0.state in ("INITIALISING", "LOST") and p0.T_cam_head is None
            assert p0.header.stamp_ns == t and p0.header.source_stamp_ns == t
            tracker = svc.tracker
            # Seq 1 and 2 never arrive: 2 skipped. 60 ms old: stale, not tracked.
            assert svc.pose_for(frame_msg(3, t + 100_000_000, depth), t + 160_000_000) is None
            assert svc.counts["skipped"] == 2 and svc.counts["stale"] == 1
            assert svc.counts["frames"] == 1
            # No intrinsics anywhere: dropped; wrong-size intrinsics: rejected.
            header = Header(stamp_ns=t, seq=4, frame_id="cam")
            bare = DepthFrame.from_array(header, depth)
            assert svc.pose_for(bare, t) is None and svc.counts["no_intrinsics"] == 1
            small = CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
            assert svc.pose_for(frame_msg(5, t, depth, small), t) is None
            assert svc.counts["rejected"] == 1
            # Other intrinsics: a new tracker; rebuild_reference: none until the next frame.
            other = INTRINSICS.model_copy(update={"fx": 366.0})
            svc.pose_for(frame_msg(6, t + 200_000_000, depth, other), t + 200_000_000)
            assert svc.tracker is not tracker
            svc.on_request(OperatorRequest(header=header, action="rebuild_reference"))
            assert svc.tracker is None and svc.counts["resets"] == 1
            detail = svc.detail()
            assert detail["skipped"] == "2" and detail["state"] in ("INITIALISING", "LOST")

    asyncio.run(main())


def test_depth_mm_of_reads_views_and_metres():
    header = Header(stamp_ns=1, seq=0, frame_id="cam")
    mm = np.array([[0, 1000], [1500, 65535]], np.uint16)
    frame = DepthFrame.from_array(header, mm)
    view = depth_mm_of(frame)
    np.testing.assert_array_equal(view, mm)
    assert not view.flags.writeable  # a view of the message bytes, not a copy
    metres = np.array([[np.nan, 1.0], [1.5004, 0.25]], np.float32)
    np.testing.assert_array_equal(
        depth_mm_of(DepthFrame.from_array(header, metres)), [[0, 1000], [1500, 250]]
    )
    with pytest.raises(ValueError, match="16UC1 or 32FC1"):
        depth_mm_of(DepthFrame.from_array(header, mm.astype(np.uint8)))


def test_settings_reach_the_tracker(monkeypatch):
    monkeypatch.setenv("TMSBOT_HEAD_TRACKER_MIN_FITNESS", "0.6")
    s = HeadTrackerSettings(max_angular_speed_deg_s=90.0, reference_frames=5, icp_max_iterations=7)
    t = s.tracker_settings()
    assert t.min_fitness == 0.6 and t.reference.n_frames == 5 and t.register.max_iterations == 7
    np.testing.assert_allclose(t.max_angular_speed_rad_s, math.pi / 2, rtol=1e-12)
    assert t.segment.enabled and t.segment.jaw_below_m == 0.11
    assert t.camera_motion.enabled and t.camera_motion.max_head_shift_m == 0.0015
    t = HeadTrackerSettings(
        segment_body=False, jaw_below_m=0.07, watch_camera=False, camera_max_head_shift_mm=2.0
    ).tracker_settings()
    assert not t.segment.enabled and t.segment.jaw_below_m == 0.07
    assert not t.camera_motion.enabled and t.camera_motion.max_head_shift_m == 0.002
    default = HeadTrackerSettings().tracker_settings().smoothing
    assert default == TrackerSettings().smoothing  # the settings' defaults are the filter's
    t = HeadTrackerSettings(smooth_accel_deg_s2=30.0, smooth_accel_m_s2=0.02).tracker_settings()
    np.testing.assert_allclose(t.smoothing.accel_sigma_rad_s2, math.radians(30.0), rtol=1e-12)
    assert t.smoothing.accel_sigma_m_s2 == 0.02
    with pytest.raises(ValueError, match="max_frame_age_ms"):
        HeadTrackerSettings(max_frame_age_ms=0)


def test_the_coil_and_the_arm_are_placed_in_the_camera_for_the_self_filter(listen_settings):
    """robot_driver/coil_pose, robot_driver/joint_state and the calibration, over the bus."""
    from tmsbot.robot import forward, link_segments
    from tmsbot.schemas import CalibrationResult, JointState, Pose, ResidualStats, Transform
    from tmsbot.services.head_tracker.exclusions import CapsuleExclusion, Exclusion
    from tmsbot.sim.world import T_BASE_CAM, T_FLANGE_COIL

    q = (2.685, -0.112, -1.887, -3.843, 1.16, -0.189)  # an elbow-down branch seen in a demo
    T_base_coil = forward(q) @ T_FLANGE_COIL
    stats = ResidualStats(n=1, rms_mm=0.1, max_mm=0.1, rms_deg=0.01, max_deg=0.01)

    async def main():
        async with Bus(listen_settings, "test") as bus:
            svc = HeadTrackerService(HeadTrackerSettings(), bus)
            assert svc.exclusions() == ()  # nothing known yet: nothing blanked
            coil_pub = bus.publisher("robot_driver/coil_pose")
            joints_pub = bus.publisher("robot_driver/joint_state")
            header = coil_pub.header(now_ns(), "base")
            pose = Pose.from_matrix(T_base_coil)
            coil_pub.put(
                Transform(header=header, parent_frame="base", child_frame="coil", pose=pose)
            )
            joints_pub.put(JointState(header=joints_pub.header(now_ns(), "joints"), position_rad=q))
            await svc.coil_sub.get(timeout=2)
            await svc.joints_sub.get(timeout=2)
            assert svc.exclusions() == ()  # no calibration yet
            svc.on_calibration(CalibrationResult(
                header=Header(stamp_ns=now_ns(), seq=0, frame_id="base"), created_iso="now",
                robot_id="sim", camera_id="sim", T_base_cam=Pose.from_matrix(T_BASE_CAM),
                T_flange_marker=Pose.from_matrix(np.eye(4)), sigma_T_base_cam=(0.0,) * 6,
                sigma_T_flange_marker=(0.0,) * 6, train=stats, test=stats, rss=0.0, n_poses=20,
            ))  # fmt: skip
            return svc.exclusions()

    boxes = asyncio.run(main())
    assert isinstance(boxes[0], Exclusion) and len(boxes) == 7
    assert all(isinstance(b, CapsuleExclusion) for b in boxes[1:])
    T_cam_base = np.linalg.inv(T_BASE_CAM)
    coil_cam = (T_cam_base @ T_base_coil)[:3, 3]
    assert boxes[0].inside(coil_cam.astype(np.float32)[None])[0]
    elbow = link_segments(q)[1].mean(axis=0)  # the elbow housing, in the base frame
    elbow_cam = (T_cam_base[:3, :3] @ elbow + T_cam_base[:3, 3]).astype(np.float32)
    assert any(b.inside(elbow_cam[None])[0] for b in boxes[1:])


def test_the_frame_loop_lets_the_other_tasks_run_while_frames_keep_coming(
    frames, listen_settings, connect_settings
):
    """Frames always waiting (six queued before the loop starts, so the subscription never has
    to wait): the heartbeat's and the requests' tasks still run between two frames."""

    async def main():
        async with Bus(listen_settings, "a") as a, Bus(connect_settings, "b") as b:
            svc = HeadTrackerService(HeadTrackerSettings(max_frame_age_ms=60_000), b)
            svc.depth_sub = b.subscribe("camera/depth", DepthFrame, latest=False)
            pub = a.publisher("camera/depth")
            depth = frames["still"][0][0]
            await connected(svc.depth_sub, pub, lambda: frame_msg(0, now_ns(), depth))
            await asyncio.sleep(0.2)
            while svc.depth_sub.poll() is not None:  # what meeting delivered
                pass
            seq = 0
            async with asyncio.timeout(10):  # one at a time until six wait (none is lost)
                while len(svc.depth_sub._storage._queue) < 6:
                    pub.put(frame_msg(seq := seq + 1, now_ns(), depth))
                    await asyncio.sleep(0.05)
            ticks = 0

            async def other_task():
                nonlocal ticks
                while True:
                    ticks += 1
                    await asyncio.sleep(0)

            other = asyncio.create_task(other_task())
            await asyncio.sleep(0)
            loop = asyncio.create_task(svc._track_frames())
            async with asyncio.timeout(10):
                while svc.counts["frames"] < 6:
                    await asyncio.sleep(0.01)
            loop.cancel()
            other.cancel()
            assert svc.counts["frames"] == 6
            assert ticks >= 6, ticks  # once before the first frame, then after every one

    asyncio.run(main())


def test_the_camera_watch_goes_on_the_bus_with_the_head_pose():
    """TrackResult.camera_moved and T_cam_cam0 become HeadPose fields the compensator acts on."""
    from scipy.spatial.transform import Rotation

    from tmsbot.services.head_tracker.node import _camera_motion
    from tmsbot.services.head_tracker.tracker import TrackResult

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.0, np.radians(0.2), 0.0]).as_matrix()
    T[:3, 3] = [0.002, 0.0, 0.0]
    result = TrackResult("TRACKING", np.eye(4), 0.8, 0.001, 900, "ok", True, T)
    fields = _camera_motion(result)
    assert fields["camera_moved"] is True
    assert fields["camera_shift_mm"] == pytest.approx(2.0, abs=1e-9)
    assert fields["camera_turn_deg"] == pytest.approx(0.2, abs=1e-9)
    HeadPose(header=Header(stamp_ns=1, seq=0, frame_id="cam"), state="TRACKING",
             T_cam_head=Pose.from_matrix(np.eye(4)), **fields)  # fmt: skip
    assert _camera_motion(None) == {"camera_moved": False}
    still = TrackResult("LOST", None, 0.0, 0.0, 0, "no head", False, None)
    assert _camera_motion(still) == {"camera_moved": False}
