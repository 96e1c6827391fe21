"""Tests for services/calibrator/intrinsics.py."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator.intrinsics import calibrate_intrinsics

BOARD = bd.Checkerboard(9, 6, 0.025)
K = np.array([[365.0, 0.0, 258.0], [0.0, 366.0, 207.0], [0.0, 0.0, 1.0]])
DIST = np.array([0.09, -0.27, 0.0, 0.0, 0.09])  # Kinect-v2-like IR distortion


def _views(n, rng, noise_px=0.1):
    obj = BOARD.object_points()
    views = []
    for _ in range(n):
        R = Rotation.from_rotvec(rng.uniform(-0.6, 0.6, 3)).as_matrix() @ np.diag([1.0, -1.0, -1.0])
        t = np.array([*rng.uniform(-0.15, 0.15, 2), rng.uniform(0.5, 0.9)]) - R @ BOARD.center()
        uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, K, DIST)
        views.append(uv.reshape(-1, 2) + rng.normal(0, noise_px, (54, 2)))
    return views


def test_recovers_intrinsics():
    res = calibrate_intrinsics(_views(15, np.random.default_rng(0)), BOARD, (512, 424))
    np.testing.assert_allclose(res.K[0, 0], K[0, 0], rtol=0.005)
    np.testing.assert_allclose(res.K[1, 1], K[1, 1], rtol=0.005)
    np.testing.assert_allclose(res.K[:2, 2], K[:2, 2], atol=2.0)
    assert res.dist.shape == (5,)
    assert 0.05 < res.rms_px < 0.2  # ~ the 0.1 px per-axis noise
    assert res.per_view_rms_px.shape == (15,) and res.T_cam_marker.shape == (15, 4, 4)


def test_rejects_bad_views():
    views = _views(3, np.random.default_rng(1))
    with pytest.raises(ValueError, match="at least 3 views"):
        calibrate_intrinsics(views[:2], BOARD, (512, 424))
    with pytest.raises(ValueError, match=r"view 1 must be \(54, 2\)"):
        calibrate_intrinsics([views[0], views[1][:10], views[2]], BOARD, (512, 424))
    views[2][4, 0] = np.nan
    with pytest.raises(ValueError, match="view 2 has NaN"):
        calibrate_intrinsics(views, BOARD, (512, 424))
