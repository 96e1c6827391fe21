"""ROS recordings in and out: services/camera/sources/rosbag.py's RosbagSource (ROS 1 bags, ROS 2
bags with sqlite3 or MCAP storage, bare ROS 2 MCAP files; 16UC1 and 32FC1) and
services/recorder/export_ros2.py. Bags are written with ``rosbags`` itself, from frames of the
simulated head rendered by the simulator's Kinect model."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
import rosbags  # noqa: F401 - the ros extra, in .[dev]: a missing one fails
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header, Pose, Transform
from tmsbot.services.camera.sources.rosbag import RosbagSource, read_ros_messages, ros_topics
from tmsbot.services.head_tracker.tracker import HeadTracker
from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import DepthRenderer, Intrinsics, KinectNoise

from support import turning_head_pose

K = Intrinsics()
PERIOD_NS = 33_333_333
T0_NS = 1_700_000_000_000_000_000
DEPTH, INFO = "/kinect2/sd/image_depth_rect", "/kinect2/sd/camera_info"


@pytest.fixture(scope="module")
def rendered():
    """(H, W) uint16 depth (mm) of the simulated head: 8 still frames, then 22 moving."""
    V, F = head_mesh()
    renderer = DepthRenderer(K, KinectNoise(), seed=3)
    renderer.add_mesh("head", V, F)
    frames = []
    for t in [0.0] * 8 + list(np.arange(1, 23) / 30.0):
        renderer.set_pose("head", turning_head_pose(t))
        frames.append(renderer.render(np.eye(4), with_truth=False).depth_mm)
    return frames


def _messages(typestore, ros1: bool, encoding: str, frames):
    """(topic, msgtype, stamp_ns, message): a camera info, then images with their infos."""
    t = typestore.types
    ns = "" if ros1 else "/msg"

    def header(stamp_ns):
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        if ros1:
            stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
            return t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="kinect2_ir_optical_frame")
        stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id="kinect2_ir_optical_frame")

    info_fields = dict(
        height=K.height, width=K.width, distortion_model="plumb_bob",
        d=np.zeros(5), k=np.array([K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1.0]),
        r=np.eye(3).ravel(), p=np.array([K.fx, 0, K.cx, 0, 0, K.fy, K.cy, 0, 0, 0, 1.0, 0]),
        binning_x=0, binning_y=0,
        roi=t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    )  # fmt: skip
    if ros1:  # ROS 1 spells these D, K, R, P
        info_fields = {{"d": "D", "k": "K", "r": "R", "p": "P"}.get(k, k): v
                       for k, v in info_fields.items()}  # fmt: skip
    out = []
    for i, depth_mm in enumerate(frames):
        stamp = T0_NS + i * PERIOD_NS
        if encoding == "16UC1":
            pixels = depth_mm
        else:
            pixels = np.where(depth_mm > 0, depth_mm.astype(np.float32) / 1000.0, np.nan)
            pixels = pixels.astype(np.float32)
        image = t["sensor_msgs/msg/Image"](
            header=header(stamp), height=pixels.shape[0], width=pixels.shape[1],
            encoding=encoding, is_bigendian=0, step=pixels.shape[1] * pixels.itemsize,
            data=np.frombuffer(pixels.tobytes(), dtype=np.uint8),
        )  # fmt: skip
        info = t["sensor_msgs/msg/CameraInfo"](header=header(stamp), **info_fields)
        out.append((INFO, f"sensor_msgs{ns}/CameraInfo", stamp, info))
        out.append((DEPTH, f"sensor_msgs{ns}/Image", stamp, image))
    return out


def write_ros1_bag(path, frames, encoding="16UC1"):
    """A ROS 1 bag as iai_kinect2's recordings: image_depth_rect + camera_info."""
    typestore = get_typestore(Stores.ROS1_NOETIC)
    with Ros1Writer(path) as writer:
        connections = {}
        for topic, _, stamp, msg in _messages(typestore, True, encoding, frames):
            msgtype = "sensor_msgs/msg/Image" if topic == DEPTH else "sensor_msgs/msg/CameraInfo"
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=typestore)
            writer.write(connections[topic], stamp, typestore.serialize_ros1(msg, msgtype))


