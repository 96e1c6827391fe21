"""Fixtures of the camera tests: small MCAP files of depth and IR frames, as the recorder writes."""

import json

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header, InfraredFrame

INTRINSICS = CameraIntrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
PERIOD_NS = 33_333_333


def write_frames(
    path, n=4, rig="bench", depth_key="sim/depth", t0_ns=1_000_000_000, junk=0, cut=False
):
    """A small MCAP file like the recorder's: JSON depth + IR frames, topic = key expression.

    ``cut``: end the file like a killed recorder's: no summary, the last record half written.
    """
    rng = np.random.default_rng(7)
    images = [rng.integers(500, 1500, (48, 64)).astype(np.uint16) for _ in range(n)]
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.NONE, use_chunking=not cut)
        writer.start(profile="", library="test")
        ids = {}
        for key, model in ((depth_key, DepthFrame), ("sim/ir", InfraredFrame)):
            schema = writer.register_schema(
                name=model.schema_name,
                encoding="jsonschema",
                data=json.dumps(model.model_json_schema()).encode(),
            )
            ids[key] = writer.register_channel(
                topic=f"tmsbot/{rig}/{key}", message_encoding="json", schema_id=schema
            )
        for k, image in enumerate(images):
            stamp = t0_ns + k * PERIOD_NS
            header = Header(stamp_ns=stamp, seq=k, frame_id="kinect", source_stamp_ns=stamp)
            depth = DepthFrame.from_array(header, image, intrinsics=INTRINSICS)
            ir = InfraredFrame.from_array(header, image // 2)
            for key, msg in ((depth_key, depth), ("sim/ir", ir)):
                writer.add_message(ids[key], stamp, msg.to_json(), stamp, k)
        for _ in range(junk):
            writer.add_message(ids[depth_key], t0_ns, b"{not json", t0_ns, 0)
        if cut:
            f.truncate(f.tell() - 50)
        else:
            writer.finish()
    return images


@pytest.fixture
def intrinsics() -> CameraIntrinsics:
    return INTRINSICS


@pytest.fixture(name="write_frames")
def write_frames_fixture():
    """``write_frames(path, n=4, rig, depth_key, t0_ns, junk)`` -> the (48, 64) images written."""
    return write_frames
