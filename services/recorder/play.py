"""Plays a recording back onto the bus with its original timing, payloads as recorded."""

from __future__ import annotations

import asyncio
import fnmatch
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from tmsbot.schemas.keys import ROOT, check_rig
from tmsbot.services.recorder.reader import RecordingReader

log = logging.getLogger("tmsbot.recorder.play")

TRUTH_GLOB = "sim/truth/**"


@dataclass
class PlayStats:
    """What a playback did: messages published and skipped, per key, and how long it took."""

    published: int = 0
    skipped: int = 0
    per_key: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0
    truncated: bool = False


def _name_of(key_expr: str) -> str:
    """``tmsbot/<rig>/<name>`` -> ``<name>``; other keys unchanged."""
    parts = key_expr.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == ROOT else key_expr


def _glob_match(pattern: str, key_expr: str) -> bool:
    # ``**`` and ``*`` both cross ``/`` here (fnmatch), which is what a user typing a glob means.
    return fnmatch.fnmatchcase(key_expr, pattern) or fnmatch.fnmatchcase(
        _name_of(key_expr), pattern
    )


def key_selected(key_expr: str, keys: list[str] | None = None, skip_truth: bool = False) -> bool:
    """Whether ``key_expr`` is played: it matches one of ``keys`` (full key or registry name
    globs; None = all) and is not simulator truth when ``skip_truth``."""
    if skip_truth and _glob_match(TRUTH_GLOB, key_expr):
        return False
    return keys is None or not keys or any(_glob_match(p, key_expr) for p in keys)


def remap_rig(key_expr: str, rig: str | None) -> str:
    """Replace the rig chunk of a ``tmsbot/<rig>/...`` key (other keys unchanged)."""
    if rig is None:
        return key_expr
    check_rig(rig)
    parts = key_expr.split("/", 2)
    if len(parts) == 3 and parts[0] == ROOT:
        return f"{ROOT}/{rig}/{parts[2]}"
    return key_expr


async def play(
    path: str | Path,
    bus,
    rate: float = 1.0,
    keys: list[str] | None = None,
    *,
    skip_truth: bool = False,
    rig: str | None = None,
) -> PlayStats:
    """Republish the messages of ``path`` on ``bus`` (an open :class:`~tmsbot.services.bus.Bus`).

    Parameters
    ----------
    rate
        Speed factor on the recorded receive times (log_time): 2.0 plays twice as fast;
        0 plays as fast as possible.
    keys
        Globs on full keys or registry names (``head_tracker/*``); None plays every key.
    skip_truth
        Leave out ``sim/truth/**``.
    rig
        Publish under this rig instead of the recorded one.

    Payloads go out byte for byte as recorded, so ``header.sent_ns`` stays the original.
    """
    if rate < 0:
        raise ValueError(f"rate must be >= 0, got {rate}")
    stats = PlayStats()
    publishers: dict[str, object] = {}
    reader = RecordingReader(path)
    started = time.monotonic()
    first_log_ns: int | None = None
    try:
        for message in reader.messages():
            if not key_selected(message.key, keys, skip_truth):
                stats.skipped += 1
                continue
            if first_log_ns is None:
                first_log_ns = message.log_time_ns
            if rate > 0:
                due = started + (message.log_time_ns - first_log_ns) / 1e9 / rate
                delay = due - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
            out_key = remap_rig(message.key, rig)
            pub = publishers.get(out_key)
            if pub is None:
                pub = bus.session.declare_publisher(
                    out_key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
                )
                publishers[out_key] = pub
            pub.put(message.payload)
            stats.published += 1
            stats.per_key[out_key] = stats.per_key.get(out_key, 0) + 1
            if rate == 0 and stats.published % 256 == 0:
                await asyncio.sleep(0)  # let the loop breathe during a fast replay
    finally:
        for pub in publishers.values():
            pub.undeclare()
    stats.duration_s = time.monotonic() - started
    stats.truncated = reader.truncated
    log.info(
        "event=play_done path=%s published=%d skipped=%d duration_s=%.2f truncated=%s",
        path,
        stats.published,
        stats.skipped,
        stats.duration_s,
        reader.truncated,
    )
    return stats
