"""Tests for services/head_tracker/cloud.py."""

import numpy as np
import pytest

from tmsbot.services.head_tracker.cloud import depth_to_points, pixel_to_point, point_to_pixel

FX, FY, CX, CY = 365.0, 365.0, 255.5, 211.5


def test_plane_back_projects_to_its_depth_and_rays():
    depth = np.full((424, 512), 1000, dtype=np.uint16)
    pts = depth_to_points(depth, FX, FY, CX, CY)
    assert pts.shape == (424 * 512, 3) and pts.dtype == np.float32
    np.testing.assert_allclose(pts[:, 2], 1.0, atol=1e-6)
    # First pixel (u=0, v=0) and last (u=511, v=423), tolerance float32 rounding.
    np.testing.assert_allclose(pts[0], [(0 - CX) / FX, (0 - CY) / FY, 1.0], atol=1e-6)
    np.testing.assert_allclose(pts[-1], [(511 - CX) / FX, (423 - CY) / FY, 1.0], atol=1e-6)


def test_invalid_pixels_dropped_and_roi_stride():
    rng = np.random.default_rng(0)
    depth = rng.integers(0, 3000, size=(424, 512)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.3] = 0
    roi = (100, 50, 200, 150)
    pts = depth_to_points(depth, FX, FY, CX, CY, roi=roi, stride=2)
    sub = depth[50:150:2, 100:200:2]
    assert pts.shape[0] == np.count_nonzero(sub)
    vv, uu = np.nonzero(sub)
    z = sub[vv, uu] * 1e-3
    expect = np.stack([(uu * 2 + 100 - CX) / FX * z, (vv * 2 + 50 - CY) / FY * z, z], axis=1)
    np.testing.assert_allclose(pts, expect, atol=1e-5)


def test_roi_clipped_and_empty():
    depth = np.zeros((424, 512), dtype=np.uint16)
    assert depth_to_points(depth, FX, FY, CX, CY).shape == (0, 3)
    depth[:5, :5] = 700
    pts = depth_to_points(depth, FX, FY, CX, CY, roi=(-10, -10, 3, 2))
    assert pts.shape == (6, 3)


def test_pixel_round_trip():
    p = pixel_to_point(300.25, 100.5, 0.95, FX, FY, CX, CY)
    np.testing.assert_allclose(point_to_pixel(p, FX, FY, CX, CY), (300.25, 100.5), atol=1e-9)


def test_rejects_bad_input():
    with pytest.raises(ValueError, match="2-D"):
        depth_to_points(np.zeros((4,), np.uint16), FX, FY, CX, CY)
    with pytest.raises(ValueError, match="uint16"):
        depth_to_points(np.zeros((4, 4), np.float32), FX, FY, CX, CY)
    with pytest.raises(ValueError, match="stride"):
        depth_to_points(np.zeros((4, 4), np.uint16), FX, FY, CX, CY, stride=0)
    with pytest.raises(ValueError, match="roi"):
        depth_to_points(np.zeros((4, 4), np.uint16), FX, FY, CX, CY, roi=(0, 0, 1))
