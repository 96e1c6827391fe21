"""Tests of services/recorder/play.py: a recording replayed on a real loopback bus."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from tmsbot.schemas import DepthFrame, Header
from tmsbot.services.bus import Bus
from tmsbot.services.recorder.play import key_selected, play, remap_rig
from tmsbot.services.recorder.writer import McapRecordWriter

from support import connect_bus, free_port, listen_bus

T0 = 1_700_000_000_000_000_000


def make_recording(path) -> list[tuple[str, bytes]]:
    """Three keys interleaved, 10 ms apart, one of them simulator truth."""
    rng = np.random.default_rng(7)
    writer = McapRecordWriter(path, {"rig": "bench"}, chunk_size_bytes=4096)
    written = []
    for i in range(40):
        name = ["camera/depth", "sim/truth/state", "ik_solver/joint_command"][i % 3]
        key_expr = f"tmsbot/bench/{name}"
        if name == "camera/depth":
            image = rng.integers(0, 4000, size=(8, 10)).astype(np.uint16)
            payload = DepthFrame.from_array(
                Header(stamp_ns=T0 + i, seq=i, frame_id="cam"), image
            ).to_json()
        else:
            payload = f'{{"raw": {i}, "note": "not validated on replay"}}'.encode()
        writer.write(key_expr, payload, T0 + i * 10_000_000)
        written.append((key_expr, payload))
    writer.close()
    return written


async def replay(path, expected: int, **options) -> tuple[list[tuple[str, bytes]], object]:
    port = free_port()
    received: list[tuple[str, bytes]] = []
    async with (
        Bus(listen_bus(port), service="sub") as sub,
        Bus(connect_bus(port), service="player") as player,
    ):
        sub.subscribe_raw("tmsbot/**", lambda k, p, t: received.append((k, p)))
        probe = player.session.declare_publisher("tmsbot/probe")
        deadline = time.monotonic() + 10
        while not probe.matching_status.matching and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        probe.undeclare()
        stats = await play(path, player, **options)
        deadline = time.monotonic() + 10
        while len(received) < expected and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.1)
    return received, stats


def test_playback_reproduces_messages_in_order(tmp_path):
    path = tmp_path / "rec.mcap"
    written = make_recording(path)
    started = time.monotonic()
    received, stats = asyncio.run(replay(path, len(written), rate=4.0))
    assert received == written  # same keys, same bytes, same order
    assert stats.published == len(written) and stats.skipped == 0
    # 39 gaps of 10 ms at rate 4 take ~0.1 s: the player waited for the recorded times.
    assert stats.duration_s >= 0.39 * 0.25 * 0.9
    assert time.monotonic() - started < 30


def test_playback_skips_truth_filters_keys_and_remaps_rig(tmp_path):
    path = tmp_path / "rec.mcap"
    written = make_recording(path)
    wanted = [
        (k.replace("tmsbot/bench/", "tmsbot/replay/"), p)
        for k, p in written
        if not k.endswith("sim/truth/state")
    ]
    received, stats = asyncio.run(replay(path, len(wanted), rate=0, skip_truth=True, rig="replay"))
    assert received == wanted
    assert stats.skipped == len(written) - len(wanted)


def test_key_selection_and_remap():
    k = "tmsbot/bench/head_tracker/pose"
    assert key_selected(k)
    assert key_selected(k, ["head_tracker/*"])
    assert key_selected(k, ["tmsbot/*/head_tracker/pose"])
    assert not key_selected(k, ["camera/*"])
    assert not key_selected("tmsbot/bench/sim/truth/state", None, skip_truth=True)
    assert remap_rig(k, "lab2") == "tmsbot/lab2/head_tracker/pose"
    assert remap_rig("other/key", "lab2") == "other/key"
    with pytest.raises(ValueError, match="rig must match"):
        remap_rig(k, "Bad Rig")


def test_play_rejects_negative_rate(tmp_path):
    path = tmp_path / "rec.mcap"
    make_recording(path)
    with pytest.raises(ValueError, match="rate must be >= 0"):
        asyncio.run(play(path, None, rate=-1.0))
