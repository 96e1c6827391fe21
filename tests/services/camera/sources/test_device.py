"""Tests for services/camera/sources/device.py: the device source's failure without hardware."""

import pytest

from tmsbot.services.camera.sources.device import DeviceSource, NoDeviceError


def test_device_source_without_hardware_names_what_it_tried(intrinsics):
    source = DeviceSource("auto", 0, intrinsics)
    with pytest.raises(NoDeviceError, match="no depth camera found") as info:
        source.open()
    message = str(info.value)
    assert "open3d.t.io.RealSenseSensor" in message and "open3d.io.AzureKinectSensor" in message
    with pytest.raises(NoDeviceError, match=r"AzureKinectSensor.*no device found"):
        DeviceSource("azure_kinect", 0, intrinsics).open()
    with pytest.raises(ValueError, match="api must be"):
        DeviceSource("kinect2", 0, intrinsics)
