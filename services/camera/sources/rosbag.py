"""A ROS recording (a ROS 1 bag, a ROS 2 bag, a ROS 2 MCAP file) as a camera source: its depth
images and camera info read with the ``rosbags`` library (the ``ros`` extra), played at their
stamps' pace and re-stamped to the wall clock."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header
from tmsbot.services.camera.sources.playback import Emit, ReplayStats, play_pass

log = logging.getLogger("tmsbot.camera")

#: Depth encodings played from ROS (sensor_msgs/Image): millimetres and metres.
ROS_DEPTH_ENCODINGS = {
    "16UC1": np.dtype("<u2"),
    "mono16": np.dtype("<u2"),
    "32FC1": np.dtype("<f4"),
}


def ros_image_array(msg) -> np.ndarray:
    """(height, width) pixels of a ``sensor_msgs/Image`` with a depth encoding (16UC1/mono16
    millimetres as uint16, 32FC1 metres as float32), row stride and byte order honoured."""
    dtype = ROS_DEPTH_ENCODINGS.get(msg.encoding)
    if dtype is None:
        raise ValueError(f"depth image encoding must be 16UC1 or 32FC1, got {msg.encoding!r}")
    if msg.is_bigendian:
        dtype = dtype.newbyteorder(">")
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)
    image = rows[:, : msg.width * dtype.itemsize].copy().view(dtype).reshape(msg.height, msg.width)
    return image.astype(dtype.newbyteorder("<"))


def ros_intrinsics(msg, camera_id: str) -> CameraIntrinsics:
    """CameraIntrinsics of a ``sensor_msgs/CameraInfo`` (ROS 2 ``k``/``d``, ROS 1 ``K``/``D``)."""
    k = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, dtype=np.float64)
    d = list(getattr(msg, "d", None) if hasattr(msg, "d") else msg.D)
    distortion = tuple(float(x) for x in (d + [0.0] * 5)[:5])
    return CameraIntrinsics(
        width=int(msg.width), height=int(msg.height), fx=float(k[0]), fy=float(k[4]),
        cx=float(k[2]), cy=float(k[5]), distortion=distortion, camera_id=camera_id,
    )  # fmt: skip


def ros_stamp_ns(msg) -> int:
    """A ROS header stamp (ROS 2 ``sec``/``nanosec``, ROS 1 ``secs``/``nsecs``) in ns."""
    stamp = msg.header.stamp
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


def read_ros_messages(path: Path, topics: list[str] | None = None):
    """Yield ``(topic, msgtype, log_time_ns, message)`` of a ROS recording in time order.

    ``path``: a ROS 1 ``.bag``, a ROS 2 bag folder (sqlite3 or MCAP storage, with its
    ``metadata.yaml``), or a single ROS 2 ``.mcap`` file (``ros2msg`` schemas, CDR messages,
    as ``tmsbot export --ros2`` writes). Read with the ``rosbags`` library (the ``ros`` extra).
    """
    path = Path(path)
    if path.is_file() and path.suffix == ".mcap":
        yield from _read_ros2_mcap_file(path, topics)
        return
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        for connection, log_time_ns, raw in reader.messages(connections=connections):
            yield (
                connection.topic,
                connection.msgtype,
                log_time_ns,
                reader.deserialize(raw, connection.msgtype),
            )


def _read_ros2_mcap_file(path: Path, topics: list[str] | None):
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    typestore = get_typestore(Stores.ROS2_HUMBLE)
    registered: set[str] = set()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=topics):
            if channel.message_encoding != "cdr" or schema is None:
                continue
            msgtype = schema.name
            if msgtype not in registered and msgtype not in typestore.types:
                typestore.register(get_types_from_msg(schema.data.decode(), msgtype))
            registered.add(msgtype)
            yield (
                channel.topic,
                msgtype,
                message.log_time,
                typestore.deserialize_cdr(message.data, msgtype),
            )


def ros_topics(path: Path) -> dict[str, str]:
    """``{topic: msgtype}`` of a ROS recording (see :func:`read_ros_messages`)."""
    path = Path(path)
    if path.is_file() and path.suffix == ".mcap":
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        return {
            c.topic: summary.schemas[c.schema_id].name
            for c in summary.channels.values()
            if c.schema_id in summary.schemas
        }
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return {c.topic: c.msgtype for c in reader.connections}


IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/Image")
INFO_TYPES = ("sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo")


def choose_ros_topics(topics: dict[str, str], depth_topic: str = "") -> tuple[str, str | None]:
    """(depth image topic, its camera info topic or None). Without ``depth_topic``: the image
    topic whose name says depth (``/kinect2/sd/image_depth_rect`` first), else the only one."""
    images = sorted(t for t, kind in topics.items() if kind in IMAGE_TYPES)
    if depth_topic:
        if depth_topic not in images:
            raise ValueError(f"no sensor_msgs/Image topic {depth_topic!r}; images: {images}")
        chosen = depth_topic
    else:
        depth = [t for t in images if "depth" in t]
        candidates = depth or images
        if len(candidates) != 1 and not depth:
            raise ValueError(f"which depth topic? set rosbag_depth_topic; images: {images}")
        rect = [t for t in candidates if t.endswith("image_depth_rect")]
        chosen = (rect or candidates)[0]
    infos = [t for t, kind in topics.items() if kind in INFO_TYPES]
    namespace = chosen.rsplit("/", 1)[0]
    sibling = [t for t in infos if t.rsplit("/", 1)[0] in (namespace, chosen)]
    return chosen, (sibling or sorted(infos) or [None])[0]


class RosbagSource:
    """Plays depth images (``sensor_msgs/Image``, 16UC1 mm or 32FC1 m) and their camera info
    from a ROS 1 bag, a ROS 2 bag or a ROS 2 MCAP file (the ``rosbags`` library).

    Timing and stamps as :class:`ReplaySource`: frames are played at ``rate`` times their
    header stamps' pace and re-stamped to the wall clock; the newest camera info published
    before a frame gives its intrinsics (frames before the first info carry none, and the
    node's defaults apply).

    Parameters
    ----------
    path : Path
        The recording (see :func:`read_ros_messages`).
    depth_topic : str
        The image topic; empty: chosen by :func:`choose_ros_topics`.
    loop, rate : as :class:`ReplaySource`.
    camera_id : str
        ``camera_id`` of the intrinsics built from the camera info.
    """

    name = "rosbag"

    def __init__(
        self,
        path: Path,
        depth_topic: str = "",
        loop: bool = False,
        rate: float = 1.0,
        camera_id: str = "rosbag",
    ) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"rosbag_file {self.path} does not exist")
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.depth_topic, self.info_topic = choose_ros_topics(ros_topics(self.path), depth_topic)
        self.loop, self.rate, self.camera_id = loop, float(rate), camera_id
        self.stats = ReplayStats()

    def frames(self) -> Iterator[tuple[int, DepthFrame]]:
        """(original stamp ns, frame) of one pass over the recording, in log-time order."""
        topics = [self.depth_topic] + ([self.info_topic] if self.info_topic else [])
        intrinsics = None
        seq = 0
        for topic, _, _, msg in read_ros_messages(self.path, topics):
            if topic == self.info_topic:
                intrinsics = ros_intrinsics(msg, self.camera_id)
                continue
            try:
                image = ros_image_array(msg)
                stamp = ros_stamp_ns(msg)
                header = Header(stamp_ns=max(stamp, 1), seq=seq, frame_id="cam")
                frame = DepthFrame.from_array(header, image, intrinsics=intrinsics)
            except (ValidationError, ValueError) as error:
                self.stats.count_invalid("rosbag_invalid", self.path, error)
                continue
            seq += 1
            yield stamp, frame

    async def run(self, emit: Emit) -> None:
        log.info(
            "event=rosbag_open file=%s depth=%s info=%s rate=%g loop=%s",
            self.path, self.depth_topic, self.info_topic, self.rate, self.loop,
        )  # fmt: skip
        while True:
            played = await play_pass(self.frames(), emit, self.stats, self.rate)
            if played == 0:
                raise ValueError(f"{self.path}: no depth frame on {self.depth_topic}")
            if not self.loop:
                log.info("event=rosbag_done file=%s passes=%d", self.path, self.stats.passes)
                return

    def detail(self) -> dict[str, str]:
        s = self.stats
        return {
            "rosbag_topic": self.depth_topic,
            "rosbag_frames": str(s.frames),
            "rosbag_invalid": str(s.invalid),
            "rosbag_offset_ns": str(s.offset_ns),
        }
