"""A real depth camera as a camera source, read through open3d's sensor support (RealSense,
Azure Kinect)."""

from __future__ import annotations

import asyncio
import ctypes
import logging

import numpy as np

from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header, now_ns
from tmsbot.services.camera.sources.playback import Emit

log = logging.getLogger("tmsbot.camera")


class NoDeviceError(RuntimeError):
    """No depth camera could be opened; the message lists every API tried and what it said."""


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
