"""Reads tmsbot MCAP files in file order, including files cut short by a kill.

mcap's seeking reader needs the footer, which a SIGKILLed recorder never wrote. This reader
walks the records from the start and stops cleanly at the first incomplete record: every
message of every completed chunk is returned (each chunk's CRC checked), and
:attr:`RecordingReader.truncated` tells whether the file ended early.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk


@dataclass(frozen=True)
class RecordedMessage:
    """One recorded sample: its key, receive time (log_time) and the payload as received."""

    key: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    payload: bytes
    #: Who sent it (the channel's ``publisher`` metadata: zenoh's source id), "" if unknown.
    publisher: str = ""


class RecordingReader:
    """Sequential reader of one MCAP file.

    Iterate :meth:`messages` once; afterwards :attr:`truncated`, :attr:`error`,
    :attr:`metadata`, :attr:`chunks` and :attr:`schemas` describe what was read.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.truncated = False
        self.error = ""
        self.finished = False
        self.chunks = 0
        self.metadata: dict[str, dict[str, str]] = {}
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}

    def messages(self) -> Iterator[RecordedMessage]:
        """Messages in file order; stops (without raising) where the file is cut or corrupt."""
        with open(self.path, "rb") as stream:
            reader = StreamReader(stream, emit_chunks=True, record_size_limit=1 << 32)
            records = reader.records
            while True:
                try:
                    record = next(records)
                    inner = (
                        breakup_chunk(record, validate_crc=True)
                        if isinstance(record, Chunk)
                        else [record]
                    )
                except StopIteration:
                    self.finished = True
                    return
                except Exception as error:  # noqa: BLE001 - zstd/lz4/struct/CRC errors all mean 'cut here'
                    # A record cut by the kill (short read, bad length, failed CRC or
                    # decompression): everything before it was complete.
                    self.truncated = True
                    self.error = f"{type(error).__name__}: {error}"[:200]
                    return
                if isinstance(record, Chunk):
                    self.chunks += 1
                for item in inner:
                    if isinstance(item, Schema):
                        self.schemas[item.id] = item
                    elif isinstance(item, Channel):
                        self.channels[item.id] = item
                    elif isinstance(item, Metadata):
                        self.metadata[item.name] = dict(item.metadata)
                    elif isinstance(item, Message):
                        channel = self.channels.get(item.channel_id)
                        if channel is None:
                            continue
                        yield RecordedMessage(
                            key=channel.topic,
                            log_time_ns=item.log_time,
                            publish_time_ns=item.publish_time,
                            sequence=item.sequence,
                            payload=bytes(item.data),
                            publisher=channel.metadata.get("publisher", ""),
                        )
                    elif isinstance(item, DataEnd | Footer):
                        continue


def read_messages(path: str | Path) -> list[RecordedMessage]:
    """Every readable message of a file, in file order (see :class:`RecordingReader`)."""
    return list(RecordingReader(path).messages())
