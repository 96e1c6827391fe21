"""Tests for services/camera/node.py: real camera processes on a loopback zenoh session."""

import asyncio
import contextlib
import json
import math

import numpy as np
import pytest

from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header, Health, InfraredFrame, now_ns
from tmsbot.services.bus import Bus
from tmsbot.services.camera.config import CameraSettings
from tmsbot.services.camera.node import SeqGaps

from support import beat_where, endpoints, ready

INTRINSICS = CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
IMAGE = np.random.default_rng(3).integers(400, 2000, (48, 64)).astype(np.uint16)


def depth_frame(seq, stamp, image=IMAGE, intrinsics=INTRINSICS):
    header = Header(stamp_ns=stamp, seq=seq, frame_id="kinect", source_stamp_ns=0)
    return DepthFrame.from_array(header, image, intrinsics=intrinsics)


def malformed_payloads():
    good = json.loads(depth_frame(0, now_ns()).to_json())
    short = dict(good, data=good["data"][:-8])  # wrong length
    nan = dict(good, intrinsics=dict(good["intrinsics"], fx=math.nan))
    return [json.dumps(short).encode(), json.dumps(nan).encode(), b"\x00\xffgarbage"]


def test_seq_gaps_counts_missing_frames_not_restarts():
    gaps = SeqGaps()
    assert [gaps.see(s) for s in (0, 1, 4, 5, 0, 2)] == [0, 0, 2, 0, 0, 1]
    assert gaps.missing == 3 and gaps.restarts == 1


def test_settings_env_prefix_and_replay_needs_file(monkeypatch):
    monkeypatch.setenv("TMSBOT_CAMERA_EDGE_JUMP_MM", "40")
    assert CameraSettings().edge_jump_mm == 40 and CameraSettings().temporal_median_frames == 0
    with pytest.raises(ValueError, match="source=replay needs replay_file"):
        CameraSettings(source="replay")


async def first_relayed(depth_pub, out, tries: int = 20) -> int:
    """Send frames (seq 0, 1, ...) until one comes back relayed; return the next seq to send.

    The camera's frames are a stream: zenoh drops a sample it cannot queue within its wait
    (``CongestionControl.DROP``), as a camera should rather than fall behind. In about 1 run
    in 25 on a loaded machine (load 2-28) the camera counted frame 0 relayed, the test received
    the camera's IR frame and intrinsics of that moment, refused nothing, and never saw the depth
    frame. A late echo of an earlier try is drained before the test proper starts.
    """
    for seq in range(tries):
        depth_pub.put_raw(depth_frame(seq, now_ns()).to_json())
        try:
            await out.get(timeout=0.5)
        except TimeoutError:
            continue
        with contextlib.suppress(TimeoutError):
            while True:
                await out.get(timeout=0.5)
        return seq + 1
    raise AssertionError(f"no relayed frame in {tries} tries")


