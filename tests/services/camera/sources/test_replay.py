"""Tests for services/camera/sources/replay.py: MCAP replay at the recorded pace."""

import asyncio

import numpy as np
import pytest

from tmsbot.schemas import DepthFrame, InfraredFrame, now_ns
from tmsbot.services.camera.sources.replay import ReplaySource, choose_topics

PERIOD_NS = 33_333_333  # the spacing write_frames uses


def play(source, timeout=5.0):
    got = []

    def emit(frame, stamp_ns, source_stamp_ns):
        got.append((frame, stamp_ns, source_stamp_ns, now_ns()))

    async def main():
        await asyncio.wait_for(source.run(emit), timeout)

    asyncio.run(main())
    return got


def test_replay_plays_depth_and_ir_restamped_at_original_timing(tmp_path, write_frames, intrinsics):
    path = tmp_path / "frames.mcap"
    images = write_frames(path, n=4)
    source = ReplaySource(path)
    t_start = now_ns()
    got = play(source)
    depth = [g for g in got if isinstance(g[0], DepthFrame)]
    ir = [g for g in got if isinstance(g[0], InfraredFrame)]
    assert len(depth) == 4 and len(ir) == 4
    for (frame, stamp, source_stamp, emitted), image in zip(depth, images, strict=True):
        np.testing.assert_array_equal(frame.to_array(), image)
        assert stamp == source_stamp and t_start <= stamp <= emitted + 5_000_000
        assert frame.intrinsics == intrinsics
    stamps = np.array([g[1] for g in depth])
    # Original 33.3 ms spacing kept (schedule stamps are exact, not measured).
    np.testing.assert_allclose(np.diff(stamps), PERIOD_NS, atol=1)
    assert [g[1] for g in ir] == list(stamps)  # depth and IR of one instant share a stamp
    assert source.detail()["replay_passes"] == "1"
    assert int(source.detail()["replay_offset_ns"]) == stamps[-1] - (1_000_000_000 + 3 * PERIOD_NS)


class EnoughError(Exception):
    pass


def test_replay_rate_scale_and_loop(tmp_path, write_frames):
    path = tmp_path / "frames.mcap"
    write_frames(path, n=3)
    source = ReplaySource(path, loop=True, rate=4.0)
    got = []

    def emit(frame, stamp_ns, source_stamp_ns):
        if isinstance(frame, DepthFrame):
            got.append((frame.header.seq, stamp_ns))
        if len(got) == 7:
            raise EnoughError

    with pytest.raises(EnoughError):
        asyncio.run(asyncio.wait_for(source.run(emit), 5.0))
    assert [s for s, _ in got] == [0, 1, 2, 0, 1, 2, 0]
    dt = np.diff([t for _, t in got[:3]])
    np.testing.assert_allclose(dt, PERIOD_NS / 4, atol=1)
    assert all(b > a for (_, a), (_, b) in zip(got, got[1:], strict=False))
    assert source.stats.passes == 3


def test_replay_skips_invalid_messages_and_prefers_camera_keys(tmp_path, write_frames):
    path = tmp_path / "frames.mcap"
    write_frames(path, n=2, depth_key="camera/depth", junk=2)
    source = ReplaySource(path, rate=10.0)
    got = play(source)
    assert sum(isinstance(g[0], DepthFrame) for g in got) == 2
    assert source.stats.invalid == 2
    topics = ["tmsbot/bench/sim/depth", "tmsbot/bench/camera/depth", "tmsbot/x/camera/ir"]
    assert choose_topics(topics, ("camera/depth", "sim/depth")) == ["tmsbot/bench/camera/depth"]
    assert choose_topics(topics, ("nope/depth",)) == []


def test_replay_reads_a_file_cut_short_up_to_its_last_whole_frame(tmp_path, write_frames):
    path = tmp_path / "cut.mcap"
    images = write_frames(path, n=4, cut=True)  # the last IR frame is half written
    got = play(ReplaySource(path, rate=10.0))
    depth = [g[0].to_array() for g in got if isinstance(g[0], DepthFrame)]
    assert len(depth) == 4 and sum(isinstance(g[0], InfraredFrame) for g in got) == 3
    for image, played in zip(images, depth, strict=True):
        np.testing.assert_array_equal(played, image)


def test_replay_rejects_missing_file_and_file_without_depth(tmp_path, write_frames):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ReplaySource(tmp_path / "none.mcap")
    path = tmp_path / "frames.mcap"
    write_frames(path, n=1)
    with pytest.raises(ValueError, match="no depth channel matching"):
        play(ReplaySource(path, depth_keys=("camera/depth",)))
    with pytest.raises(ValueError, match="rate must be > 0"):
        ReplaySource(path, rate=0.0)
