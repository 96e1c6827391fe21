"""Tests of schemas/base.py: the header and the strict message base."""

import pytest
from pydantic import ValidationError

from tmsbot.schemas.base import Header, now_ns


def test_header_round_trip_and_defaults():
    h = Header(stamp_ns=now_ns(), seq=3, frame_id="cam")
    back = Header.from_json(h.to_json())
    assert back == h
    assert back.source_stamp_ns == 0 and back.sent_ns == 0


@pytest.mark.parametrize(
    "payload, field",
    [
        ('{"stamp_ns":-1,"seq":0,"frame_id":"cam"}', "stamp_ns"),
        ('{"stamp_ns":1,"seq":-1,"frame_id":"cam"}', "seq"),
        ('{"stamp_ns":1,"seq":0,"frame_id":""}', "frame_id"),
        ('{"stamp_ns":1,"seq":0}', "frame_id"),
        ('{"stamp_ns":1,"seq":0,"frame_id":"cam","colour":"red"}', "colour"),
        ("not json at all", "json"),
    ],
)
def test_header_rejects(payload, field):
    with pytest.raises(ValidationError) as info:
        Header.from_json(payload)
    assert field in str(info.value).lower()


def test_schema_name_is_namespaced():
    assert Header.schema_name == "tmsbot.Header"
