"""What every camera source shares: the ``emit`` callback's type, and for the two recordings
(MCAP replay, ROS recording) the schedule that plays recorded stamps at a rate, re-stamped to
the wall clock, with the figures the heartbeat reports."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from tmsbot.schemas import DepthFrame, InfraredFrame, now_ns

log = logging.getLogger("tmsbot.camera")

#: ``emit(frame, stamp_ns, source_stamp_ns)``; a source that receives its frames (the
#: simulator's keys) also passes ``recv_ns=`` (wall clock, ns), for the relay's own time.
Emit = Callable[..., None]

#: A frame due longer ago than this (ns) restarts the schedule: after a stall the frames that
#: follow keep their recorded spacing instead of being played at once to catch up.
STALL_NS = 500_000_000


@dataclass
class ReplayStats:
    """Playback figures of a recording source, for its heartbeat detail."""

    passes: int = 0
    frames: int = 0
    invalid: int = 0
    #: new stamp - original stamp of the last frame played (ns).
    offset_ns: int = 0
    last_original_stamp_ns: int = 0

    def count_invalid(self, event: str, path: Path, error: Exception) -> None:
        """Count a message that gave no frame; the first one of a source is logged."""
        self.invalid += 1
        if self.invalid == 1:
            log.warning("event=%s file=%s error=%r", event, path, str(error)[:200])


class PlaybackClock:
    """The wall-clock times (ns) at which recorded stamps fall due at ``rate`` times their pace.

    The schedule starts at the first stamp played, again at a stamp older than its start, and
    at a frame more than :data:`STALL_NS` late.
    """

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.t0_original_ns: int | None = None
        self.t0_wall_ns = 0

    async def wait(self, original_ns: int) -> tuple[int, bool]:
        """Sleep until the frame stamped ``original_ns`` falls due.

        Returns
        -------
        due_ns : int
            The wall-clock time (ns) it fell due: its new stamp.
        started : bool
            True when the schedule (re)started at this stamp by being the first or older than
            the start (a stall's restart does not count).
        """
        wall = now_ns()
        started = self.t0_original_ns is None or original_ns < self.t0_original_ns
        if started:
            self.t0_original_ns, self.t0_wall_ns = original_ns, wall
        due = self.t0_wall_ns + int((original_ns - self.t0_original_ns) / self.rate)
        if due > wall:
            await asyncio.sleep((due - wall) * 1e-9)
        elif wall - due > STALL_NS:
            self.t0_original_ns, self.t0_wall_ns, due = original_ns, wall, wall
        return due, started


#: ``on_due(original_ns, stamp_ns, started)``, called as a frame falls due, before it is emitted.
OnDue = Callable[[int, int, bool], None]


async def play_pass(
    frames: Iterable[tuple[int, DepthFrame | InfraredFrame]],
    emit: Emit,
    stats: ReplayStats,
    rate: float,
    on_due: OnDue | None = None,
) -> int:
    """Play one pass of ``(original stamp ns, frame)`` pairs, each emitted re-stamped to the wall
    clock when due (see :class:`PlaybackClock`); returns the number of frames played."""
    stats.passes += 1
    clock = PlaybackClock(rate)
    played = 0
    for original_ns, frame in frames:
        stamp, started = await clock.wait(original_ns)
        if on_due is not None:
            on_due(original_ns, stamp, started)
        stats.offset_ns, stats.last_original_stamp_ns = stamp - original_ns, original_ns
        emit(frame, stamp, stamp)
        played += 1
        stats.frames += 1
        await asyncio.sleep(0)  # let the publishers' loop breathe at any rate
    return played
