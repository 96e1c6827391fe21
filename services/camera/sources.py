"""Frame sources of the camera service: the simulator's keys, a recorded MCAP file, a ROS
recording (bag or MCAP), a real device.

A source runs as ``await source.run(emit)`` and calls ``emit(frame, stamp_ns, source_stamp_ns)``
for every depth or infrared frame it gets, with ``frame.header.seq`` left as the source numbered
it (the node counts gaps from it). Sources do I/O by nature, so they are kept apart from the
pure filters; each is small enough to read at once.
"""

from __future__ import annotations

import asyncio
import ctypes
import logging
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header, InfraredFrame, now_ns

log = logging.getLogger("tmsbot.camera")

#: ``emit(frame, stamp_ns, source_stamp_ns)``; a source that receives its frames (the
#: simulator's keys) also passes ``recv_ns=`` (wall clock, ns), for the relay's own time.
Emit = Callable[..., None]


class NoDeviceError(RuntimeError):
    """No depth camera could be opened; the message lists every API tried and what it said."""


# --------------------------------------------------------------------------- simulator
class SimSource:
    """Frames the simulator publishes on ``sim/depth`` and ``sim/ir``.

    The simulator's stamp is kept (it is the measurement time) and becomes the source stamp.
    Only the newest frame of each key is taken up, so a slow consumer skips, never queues.
    With ``on_arrival`` a depth frame is emitted on the bus's receiving thread as soon as it
    is admitted (``emit`` must then be safe against the loop), not once the event loop has
    woken for it.
    """

    name = "sim"

    def __init__(self, bus, on_arrival: bool = False) -> None:
        self.bus = bus
        self.on_arrival = on_arrival

    async def run(self, emit: Emit) -> None:
        ir = self.bus.subscribe("sim/ir", InfraredFrame)
        if not self.on_arrival:
            depth = self.bus.subscribe("sim/depth", DepthFrame)
            await asyncio.gather(self._relay(depth, emit), self._relay(ir, emit))
            return

        def relay(frame: DepthFrame, recv_ns: int) -> None:
            emit(frame, frame.header.stamp_ns, frame.header.stamp_ns, recv_ns=recv_ns)

        self.bus.subscribe("sim/depth", DepthFrame, callback=relay)
        await self._relay(ir, emit)

    @staticmethod
    async def _relay(sub, emit: Emit) -> None:
        async for frame in sub:
            emit(frame, frame.header.stamp_ns, frame.header.stamp_ns, recv_ns=sub.last_recv_ns)

    def detail(self) -> dict[str, str]:
        return {}


# --------------------------------------------------------------------------- replay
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


@dataclass
class ReplayStats:
    passes: int = 0
    frames: int = 0
    invalid: int = 0
    #: new stamp - original stamp of the last frame played (ns).
    offset_ns: int = 0
    last_original_stamp_ns: int = 0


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
            played = await self._play_once(emit)
            if played == 0:
                raise ValueError(f"{self.path}: no valid frame to replay")
            if not self.loop:
                log.info("event=replay_done file=%s passes=%d", self.path, self.stats.passes)
                return

    async def _play_once(self, emit: Emit) -> int:
        """One pass over the file at the set rate; returns the number of frames played."""
        self.stats.passes += 1
        t0_orig = t0_wall = None
        played = 0
        for topic, data in self._messages():
            model = self._models[topic]
            try:
                frame = model.from_json(data)
            except (ValidationError, ValueError) as error:
                self.stats.invalid += 1
                if self.stats.invalid == 1:
                    log.warning(
                        "event=replay_invalid file=%s error=%r", self.path, str(error)[:200]
                    )
                continue
            orig = frame.header.stamp_ns
            wall = now_ns()
            if t0_orig is None or orig < t0_orig:
                t0_orig, t0_wall = orig, wall
                log.info(
                    "event=replay_pass file=%s pass=%d original_t0_ns=%d t0_ns=%d rate=%g",
                    self.path,
                    self.stats.passes,
                    t0_orig,
                    t0_wall,
                    self.rate,
                )
            due = t0_wall + int((orig - t0_orig) / self.rate)
            if due - wall > 0:
                await asyncio.sleep((due - wall) * 1e-9)
            elif wall - due > 500_000_000:  # fell far behind (a stall): restart the schedule
                t0_orig, t0_wall, due = orig, wall, wall
            stamp = due
            self.stats.offset_ns = stamp - orig
            self.stats.last_original_stamp_ns = orig
            log.debug(
                "event=replay_frame topic=%s original_stamp_ns=%d stamp_ns=%d", topic, orig, stamp
            )
            emit(frame, stamp, stamp)
            played += 1
            self.stats.frames += 1
            await asyncio.sleep(0)  # let the publishers' loop breathe at any rate
        return played

    def detail(self) -> dict[str, str]:
        s = self.stats
        return {
            "replay_passes": str(s.passes),
            "replay_frames": str(s.frames),
            "replay_invalid": str(s.invalid),
            "replay_offset_ns": str(s.offset_ns),
            "replay_last_original_stamp_ns": str(s.last_original_stamp_ns),
        }


