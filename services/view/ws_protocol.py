"""Foxglove WebSocket protocol v1 (subprotocol ``foxglove.websocket.v1``) as plain data: the
server's messages encoded, the client's messages parsed and checked; no socket, no clock.

Written from the public specification, foxglove/ws-protocol ``docs/spec.md``: JSON text
messages carry an ``op`` field; binary messages open with a one-byte opcode and carry
little-endian integers. Only the part a live viewer needs is here: ``serverInfo``, ``status``,
``advertise`` and ``unadvertise`` from the server, binary ``messageData`` (opcode 1:
subscription id uint32, log time uint64 ns, payload) and ``time`` (opcode 2), and the client's
``subscribe`` and ``unsubscribe``. Schemas travel as strings: base64 for the binary schema
encodings (``protobuf``, ``flatbuffer``), the text itself for the others (``jsonschema``,
``ros2msg``, ...), as foxglove-sdk's ``ws_protocol/schema.rs`` encodes them too.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from numbers import Integral

SUBPROTOCOL = "foxglove.websocket.v1"
#: Server binary opcodes (spec: "Binary messages").
MESSAGE_DATA = 0x01
TIME = 0x02
#: Status levels (spec: "Status").
INFO, WARNING, ERROR = 0, 1, 2
#: Schema encodings whose data is binary, so base64 in the JSON ``advertise``.
BINARY_SCHEMA_ENCODINGS = frozenset({"protobuf", "flatbuffer"})

_UINT32_MAX = 2**32 - 1
_UINT64_MAX = 2**64 - 1
_MESSAGE_DATA_HEAD = struct.Struct("<BIQ")
_TIME = struct.Struct("<BQ")


@dataclass(frozen=True)
class ChannelInfo:
    """One advertised channel: its id, topic, message encoding and schema (raw bytes)."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes

    def __post_init__(self) -> None:
        _check_uint32("channel id", self.id)
        if not self.topic:
            raise ValueError("channel topic must be a non-empty string")
        if not self.encoding:
            raise ValueError(f"channel {self.topic!r} needs a message encoding, got ''")


@dataclass(frozen=True)
class Subscribe:
    """A client's ``subscribe``: ``(subscription id, channel id)`` pairs."""

    subscriptions: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Unsubscribe:
    """A client's ``unsubscribe``: the subscription ids it ends."""

    subscription_ids: tuple[int, ...]


def schema_text(schema_encoding: str, data: bytes) -> str:
    """The ``schema`` string of an advertisement: base64 for binary encodings, else UTF-8 text.

    Raises
    ------
    ValueError
        If a text schema is not valid UTF-8.
    """
    if schema_encoding in BINARY_SCHEMA_ENCODINGS:
        return base64.b64encode(data).decode("ascii")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(
            f"a {schema_encoding!r} schema must be UTF-8 text (binary schemas: "
            f"{sorted(BINARY_SCHEMA_ENCODINGS)}), got undecodable bytes: {error}"
        ) from None


def server_info(
    name: str,
    session_id: str,
    capabilities: Iterable[str] = (),
    metadata: Mapping[str, str] | None = None,
) -> str:
    """The ``serverInfo`` a client receives first on connecting."""
    message = {"op": "serverInfo", "name": name, "capabilities": list(capabilities)}
    if metadata:
        message["metadata"] = dict(metadata)
    message["sessionId"] = session_id
    return json.dumps(message)


def status(level: int, message: str) -> str:
    """A ``status`` message: level 0 info, 1 warning, 2 error."""
    if level not in (INFO, WARNING, ERROR):
        raise ValueError(f"status level must be 0, 1 or 2, got {level!r}")
    return json.dumps({"op": "status", "level": level, "message": message})


def advertise(channels: Iterable[ChannelInfo]) -> str:
    """An ``advertise`` of ``channels`` (schemas as :func:`schema_text` strings)."""
    return json.dumps(
        {
            "op": "advertise",
            "channels": [
                {
                    "id": channel.id,
                    "topic": channel.topic,
                    "encoding": channel.encoding,
                    "schemaName": channel.schema_name,
                    "schema": schema_text(channel.schema_encoding, channel.schema),
                    "schemaEncoding": channel.schema_encoding,
                }
                for channel in channels
            ],
        }
    )


