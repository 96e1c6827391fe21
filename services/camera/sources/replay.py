"""A recorded MCAP file (the recorder's JSON messages, topic = key expression) as a camera
source, played at its recorded pace and re-stamped to the wall clock."""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

from pydantic import ValidationError

from tmsbot.schemas import DepthFrame, InfraredFrame
from tmsbot.services.camera.sources.playback import Emit, ReplayStats, play_pass

log = logging.getLogger("tmsbot.camera")


def topic_matches(topic: str, name: str) -> bool:
    """True if an MCAP topic (a key expression) is the registry key ``name`` of any rig."""
    return topic == name or topic.endswith("/" + name)


def choose_topics(topics: Iterable[str], names: Iterable[str]) -> list[str]:
    """Topics of the first registry name in ``names`` that any topic matches (else [])."""
    topics = sorted(set(topics))
    for name in names:
        chosen = [t for t in topics if topic_matches(t, name)]
        if chosen:
            return chosen
    return []


class ReplaySource:
    """Plays depth and IR frames recorded in an MCAP file (JSON messages, topic = key expression).

    Each frame is re-stamped to the wall-clock time it is played at, so downstream staleness
    checks pass; the original stamp is logged (``event=replay_pass`` gives the mapping per pass,
    DEBUG ``event=replay_frame`` per frame) and the last offset is in the heartbeat detail.

    Parameters
    ----------
    path : Path
        The MCAP file (from the recorder, or any file with ``*/camera/depth`` or ``*/sim/depth``).
    loop : bool
        Play again from the start at the end; otherwise :meth:`run` returns.
    rate : float
        Playback speed against the recorded stamps (1 = original timing).
    depth_keys, ir_keys : tuple of str
        Registry names tried in order; the first that matches a topic is played.
    """

    name = "replay"

    def __init__(
        self,
        path: Path,
        loop: bool = False,
        rate: float = 1.0,
        depth_keys: tuple[str, ...] = ("camera/depth", "sim/depth"),
        ir_keys: tuple[str, ...] = ("camera/ir", "sim/ir"),
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"replay_file {self.path} does not exist")
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.loop = loop
        self.rate = float(rate)
        self.depth_keys = tuple(depth_keys)
        self.ir_keys = tuple(ir_keys)
        self.stats = ReplayStats()
        self._models: dict[str, type[DepthFrame] | type[InfraredFrame]] = {}
        self._has_summary = True
        self._truncation_logged = False
        self._topic = ""  # the topic of the frame being played, for its DEBUG line

    def _summary(self):
        """The file's summary, or None when it has none (a recording cut short)."""
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        with open(self.path, "rb") as f:
            try:
                return make_reader(f).get_summary()
            except (McapError, EOFError, ValueError, struct.error):
                return None

    def _records(self, topics: list[str] | None = None) -> Iterator[tuple[str, bytes]]:
        """(topic, JSON payload) of the file's messages, in log-time order.

        A file without a summary (a recorder killed mid-write) is read from the start up to its
        last whole record; the truncation is logged once.
        """
        from mcap.exceptions import McapError
        from mcap.reader import NonSeekingReader, make_reader

        with open(self.path, "rb") as f:
            if self._has_summary:
                messages = make_reader(f).iter_messages(topics=topics)
            else:  # file order: a log-time sort would read to the broken end before yielding
                messages = NonSeekingReader(f).iter_messages(topics=topics, log_time_order=False)
            try:
                for _, channel, message in messages:
                    yield channel.topic, message.data
            except (McapError, EOFError, ValueError, struct.error) as error:
                if not self._truncation_logged:
                    self._truncation_logged = True
                    log.warning("event=replay_truncated file=%s error=%r", self.path, str(error))

    def _topics(self) -> dict[str, type[DepthFrame] | type[InfraredFrame]]:
        summary = self._summary()
        self._has_summary = summary is not None
        if summary is not None and summary.channels:
            topics = {c.topic for c in summary.channels.values()}
        else:  # no summary: find the channels by reading the file
            topics = {topic for topic, _ in self._records()}
        depth = choose_topics(topics, self.depth_keys)
        if not depth:
            raise ValueError(
                f"{self.path} has no depth channel matching {self.depth_keys}; "
                f"topics: {sorted(topics)}"
            )
        models = {t: DepthFrame for t in depth}
        models |= {t: InfraredFrame for t in choose_topics(topics, self.ir_keys)}
        return models

    def _messages(self) -> Iterator[tuple[str, bytes]]:
        return self._records(list(self._models))

    def frames(self) -> Iterator[tuple[int, DepthFrame | InfraredFrame]]:
        """(original stamp ns, frame) of one pass over the file; invalid messages are counted."""
        for topic, data in self._messages():
            try:
                frame = self._models[topic].from_json(data)
            except (ValidationError, ValueError) as error:
                self.stats.count_invalid("replay_invalid", self.path, error)
                continue
            self._topic = topic
            yield frame.header.stamp_ns, frame

    def _on_due(self, original_ns: int, stamp_ns: int, started: bool) -> None:
        if started:
            log.info(
                "event=replay_pass file=%s pass=%d original_t0_ns=%d t0_ns=%d rate=%g",
                self.path,
                self.stats.passes,
                original_ns,
                stamp_ns,
                self.rate,
            )
        log.debug(
            "event=replay_frame topic=%s original_stamp_ns=%d stamp_ns=%d",
            self._topic,
            original_ns,
            stamp_ns,
        )

    async def run(self, emit: Emit) -> None:
        self._models = self._topics()
        log.info(
            "event=replay_open file=%s topics=%s rate=%g loop=%s",
            self.path,
            ",".join(sorted(self._models)),
            self.rate,
            self.loop,
        )
        while True:
            played = await play_pass(self.frames(), emit, self.stats, self.rate, self._on_due)
            if played == 0:
                raise ValueError(f"{self.path}: no valid frame to replay")
            if not self.loop:
                log.info("event=replay_done file=%s passes=%d", self.path, self.stats.passes)
                return

    def detail(self) -> dict[str, str]:
        s = self.stats
        return {
            "replay_passes": str(s.passes),
            "replay_frames": str(s.frames),
            "replay_invalid": str(s.invalid),
            "replay_offset_ns": str(s.offset_ns),
            "replay_last_original_stamp_ns": str(s.last_original_stamp_ns),
        }