# --------------------------------------------------------------------------- ROS recordings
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
                self.stats.invalid += 1
                if self.stats.invalid == 1:
                    log.warning("event=rosbag_invalid file=%s error=%r", self.path, str(error))
                continue
            seq += 1
            yield stamp, frame

    async def run(self, emit: Emit) -> None:
        log.info(
            "event=rosbag_open file=%s depth=%s info=%s rate=%g loop=%s",
            self.path, self.depth_topic, self.info_topic, self.rate, self.loop,
        )  # fmt: skip
        while True:
            self.stats.passes += 1
            t0_orig = t0_wall = None
            played = 0
            for orig, frame in self.frames():
                wall = now_ns()
                if t0_orig is None or orig < t0_orig:
                    t0_orig, t0_wall = orig, wall
                due = t0_wall + int((orig - t0_orig) / self.rate)
                if due > wall:
                    await asyncio.sleep((due - wall) * 1e-9)
                elif wall - due > 500_000_000:  # fell far behind: restart the schedule
                    t0_orig, t0_wall, due = orig, wall, wall
                self.stats.offset_ns, self.stats.last_original_stamp_ns = due - orig, orig
                emit(frame, due, due)
                played += 1
                self.stats.frames += 1
                await asyncio.sleep(0)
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


# --------------------------------------------------------------------------- device
class _RealSense:
    """An open RealSense camera through ``open3d.t.io.RealSenseSensor``."""

    api = "open3d.t.io.RealSenseSensor"

    def __init__(self, o3d, index: int) -> None:
        self.sensor = o3d.t.io.RealSenseSensor()
        self.sensor.init_sensor(o3d.t.io.RealSenseSensorConfig(), index)
        self.sensor.start_capture(False)
        meta = self.sensor.get_metadata()
        K = np.asarray(meta.intrinsics.intrinsic_matrix)
        self.intrinsics = CameraIntrinsics(
            width=meta.width,
            height=meta.height,
            fx=K[0, 0],
            fy=K[1, 1],
            cx=K[0, 2],
            cy=K[1, 2],
            camera_id=f"realsense-{meta.serial_number}"[:64],
        )
        self._to_mm = 1000.0 / float(meta.depth_scale)  # raw units are 1 / depth_scale m

    def capture(self) -> np.ndarray:
        rgbd = self.sensor.capture_frame(True, False)
        raw = np.asarray(rgbd.depth.to_legacy())
        if raw.ndim == 3:
            raw = raw[..., 0]
        if abs(self._to_mm - 1.0) < 1e-9:
            return np.ascontiguousarray(raw, dtype=np.uint16)
        return np.clip(np.rint(raw * self._to_mm), 0, 65535).astype(np.uint16)

    def close(self) -> None:
        self.sensor.stop_capture()


class _AzureKinect:
    """An open Azure Kinect through ``open3d.io.AzureKinectSensor`` (native depth geometry)."""

    api = "open3d.io.AzureKinectSensor"

    def __init__(self, sensor, intrinsics: CameraIntrinsics) -> None:
        self.sensor = sensor
        # open3d does not expose the depth camera's factory calibration: settings are used.
        self.intrinsics = intrinsics

    def capture(self) -> np.ndarray:
        while True:
            rgbd = self.sensor.capture_frame(False)
            if rgbd is not None:
                return np.ascontiguousarray(np.asarray(rgbd.depth), dtype=np.uint16)

    def close(self) -> None:
        self.sensor.disconnect()