def unadvertise(channel_ids: Iterable[int]) -> str:
    """An ``unadvertise`` of channels no longer available."""
    return json.dumps({"op": "unadvertise", "channelIds": list(channel_ids)})


def message_data(subscription_id: int, log_time_ns: int, payload: bytes) -> bytes:
    """A binary ``messageData``: opcode 1, subscription id (uint32 LE), log time (uint64 LE, ns),
    the payload as the channel encodes it.

    Raises
    ------
    ValueError
        If an id or the time does not fit its unsigned field.
    """
    _check_uint32("subscription id", subscription_id)
    _check_uint64("log time (ns)", log_time_ns)
    return _MESSAGE_DATA_HEAD.pack(MESSAGE_DATA, subscription_id, log_time_ns) + payload


def time_message(stamp_ns: int) -> bytes:
    """A binary ``time``: opcode 2, the server's time (uint64 LE, ns)."""
    _check_uint64("time (ns)", stamp_ns)
    return _TIME.pack(TIME, stamp_ns)


def parse_message_data(frame: bytes) -> tuple[int, int, bytes]:
    """``(subscription id, log time ns, payload)`` of a binary ``messageData`` (the client side).

    Raises
    ------
    ValueError
        If the frame is shorter than its 13-byte head or its opcode is not 1.
    """
    if len(frame) < _MESSAGE_DATA_HEAD.size:
        raise ValueError(
            f"messageData needs at least {_MESSAGE_DATA_HEAD.size} bytes, got {len(frame)}"
        )
    opcode, subscription_id, log_time_ns = _MESSAGE_DATA_HEAD.unpack_from(frame)
    if opcode != MESSAGE_DATA:
        raise ValueError(f"messageData opcode must be {MESSAGE_DATA}, got {opcode}")
    return subscription_id, log_time_ns, bytes(frame[_MESSAGE_DATA_HEAD.size :])


def subscription_of(frame: bytes) -> int:
    """The subscription id of a binary ``messageData`` frame, its payload left uncopied."""
    return struct.unpack_from("<I", frame, 1)[0]


def parse_client_message(text: str) -> Subscribe | Unsubscribe:
    """A client's JSON text message as :class:`Subscribe` or :class:`Unsubscribe`.

    Raises
    ------
    ValueError
        If the text is not a JSON object with a known ``op``, or its fields are not what the
        spec asks for (ids: unsigned 32-bit integers).
    """
    try:
        message = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"a client message must be JSON, got {text[:80]!r}: {error}") from None
    if not isinstance(message, dict) or not isinstance(message.get("op"), str):
        raise ValueError(f"a client message must be a JSON object with an 'op', got {text[:80]!r}")
    op = message["op"]
    if op == "subscribe":
        items = message.get("subscriptions")
        if not isinstance(items, list):
            raise ValueError("subscribe needs 'subscriptions': a list of {id, channelId}")
        pairs = []
        for item in items:
            if not isinstance(item, dict):
                raise ValueError(f"a subscription must be {{id, channelId}}, got {item!r}")
            pairs.append(
                (
                    _check_uint32("subscription id", item.get("id")),
                    _check_uint32("channelId", item.get("channelId")),
                )
            )
        return Subscribe(tuple(pairs))
    if op == "unsubscribe":
        ids = message.get("subscriptionIds")
        if not isinstance(ids, list):
            raise ValueError("unsubscribe needs 'subscriptionIds': a list of subscription ids")
        return Unsubscribe(tuple(_check_uint32("subscription id", i) for i in ids))
    raise ValueError(f"unsupported client op {op!r}; this server takes subscribe, unsubscribe")


def _check_uint32(what: str, value) -> int:
    return _check_unsigned(what, value, _UINT32_MAX, "2**32 - 1")


def _check_uint64(what: str, value) -> int:
    return _check_unsigned(what, value, _UINT64_MAX, "2**64 - 1")


def _check_unsigned(what: str, value, largest: int, largest_text: str) -> int:
    # numpy integers are Integral but not int; a bool is an int but no id.
    if isinstance(value, bool) or not isinstance(value, Integral) or not 0 <= value <= largest:
        raise ValueError(f"{what} must be an integer in [0, {largest_text}], got {value!r}")
    return int(value)
