"""Tests for services/camera/sources/playback.py: the recordings' schedule and its stall rule."""

import asyncio

import pytest

from tmsbot.schemas import now_ns
from tmsbot.services.camera.sources import playback
from tmsbot.services.camera.sources.playback import PlaybackClock, ReplayStats, play_pass

MS = 1_000_000


def test_clock_keeps_the_recorded_spacing_at_the_rate_and_restarts_on_an_older_stamp():
    clock = PlaybackClock(rate=2.0)

    async def main():
        return [await clock.wait(t) for t in (10 * MS, 30 * MS, 50 * MS, 0)]

    (due0, s0), (due1, s1), (due2, s2), (due3, s3) = asyncio.run(main())
    assert (s0, s1, s2, s3) == (True, False, False, True)
    # 20 ms recorded at rate 2: 10 ms of wall clock, exactly (the schedule, not the sleep).
    assert (due1 - due0, due2 - due1) == (10 * MS, 10 * MS)
    assert due3 >= due2 and clock.t0_original_ns == 0


def test_clock_restarts_after_a_stall_instead_of_rushing(monkeypatch):
    wall = [1_000 * MS]
    monkeypatch.setattr(playback, "now_ns", lambda: wall[0])
    clock = PlaybackClock(rate=1.0)

    async def main():
        first = await clock.wait(0)
        wall[0] += playback.STALL_NS + 100 * MS  # a stall: frame 2 is due 0.5 s + 67 ms ago
        late = await clock.wait(33 * MS)
        wall[0] += 1 * MS
        after = await clock.wait(66 * MS)
        return first, late, after

    loop = asyncio.new_event_loop()
    try:
        first, late, after = loop.run_until_complete(asyncio.wait_for(main(), 2.0))
    finally:
        loop.close()
    assert first == (1_000 * MS, True)
    assert late == (wall[0] - 1 * MS, False)  # played now, and the schedule starts here
    assert after[0] == late[0] + 33 * MS  # the next keeps its spacing from the restart


def test_play_pass_emits_restamped_frames_and_counts_them():
    got, dues = [], []

    def emit(frame, stamp_ns, source_stamp_ns):
        got.append((frame, stamp_ns, source_stamp_ns))

    stats = ReplayStats()
    t_start = now_ns()
    frames = [(100 * MS, "a"), (105 * MS, "b")]
    played = asyncio.run(
        play_pass(frames, emit, stats, 1.0, on_due=lambda o, s, st: dues.append((o, s, st)))
    )
    assert played == 2 and stats.passes == 1 and stats.frames == 2
    assert [g[0] for g in got] == ["a", "b"] and all(g[1] == g[2] for g in got)
    assert got[0][1] >= t_start and got[1][1] - got[0][1] == 5 * MS
    assert [d[2] for d in dues] == [True, False]
    assert stats.offset_ns == got[1][1] - 105 * MS and stats.last_original_stamp_ns == 105 * MS


def test_count_invalid_logs_the_first_only(caplog):
    stats = ReplayStats()
    with caplog.at_level("WARNING", logger="tmsbot.camera"):
        for _ in range(3):
            stats.count_invalid("replay_invalid", "f.mcap", ValueError("x" * 500))
    assert stats.invalid == 3
    lines = [r.getMessage() for r in caplog.records if "replay_invalid" in r.getMessage()]
    assert len(lines) == 1 and "x" * 200 in lines[0] and "x" * 201 not in lines[0]


@pytest.mark.parametrize("rate", [0.5, 4.0])
def test_clock_due_times_scale_with_the_rate(rate):
    clock = PlaybackClock(rate)

    async def main():
        return [(await clock.wait(t))[0] for t in (0, 8 * MS)]

    due0, due1 = asyncio.run(main())
    assert due1 - due0 == int(8 * MS / rate)