class DeviceSource:
    """A real depth camera, read through open3d's sensor support.

    What is tried, in order for ``api="auto"``:

    1. RealSense: ``open3d.t.io.RealSenseSensor.list_devices()``; if it lists a device,
       ``init_sensor(RealSenseSensorConfig(), index)`` and ``start_capture``; intrinsics and
       depth scale from ``get_metadata()``.
    2. Azure Kinect: first ``ctypes.CDLL("libk4a.so")``, because open3d 0.20's
       ``AzureKinectSensor.connect`` aborts the whole process (an uncaught C++ exception) when
       the Azure Kinect SDK is missing; only if the SDK loads, ``connect(index)``. Depth is read
       in the depth camera's own geometry (no alignment to colour) and the intrinsics come from
       the settings, as open3d does not expose the device's calibration.

    Not tried (not available through open3d): Kinect v2 (libfreenect2), OAK-D, Orbbec, ZED.
    Verified here only in the failure path (no camera attached, no libk4a.so; open3d's pip
    wheel has RealSense support built in): the capture paths are untested against hardware.
    Stamps are the host time a frame is returned, not the exposure time.

    Raises
    ------
    NoDeviceError
        From :meth:`open` / :meth:`run`, naming each API tried and why it gave no device.
    """

    name = "device"

    def __init__(self, api: str, index: int, intrinsics: CameraIntrinsics) -> None:
        if api not in ("auto", "realsense", "azure_kinect"):
            raise ValueError(f"api must be auto, realsense or azure_kinect, got {api!r}")
        self.api = api
        self.index = int(index)
        self.fallback_intrinsics = intrinsics
        self.opened_api = ""
        self.frames = 0

    def _try_realsense(self, o3d, tried: list[str]):
        try:
            found = bool(o3d.t.io.RealSenseSensor.list_devices())
        except Exception as error:  # noqa: BLE001 - reported in the error message
            tried.append(f"{_RealSense.api}.list_devices() failed: {error}")
            return None
        if not found:
            tried.append(f"{_RealSense.api}.list_devices(): no RealSense device found")
            return None
        try:
            return _RealSense(o3d, self.index)
        except Exception as error:  # noqa: BLE001
            tried.append(f"{_RealSense.api} device {self.index} could not be opened: {error}")
            return None

    def _try_azure(self, o3d, tried: list[str]):
        try:
            ctypes.CDLL("libk4a.so")
        except OSError as error:
            tried.append(
                f"{_AzureKinect.api}: Azure Kinect SDK (libk4a.so) not loadable ({error}); "
                "connect() not called, so no device found"
            )
            return None
        sensor = o3d.io.AzureKinectSensor(o3d.io.AzureKinectSensorConfig())
        if not sensor.connect(self.index):
            tried.append(f"{_AzureKinect.api}.connect({self.index}) failed: no device found")
            return None
        return _AzureKinect(sensor, self.fallback_intrinsics)

    def open(self):
        """Open the first camera found; raises NoDeviceError listing every API tried."""
        import open3d as o3d

        tried: list[str] = []
        order = {"auto": ("realsense", "azure_kinect")}.get(self.api, (self.api,))
        for api in order:
            device = (self._try_realsense if api == "realsense" else self._try_azure)(o3d, tried)
            if device is not None:
                self.opened_api = device.api
                log.info("event=device_open api=%s index=%d", device.api, self.index)
                return device
        raise NoDeviceError("no depth camera found; tried: " + "; ".join(tried))

    async def run(self, emit: Emit) -> None:
        device = self.open()
        try:
            while True:
                depth_mm = await asyncio.to_thread(device.capture)
                stamp = now_ns()
                header = Header(stamp_ns=stamp, seq=self.frames, frame_id="cam")
                frame = DepthFrame.from_array(header, depth_mm, intrinsics=device.intrinsics)
                self.frames += 1
                emit(frame, stamp, stamp)
        finally:
            device.close()

    def detail(self) -> dict[str, str]:
        return {"device_api": self.opened_api or "none"}
