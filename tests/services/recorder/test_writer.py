"""Tests of services/recorder/writer.py: a channel per key and publisher, read back."""

from tmsbot.services.recorder import writer as writer_module
from tmsbot.services.recorder.reader import RecordingReader
from tmsbot.services.recorder.writer import McapRecordWriter

KEY = "tmsbot/bench/motion_compensator/goal"
PAYLOAD = b'{"header": {"stamp_ns": 5, "seq": %d, "frame_id": "base"}}'


def test_each_publisher_gets_its_own_channel_and_is_read_back(tmp_path):
    path = tmp_path / "two.mcap"
    w = McapRecordWriter(path)
    for i in range(3):
        w.write(KEY, PAYLOAD % i, 10 + i, "aaaa")
        w.write(KEY, PAYLOAD % (100 + i), 20 + i, "bbbb")
    w.write(KEY, PAYLOAD % 7, 30)  # a caller that does not know the publisher
    w.close()
    reader = RecordingReader(path)
    messages = list(reader.messages())
    assert [m.publisher for m in messages] == ["aaaa", "bbbb"] * 3 + [""]
    assert {m.key for m in messages} == {KEY}
    by_publisher = {}
    for c in reader.channels.values():
        by_publisher[c.metadata.get("publisher", "")] = c.metadata.get("registry_name")
    assert by_publisher == {
        "aaaa": "motion_compensator/goal",
        "bbbb": "motion_compensator/goal",
        "": "motion_compensator/goal",
    }


def test_publishers_past_the_cap_share_one_other_channel(tmp_path, monkeypatch):
    monkeypatch.setattr(writer_module, "MAX_PUBLISHERS_PER_KEY", 2)
    path = tmp_path / "many.mcap"
    w = McapRecordWriter(path)
    for i in range(5):
        w.write(KEY, PAYLOAD % i, 10 + i, f"p{i}")
    w.close()
    reader = RecordingReader(path)
    assert [m.publisher for m in reader.messages()] == ["p0", "p1", "other", "other", "other"]
    assert len(reader.channels) == 3
