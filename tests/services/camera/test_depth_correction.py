"""The camera's per-device depth correction: ``correct_frame`` on real frames, the setting, and
a camera process that publishes corrected frames."""

import asyncio

import numpy as np
import pytest

from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header, Health, now_ns
from tmsbot.services.bus import Bus
from tmsbot.services.calibrator import depth_correction as dc
from tmsbot.services.camera.config import CameraSettings
from tmsbot.services.camera.node import correct_frame, load_correction
from tmsbot.services.common.depth_correction import save

from support import beat_where, endpoints, ready

INTRINSICS = CameraIntrinsics(
    width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5, camera_id="bench-cam"
)


@pytest.fixture(scope="module")
def correction():
    """A fit of 2 mm wiggling (0.47 m period) over 0.6-1.6 m for camera ``bench-cam``."""
    rng = np.random.default_rng(1)
    true = rng.uniform(0.6, 1.6, 100_000)
    measured = true + 0.002 * np.sin(2 * np.pi * true / 0.47) + 0.001 * rng.standard_normal(100_000)
    return dc.fit_depth_correction(measured, true, "bench-cam", z_range_m=(0.6, 1.6))


def image(seed=3):
    """(48, 64) uint16 mm: a patch of 700-1500 mm in a frame of no measurement, and a pixel
    beyond the calibrated range."""
    img = np.zeros((48, 64), np.uint16)
    img[10:30, 20:50] = np.random.default_rng(seed).integers(700, 1500, (20, 30))
    img[12, 22] = 2500
    return img


def test_correct_frame_corrects_the_roi_of_a_real_frame(correction):
    img = image()
    frame = DepthFrame.from_array(Header(stamp_ns=1, seq=0, frame_id="k"), img)
    assert frame.roi == (20, 10, 30, 20)  # only the measured rectangle travels
    out = correct_frame(frame, correction)
    assert out.roi == (20, 10, 30, 20)
    got = out.to_array()
    np.testing.assert_array_equal(got, correction.apply_mm(img))  # dither fixed in the image
    assert np.all(got[img == 0] == 0)
    z = img[img > 0] * 1e-3
    want = correction.correct_m(z) * 1e3
    assert np.abs(got[img > 0] - want).max() < 1.0  # within the dithered rounding
    assert np.abs(got[img > 0].astype(float) - img[img > 0]).max() > 1  # it did correct
    # Beyond the calibrated range: the default policy holds the correction at the range's end.
    assert int(got[12, 22]) - 2500 == pytest.approx(-1e3 * correction.bias_m(1.6), abs=1.0)
    # 32FC1 frames (metres) too, NaN kept.
    f32 = np.where(img > 0, img * 1e-3, np.nan).astype(np.float32)
    out = correct_frame(
        DepthFrame.from_array(Header(stamp_ns=1, seq=0, frame_id="k"), f32), correction
    )
    g = out.to_array()
    assert np.all(np.isnan(g[img == 0]))
    np.testing.assert_allclose(g[img > 0], correction.correct_m(f32[img > 0]), atol=1e-6)


def test_setting_loads_the_file_and_refuses_a_bad_one(tmp_path, correction, monkeypatch):
    assert CameraSettings().depth_correction_file is None
    assert load_correction(None) is None
    path = save(tmp_path / "depth.json", correction)
    monkeypatch.setenv("TMSBOT_CAMERA_DEPTH_CORRECTION_FILE", str(path))
    loaded = load_correction(CameraSettings().depth_correction_file)
    assert loaded.camera_id == "bench-cam" and loaded.z_max_m == 1.6
    with pytest.raises(ValueError, match="depth_correction_file"):
        load_correction(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="not a tmsbot-depth-correction"):
        load_correction(tmp_path / "bad.json")


def test_camera_process_publishes_corrected_depth(
    tmp_path, correction, listen_settings, port, processes
):
    path = save(tmp_path / "depth.json", correction)
    img = image(5)

    async def main():
        async with Bus(listen_settings, "test") as bus:
            depth_pub = bus.publisher("sim/depth")
            out = bus.subscribe("camera/depth", DepthFrame, latest=False)
            health = bus.subscribe("camera/health", Health)
            processes.tmsbot(
                "run", "camera", "--set", "source=sim", "--set", f"depth_correction_file={path}",
                *endpoints(port),
            )  # fmt: skip
            await ready(health)
            await depth_pub.wait_matched(10)
            header = Header(stamp_ns=now_ns(), seq=0, frame_id="kinect")
            depth_pub.put_raw(DepthFrame.from_array(header, img, intrinsics=INTRINSICS).to_json())
            echo = await out.get(timeout=5)
            np.testing.assert_array_equal(echo.to_array(), correction.apply_mm(img))
            beat = await beat_where(health, lambda b: b.detail.get("depth_corrected") == "1")
            assert beat.detail["depth_correction"] == "bench-cam"

    asyncio.run(main())