@pytest.mark.parametrize("on_arrival", [True, False], ids=["on-arrival", "from-the-loop"])
def test_sim_frames_relayed_with_stamps_intrinsics_gaps_and_bad_input_counted(
    listen_settings, port, processes, on_arrival
):
    """Both ways of relaying: on the bus's receiving thread (the default) and from the loop."""

    async def main():
        async with Bus(listen_settings, "test") as bus:
            depth_pub = bus.publisher("sim/depth")
            ir_pub = bus.publisher("sim/ir")
            out = bus.subscribe("camera/depth", DepthFrame, latest=False)
            out_ir = bus.subscribe("camera/ir", InfraredFrame, latest=False)
            intrinsics = bus.subscribe("camera/intrinsics", CameraIntrinsics)
            health = bus.subscribe("camera/health", Health)
            proc = processes.tmsbot(
                "run", "camera", "--set", "source=sim",
                "--set", f"relay_on_arrival={str(on_arrival).lower()}", *endpoints(port),
            )  # fmt: skip
            await ready(health)
            await asyncio.gather(depth_pub.wait_matched(10), ir_pub.wait_matched(10))
            s0 = await first_relayed(depth_pub, out)
            sent, got = [], []
            for seq in (s0, s0 + 1, s0 + 2, s0 + 5):  # s0 + 3, s0 + 4 never sent: a gap of 2
                frame = depth_frame(seq, now_ns())
                sent.append(frame)
                depth_pub.put_raw(frame.to_json())
                ir_pub.put_raw(InfraredFrame.from_array(frame.header, IMAGE // 4).to_json())
                got.append(await out.get(timeout=5))  # one at a time: nothing is skipped
            for frame, echo in zip(sent, got, strict=True):
                assert echo.header.stamp_ns == frame.header.stamp_ns
                assert echo.header.source_stamp_ns == frame.header.stamp_ns
                assert echo.header.frame_id == "cam" and echo.intrinsics == INTRINSICS
                np.testing.assert_array_equal(echo.to_array(), IMAGE)
            base = got[0].header.seq  # the camera's own numbering, after the warm-up's
            assert [g.header.seq - base for g in got] == [0, 1, 2, 3]
            ir = await out_ir.get(timeout=5)
            np.testing.assert_array_equal(ir.to_array(), IMAGE // 4)
            assert (await intrinsics.get(timeout=5)) == INTRINSICS

            # No intrinsics of its own: the settings' (Kinect v2, 512 x 424) are attached.
            big = np.full((424, 512), 1000, np.uint16)
            depth_pub.put_raw(depth_frame(s0 + 6, now_ns(), big, intrinsics=None).to_json())
            echo = await out.get(timeout=5)
            assert (echo.intrinsics.width, echo.intrinsics.fx) == (512, 365.0)
            # Own size, settings intrinsics of another size: dropped and counted.
            depth_pub.put_raw(depth_frame(s0 + 7, now_ns(), intrinsics=None).to_json())
            await beat_where(health, lambda b: b.detail["size_mismatch"] == "1")
            key = bus.key("sim/depth")
            for i, payload in enumerate(malformed_payloads(), start=1):
                depth_pub.put_raw(payload)
                # One at a time: a stream subscription decodes only the newest sample.
                beat = await beat_where(health, lambda b, i=i: b.invalid.get(key, 0) >= i)
            assert beat.invalid[key] == 3 and beat.detail["depth_gaps"] == "2"
            assert beat.state == "running" and proc.poll() is None
            # The relay's own time (receive -> publish) of the relayed frames, in the heartbeat.
            relay_p50, relay_p99 = (float(beat.detail[k]) for k in ("relay_p50_ms", "relay_p99_ms"))
            assert 0.0 < relay_p50 <= relay_p99 < 1000.0
            # Still serving after the bad input.
            depth_pub.put_raw(depth_frame(s0 + 8, now_ns()).to_json())
            assert (await out.get(timeout=5)).header.seq == base + 5

    asyncio.run(main())


def test_replay_source_plays_an_mcap_file_onto_camera_depth(
    tmp_path, write_frames, listen_settings, port, processes
):
    path = tmp_path / "frames.mcap"
    images = write_frames(path, n=4)

    async def main():
        async with Bus(listen_settings, "test") as bus:
            out = bus.subscribe("camera/depth", DepthFrame, latest=False)
            health = bus.subscribe("camera/health", Health)
            processes.tmsbot(
                "run", "camera", "--set", "source=replay", "--set", f"replay_file={path}",
                "--set", "replay_loop=true", *endpoints(port),
            )  # fmt: skip
            await ready(health)
            frames = [await out.get(timeout=5) for _ in range(6)]
            t_now = now_ns()
            by_content = [
                next(i for i, im in enumerate(images) if np.array_equal(f.to_array(), im))
                for f in frames
            ]
            # Consecutive frames of the file, in order (looping back to the start).
            assert all((b - a) % 4 == 1 for a, b in zip(by_content, by_content[1:], strict=False))
            for f in frames:
                assert 0 <= t_now - f.header.stamp_ns < 2_000_000_000  # re-stamped to now
                assert f.header.source_stamp_ns == f.header.stamp_ns
                assert f.intrinsics == INTRINSICS
            beat = await beat_where(health, lambda b: int(b.detail.get("replay_frames", 0)) > 0)
            assert beat.detail["source"] == "replay"

    asyncio.run(main())


def test_device_source_process_fails_with_a_clear_error(port, processes):
    proc = processes.tmsbot("run", "camera", "--set", "source=device", *endpoints(port))
    code = proc.wait(timeout=30)
    log = proc.stdout.read().decode()
    assert code == 1, log
    assert "NoDeviceError" in log and "no depth camera found" in log
    assert "open3d.t.io.RealSenseSensor" in log and "open3d.io.AzureKinectSensor" in log


def test_filtered_frames_are_new_images_with_the_same_stamps(listen_settings):
    from tmsbot.services.camera.node import CameraService

    async def main():
        async with Bus(listen_settings, "test") as bus:
            out = bus.subscribe("camera/depth", DepthFrame, latest=False)
            svc = CameraService(CameraSettings(source="sim", edge_jump_mm=100), bus)
            image = np.full((48, 64), 1000, np.uint16)
            image[:, 32:] = 1500
            stamp = now_ns()  # a subscriber refuses stamps older than the key's max age
            frame = depth_frame(0, stamp)
            frame.data = image.tobytes()
            svc.on_frame(frame, stamp, stamp - 3)
            echo = await out.get(timeout=5)
            assert (echo.header.stamp_ns, echo.header.source_stamp_ns) == (stamp, stamp - 3)
            assert np.all(echo.to_array()[:, 31:33] == 0) and echo.to_array()[0, 0] == 1000
            assert echo.intrinsics == INTRINSICS and svc.detail()["filter"] == "on"

    asyncio.run(main())