def write_ros2_bag(path, frames, encoding="16UC1", storage=StoragePlugin.SQLITE3):
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    with Ros2Writer(path, version=9, storage_plugin=storage) as writer:
        connections = {}
        for topic, msgtype, stamp, msg in _messages(typestore, False, encoding, frames):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=typestore)
            writer.write(connections[topic], stamp, typestore.serialize_cdr(msg, msgtype))


WRITERS = {
    "ros1": lambda path, frames, enc: (
        write_ros1_bag(path / "kinect.bag", frames, enc) or path / "kinect.bag"
    ),
    "ros2-sqlite3": lambda path, frames, enc: (
        write_ros2_bag(path / "bag", frames, enc) or path / "bag"
    ),
    "ros2-mcap": lambda path, frames, enc: (
        write_ros2_bag(path / "bag", frames, enc, StoragePlugin.MCAP) or path / "bag"
    ),
}


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_frames_and_intrinsics_play_back_as_recorded(tmp_path, rendered, kind, encoding):
    path = WRITERS[kind](tmp_path, rendered[:4], encoding)
    source = RosbagSource(path)
    assert (source.depth_topic, source.info_topic) == (DEPTH, INFO)
    played = list(source.frames())
    assert [stamp for stamp, _ in played] == [T0_NS + i * PERIOD_NS for i in range(4)]
    for (_, frame), depth_mm in zip(played, rendered[:4], strict=True):
        assert frame.encoding == encoding
        assert (frame.intrinsics.fx, frame.intrinsics.cx) == (K.fx, K.cx)
        if encoding == "16UC1":
            np.testing.assert_array_equal(frame.to_array(), depth_mm)
        else:  # metres, NaN for no measurement
            np.testing.assert_allclose(
                frame.depth_m(), np.where(depth_mm > 0, depth_mm / 1000.0, np.nan), rtol=1e-6
            )
    assert source.stats.invalid == 0


