"""Settings of the camera service (env prefix ``TMSBOT_CAMERA_``)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class CameraSettings(BaseSettings):
    """Where frames come from and what is done to them before ``camera/depth``.

    The default intrinsics are the simulator's Kinect v2 model (``tmsbot.sim.kinect``); they are
    used only when a frame carries none of its own.
    """

    model_config = SettingsConfigDict(env_prefix="TMSBOT_CAMERA_", extra="forbid")

    source: Literal["sim", "replay", "rosbag", "device"] = "sim"
    #: ``header.frame_id`` of the published frames.
    frame_id: str = Field(default="cam", min_length=1, max_length=64)
    #: ``camera/intrinsics`` is published this often (and at once when the intrinsics change).
    intrinsics_period_s: float = Field(default=1.0, gt=0)

    # Intrinsics for frames that carry none (pixels).
    width: int = Field(default=512, gt=0, le=4096)
    height: int = Field(default=424, gt=0, le=4096)
    fx: float = Field(default=365.0, gt=0)
    fy: float = Field(default=365.0, gt=0)
    cx: float = 255.5
    cy: float = 211.5
    camera_id: str = Field(default="sim-kinect-v2", max_length=64)

    # sim
    #: Relay each simulator depth frame on the bus's receiving thread as it is admitted,
    #: without waiting for the event loop to wake (``source=sim``); False relays it from the
    #: loop, as the other streams are.
    relay_on_arrival: bool = True

    # replay
    #: MCAP file to play (``source=replay``).
    replay_file: Path | None = None
    #: Start again at the end of the file instead of stopping the service.
    replay_loop: bool = False
    #: Playback speed against the recorded timing (1 = original, 2 = twice as fast).
    replay_rate: float = Field(default=1.0, gt=0, le=100)
    #: Registry names tried in order for the depth / IR channels (topic = key expression).
    replay_depth_keys: tuple[str, ...] = ("camera/depth", "sim/depth")
    replay_ir_keys: tuple[str, ...] = ("camera/ir", "sim/ir")

    # rosbag (replay_loop and replay_rate apply too)
    #: ROS 1 ``.bag``, ROS 2 bag folder or ROS 2 ``.mcap`` to play (``source=rosbag``).
    rosbag_file: Path | None = None
    #: ``sensor_msgs/Image`` depth topic (16UC1 mm or 32FC1 m); empty: the one named depth
    #: (``/kinect2/sd/image_depth_rect`` first). Its namespace's ``camera_info`` gives K.
    rosbag_depth_topic: str = ""

    # device
    #: ``auto`` tries RealSense, then Azure Kinect.
    device_api: Literal["auto", "realsense", "azure_kinect"] = "auto"
    device_index: int = Field(default=0, ge=0)

    # optional filters (off by default: both change the data the tracker was tuned on, and the
    # temporal median delays a moving surface by about one frame)
    #: Median over this many consecutive frames (0 or 1 = off; 3 is the usual choice).
    temporal_median_frames: int = Field(default=0, ge=0, le=9)
    #: Drop pixels with a 4-neighbour more than this many mm nearer or farther (0 = off).
    edge_jump_mm: int = Field(default=0, ge=0, le=65535)

    # per-device depth correction (off by default)
    #: A ``tmsbot-depth-correction`` JSON file (``tmsbot calibrate depth-sim`` or
    #: ``services/calibrator/depth_correction.py``): every 16UC1 depth frame is corrected
    #: through its lookup table before the filters; frames are unchanged without one. Its
    #: ``camera_id`` should match the frames' (a mismatch is logged, not refused).
    depth_correction_file: Path | None = None

    @model_validator(mode="after")
    def _replay_needs_file(self):
        if self.source == "replay" and self.replay_file is None:
            raise ValueError("source=replay needs replay_file")
        if self.source == "rosbag" and self.rosbag_file is None:
            raise ValueError("source=rosbag needs rosbag_file")
        return self
