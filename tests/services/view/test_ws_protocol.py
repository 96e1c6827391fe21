"""foxglove.websocket.v1 messages: the layouts of foxglove/ws-protocol docs/spec.md, byte for byte
where the spec fixes them, and every malformed client message refused with its reason."""

from __future__ import annotations

import base64
import json
import struct

import numpy as np
import pytest

from tmsbot.services.view import ws_protocol as wsp


def channel(**overrides) -> wsp.ChannelInfo:
    fields = {
        "id": 3,
        "topic": "/viz/tf",
        "encoding": "protobuf",
        "schema_name": "foxglove.FrameTransforms",
        "schema_encoding": "protobuf",
        "schema": b"\x0a\x00\xff binary descriptor",
    }
    return wsp.ChannelInfo(**{**fields, **overrides})


def test_message_data_is_opcode_subscription_time_payload_little_endian():
    frame = wsp.message_data(7, 1_798_000_000_123_456_789, b"payload")
    # spec "Message Data": 1 byte opcode 0x01, uint32 subscription id, uint64 time, payload
    assert (
        frame
        == b"\x01"
        + struct.pack("<I", 7)
        + struct.pack("<Q", 1_798_000_000_123_456_789)
        + b"payload"
    )
    assert wsp.parse_message_data(frame) == (7, 1_798_000_000_123_456_789, b"payload")
    assert wsp.subscription_of(frame) == 7


def test_message_data_takes_numpy_integers_and_the_extremes():
    frame = wsp.message_data(np.uint32(2**32 - 1), np.int64(0), b"")
    assert wsp.parse_message_data(frame) == (2**32 - 1, 0, b"")
    frame = wsp.message_data(0, 2**64 - 1, b"x")
    assert wsp.parse_message_data(frame) == (0, 2**64 - 1, b"x")


@pytest.mark.parametrize(
    ("subscription_id", "log_time_ns", "match"),
    [
        (-1, 0, r"subscription id must be an integer in \[0, 2\*\*32 - 1\], got -1"),
        (2**32, 0, "subscription id must be"),
        (True, 0, "subscription id must be"),
        (1, -5, r"log time \(ns\) must be an integer in \[0, 2\*\*64 - 1\], got -5"),
        (1, 1.5e18, "log time"),
    ],
)
def test_message_data_refuses_what_does_not_fit_its_field(subscription_id, log_time_ns, match):
    with pytest.raises(ValueError, match=match):
        wsp.message_data(subscription_id, log_time_ns, b"")


def test_parse_message_data_refuses_short_frames_and_other_opcodes():
    with pytest.raises(ValueError, match="at least 13 bytes, got 12"):
        wsp.parse_message_data(b"\x01" + bytes(11))
    with pytest.raises(ValueError, match="opcode must be 1, got 2"):
        wsp.parse_message_data(wsp.time_message(5) + bytes(4))


def test_time_is_opcode_two_and_a_uint64():
    assert wsp.time_message(42) == b"\x02" + struct.pack("<Q", 42)


def test_advertise_sends_binary_schemas_as_base64_and_text_schemas_as_text():
    json_schema = json.dumps({"type": "object", "title": "Héad"}).encode()
    message = json.loads(
        wsp.advertise(
            [
                channel(),
                channel(
                    id=4,
                    topic="tmsbot/bench/sim/truth/state",
                    encoding="json",
                    schema_name="tmsbot.SimTruth",
                    schema_encoding="jsonschema",
                    schema=json_schema,
                ),
            ]
        )
    )
    assert message["op"] == "advertise"
    binary, text = message["channels"]
    assert binary == {
        "id": 3,
        "topic": "/viz/tf",
        "encoding": "protobuf",
        "schemaName": "foxglove.FrameTransforms",
        "schema": base64.b64encode(b"\x0a\x00\xff binary descriptor").decode(),
        "schemaEncoding": "protobuf",
    }
    assert json.loads(text["schema"]) == {"type": "object", "title": "Héad"}
    assert text["schemaEncoding"] == "jsonschema"


def test_a_text_schema_must_be_utf8():
    with pytest.raises(ValueError, match="'jsonschema' schema must be UTF-8 text"):
        wsp.schema_text("jsonschema", b"\xff\xfe")
    assert wsp.schema_text("flatbuffer", b"\xff") == "/w=="


def test_channel_info_checks_its_fields():
    with pytest.raises(ValueError, match="channel id must be an integer"):
        channel(id=-1)
    with pytest.raises(ValueError, match="topic must be a non-empty string"):
        channel(topic="")
    with pytest.raises(ValueError, match="needs a message encoding"):
        channel(encoding="")


def test_server_info_status_unadvertise():
    info = json.loads(wsp.server_info("tmsbot", "17", metadata={"fg-library": "x"}))
    assert info == {
        "op": "serverInfo",
        "name": "tmsbot",
        "capabilities": [],
        "metadata": {"fg-library": "x"},
        "sessionId": "17",
    }
    assert json.loads(wsp.status(wsp.WARNING, "slow")) == {
        "op": "status",
        "level": 1,
        "message": "slow",
    }
    with pytest.raises(ValueError, match="status level must be 0, 1 or 2, got 3"):
        wsp.status(3, "?")
    assert json.loads(wsp.unadvertise([1, 2])) == {"op": "unadvertise", "channelIds": [1, 2]}


def test_parse_subscribe_and_unsubscribe():
    text = json.dumps(
        {"op": "subscribe", "subscriptions": [{"id": 0, "channelId": 3}, {"id": 1, "channelId": 5}]}
    )
    assert wsp.parse_client_message(text) == wsp.Subscribe(((0, 3), (1, 5)))
    text = json.dumps({"op": "unsubscribe", "subscriptionIds": [0, 1]})
    assert wsp.parse_client_message(text) == wsp.Unsubscribe((0, 1))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("not json", "must be JSON, got 'not json'"),
        ("[1, 2]", "JSON object with an 'op'"),
        ('{"op": 3}', "JSON object with an 'op'"),
        ('{"op": "subscribe"}', "subscribe needs 'subscriptions'"),
        ('{"op": "subscribe", "subscriptions": [7]}', r"a subscription must be \{id, channelId\}"),
        ('{"op": "subscribe", "subscriptions": [{"id": 1}]}', "channelId must be an integer"),
        ('{"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 1}]}', "subscription id"),
        ('{"op": "unsubscribe", "subscriptionIds": 4}', "unsubscribe needs 'subscriptionIds'"),
        ('{"op": "unsubscribe", "subscriptionIds": ["a"]}', "subscription id must be"),
        ('{"op": "getParameters", "parameterNames": []}', "unsupported client op 'getParameters'"),
    ],
)
def test_parse_client_message_refuses_malformed_messages(text, match):
    with pytest.raises(ValueError, match=match):
        wsp.parse_client_message(text)