def test_a_bag_without_a_depth_topic_or_of_an_unknown_encoding_is_refused(tmp_path, rendered):
    path = tmp_path / "kinect.bag"
    write_ros1_bag(path, rendered[:2])
    with pytest.raises(ValueError, match="no sensor_msgs/Image topic '/nope'"):
        RosbagSource(path, depth_topic="/nope")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        RosbagSource(tmp_path / "missing.bag")
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    rgb = tmp_path / "rgb"
    with Ros2Writer(rgb, version=9) as writer:
        conn = writer.add_connection(DEPTH, "sensor_msgs/msg/Image", typestore=typestore)
        t = typestore.types
        msg = t["sensor_msgs/msg/Image"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="x"
            ),
            height=2, width=2, encoding="rgb8", is_bigendian=0, step=6,
            data=np.zeros(12, dtype=np.uint8),
        )  # fmt: skip
        writer.write(conn, 1, typestore.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    source = RosbagSource(rgb)
    assert list(source.frames()) == [] and source.stats.invalid == 1


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ros1", "ros2-mcap"])
def test_the_head_tracker_tracks_frames_played_from_a_bag_as_the_simulators(
    tmp_path, rendered, kind
):
    """The same rendered frames, straight from the renderer and played from a bag: the tracker
    reaches TRACKING and gives the same poses (16UC1 is lossless), near the truth."""
    path = WRITERS[kind](tmp_path, rendered, "16UC1")
    direct, from_bag = HeadTracker(K), HeadTracker(K)
    poses_direct, poses_bag = [], []
    for i, ((stamp, frame), depth_mm) in enumerate(
        zip(RosbagSource(path).frames(), rendered, strict=True)
    ):
        a = direct.update(depth_mm, T0_NS + i * PERIOD_NS)
        b = from_bag.update(frame.to_array(), stamp)
        assert a.state == b.state
        if a.state == "TRACKING":
            poses_direct.append(a.T_cam_head)
            poses_bag.append(b.T_cam_head)
    assert len(poses_bag) >= len(rendered) - 10  # tracking through the moving frames
    np.testing.assert_allclose(np.array(poses_bag), np.array(poses_direct), atol=1e-9)
    # The moving head: its rotation since the first tracked frame (independent of where the
    # tracker puts its head frame) is the truth's, within the nominal target of 0.15 deg.
    from scipy.spatial.transform import Rotation

    n0 = len(rendered) - len(poses_bag)
    T_true = [turning_head_pose(max(0.0, (i - 7) / 30.0)) for i in range(len(rendered))]

    def turned_deg(T_a, T_b):
        return np.degrees(Rotation.from_matrix(T_a[:3, :3] @ T_b[:3, :3].T).magnitude())

    truth_deg = turned_deg(T_true[n0], T_true[-1])
    assert truth_deg > 3.0
    assert abs(turned_deg(poses_bag[0], poses_bag[-1]) - truth_deg) < 0.15


def test_source_runs_at_the_recorded_pace_restamped(tmp_path, rendered):
    path = WRITERS["ros2-sqlite3"](tmp_path, rendered[:6], "16UC1")
    source = RosbagSource(path, rate=10.0)
    emitted = []
    asyncio.run(source.run(lambda frame, stamp, src: emitted.append((frame.header.seq, stamp))))
    assert [seq for seq, _ in emitted] == list(range(6))
    gaps = np.diff([stamp for _, stamp in emitted])
    np.testing.assert_allclose(gaps, PERIOD_NS / 10.0, rtol=1e-6)  # the schedule, not jitter
    assert source.detail()["rosbag_frames"] == "6"


def _recording(path, frames, intrinsics):
    """A recorder-like MCAP file: sim/depth frames and a robot_driver/coil_pose Transform."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        channels = {}
        for key, model in (("sim/depth", DepthFrame), ("robot_driver/coil_pose", Transform)):
            schema = writer.register_schema(
                name=model.schema_name, encoding="jsonschema",
                data=json.dumps(model.model_json_schema()).encode(),
            )  # fmt: skip
            channels[key] = writer.register_channel(
                topic=f"tmsbot/bench/{key}", message_encoding="json", schema_id=schema
            )
        for i, depth_mm in enumerate(frames):
            stamp = T0_NS + i * PERIOD_NS
            header = Header(stamp_ns=stamp, seq=i, frame_id="cam")
            depth = DepthFrame.from_array(header, depth_mm, intrinsics=intrinsics)
            coil = Transform(
                header=header.model_copy(update={"frame_id": "base"}),
                parent_frame="base",
                child_frame="coil",
                pose=Pose(position_m=(0.1 * i, 0.2, 0.3), orientation_xyzw=(0.0, 0.0, 0.0, 1.0)),
            )
            writer.add_message(channels["sim/depth"], stamp, depth.to_json(), stamp)
            writer.add_message(channels["robot_driver/coil_pose"], stamp, coil.to_json(), stamp)
        writer.finish()


def test_export_ros2_writes_images_camera_info_and_transforms_that_play_back(tmp_path, rendered):
    from tmsbot.services.recorder.export_ros2 import export_ros2

    intrinsics = CameraIntrinsics(
        width=K.width, height=K.height, fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy, camera_id="k"
    )
    _recording(tmp_path / "run.mcap", rendered[:3], intrinsics)
    counts = export_ros2(tmp_path / "run.mcap", tmp_path / "ros2.mcap")
    assert counts == {
        "/tmsbot/sim/depth/camera_info": 3,
        "/tmsbot/sim/depth": 3,
        "/tmsbot/robot_driver/coil_pose": 3,
    }
    assert ros_topics(tmp_path / "ros2.mcap") == {
        "/tmsbot/sim/depth": "sensor_msgs/msg/Image",
        "/tmsbot/sim/depth/camera_info": "sensor_msgs/msg/CameraInfo",
        "/tmsbot/robot_driver/coil_pose": "geometry_msgs/msg/TransformStamped",
    }
    tfs = [m for t, _, _, m in read_ros_messages(tmp_path / "ros2.mcap") if "coil" in t]
    assert [tf.transform.translation.x for tf in tfs] == pytest.approx([0.0, 0.1, 0.2])
    assert (tfs[0].header.frame_id, tfs[0].child_frame_id) == ("base", "coil")
    assert tfs[1].header.stamp.nanosec == (T0_NS + PERIOD_NS) % 1_000_000_000
    # ...and the exported file plays through the camera's rosbag source, pixel for pixel.
    played = list(RosbagSource(tmp_path / "ros2.mcap").frames())
    assert len(played) == 3
    for (_, frame), depth_mm in zip(played, rendered[:3], strict=True):
        np.testing.assert_array_equal(frame.to_array(), depth_mm)
        assert frame.intrinsics.fx == K.fx
