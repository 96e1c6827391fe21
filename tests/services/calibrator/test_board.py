"""Tests for services/calibrator/board.py."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.services.calibrator import board as bd

K = np.array([[365.0, 0.0, 256.0], [0.0, 365.0, 212.0], [0.0, 0.0, 1.0]])
BOARD = bd.Checkerboard(9, 6, 0.025)


def _pose(rng, dist=0.75):
    R = Rotation.from_rotvec(rng.uniform(-0.5, 0.5, 3)).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), dist]) - R @ BOARD.center()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _project(T):
    P = BOARD.object_points() @ T[:3, :3].T + T[:3, 3]
    return P[:, :2] / P[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]], P


def test_object_points_order_and_frame():
    obj = BOARD.object_points()
    assert obj.shape == (54, 3)
    np.testing.assert_allclose(obj[0], [0, 0, 0])
    np.testing.assert_allclose(obj[1], [0.025, 0, 0])  # column index fastest
    np.testing.assert_allclose(obj[9], [0, -0.025, 0])  # next row
    np.testing.assert_allclose(obj[-1], [0.2, -0.125, 0], atol=1e-15)
    # z = x cross y points out of the printed face towards a camera seeing corner 0 top-left
    x, y = obj[1] - obj[0], obj[0] - obj[9]  # y runs against the row index
    np.testing.assert_allclose(np.cross(x, y) / 0.025**2, [0, 0, 1])


def test_checkerboard_rejects_bad_sizes():
    with pytest.raises(ValueError, match="inner corners"):
        bd.Checkerboard(1, 6, 0.02)
    with pytest.raises(ValueError, match="square_m"):
        bd.Checkerboard(9, 6, 0.0)


def test_umeyama_exact():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=1).as_matrix()
    T[:3, 3] = [0.1, -0.2, 0.7]
    dst = src @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(bd.umeyama(src, dst), T, atol=1e-12)
    # planar points (a board) work too
    np.testing.assert_allclose(
        bd.umeyama(BOARD.object_points(), BOARD.object_points() @ T[:3, :3].T + T[:3, 3]),
        T,
        atol=1e-12,
    )


def test_umeyama_rejects():
    with pytest.raises(ValueError, match="collinear"):
        bd.umeyama(np.outer(np.arange(5.0), [1, 0, 0]), np.outer(np.arange(5.0), [0, 1, 0]))
    with pytest.raises(ValueError, match=r"must both be \(n, 3\)"):
        bd.umeyama(np.zeros((5, 3)), np.zeros((4, 3)))


def test_backproject_round_trip():
    uv, P = _project(_pose(np.random.default_rng(2)))
    np.testing.assert_allclose(
        bd.backproject(uv, P[:, 2], 365.0, 365.0, 256.0, 212.0), P, atol=1e-12
    )
    with pytest.raises(ValueError, match=r"depth_m must be \(54,\)"):
        bd.backproject(uv, P[:10, 2], 365.0, 365.0, 256.0, 212.0)


def test_sample_depth_tilted_plane_with_noise_and_holes():
    rng = np.random.default_rng(3)
    H, W = 424, 512
    v, u = np.mgrid[0:H, 0:W].astype(float)
    z_mm = 800.0 + 0.9 * (u - 256) + 0.4 * (v - 212)  # steep tilt: ~1 mm per px
    frames = np.stack([z_mm + rng.normal(0, 2.0, z_mm.shape) for _ in range(6)])
    frames[rng.uniform(size=frames.shape) < 0.2] = 0  # dropouts
    frames = np.round(frames).clip(0).astype(np.uint16)
    uv = rng.uniform([20, 20], [490, 400], size=(30, 2))
    z = bd.sample_depth(frames, uv)
    truth = (800.0 + 0.9 * (uv[:, 0] - 256) + 0.4 * (uv[:, 1] - 212)) / 1000
    np.testing.assert_allclose(z, truth, atol=0.5e-3)  # 0.5 mm from 2 mm per-pixel noise
    empty = np.zeros((2, H, W), np.uint16)
    assert np.all(np.isnan(bd.sample_depth(empty, uv[:3])))
    assert np.isnan(bd.sample_depth(frames, np.array([[-50.0, -50.0]]))[0])


@pytest.mark.parametrize(
    ("method", "tol_mm", "tol_deg"),
    [("fused", 1.5, 0.6), ("pnp", 4.0, 1.5), ("plane", 2.0, 1.0), ("umeyama", 2.0, 1.0)],
)
def test_marker_pose_from_noisy_corners_and_depth(method, tol_mm, tol_deg):
    rng = np.random.default_rng(4)
    for _ in range(10):
        T = _pose(rng)
        uv, P = _project(T)
        est = bd.marker_pose_from_corners(
            uv + rng.normal(0, 0.15, uv.shape),
            P[:, 2] + rng.normal(0, 0.0015, 54),
            K,
            BOARD,
            method=method,
        )
        e_mm = 1000 * np.linalg.norm(est.T_cam_marker[:3, 3] - T[:3, 3])
        e_deg = np.degrees(
            np.linalg.norm(Rotation.from_matrix(T[:3, :3].T @ est.T_cam_marker[:3, :3]).as_rotvec())
        )
        assert e_mm < tol_mm and e_deg < tol_deg
        assert est.rms_m < 0.004 and est.reproj_rms_px < 1.0 and est.n_valid_depth == 54


def test_marker_pose_exact_without_noise():
    T = _pose(np.random.default_rng(5))
    uv, P = _project(T)
    for method in ("fused", "pnp", "plane", "umeyama"):
        est = bd.marker_pose_from_corners(uv, P[:, 2], K, BOARD, method=method)
        np.testing.assert_allclose(est.T_cam_marker, T, atol=1e-6)


def test_marker_pose_fused_ignores_a_few_bad_depths():
    rng = np.random.default_rng(6)
    T = _pose(rng)
    uv, P = _project(T)
    z = P[:, 2] + rng.normal(0, 0.0015, 54)
    z[[3, 17, 40]] = np.nan
    z[[5, 30]] += 0.03  # two flying pixels, 30 mm off
    est = bd.marker_pose_from_corners(uv, z, K, BOARD, max_rms_m=0.02)
    assert 1000 * np.linalg.norm(est.T_cam_marker[:3, 3] - T[:3, 3]) < 1.5
    assert est.n_valid_depth == 51


def test_marker_pose_rejects():
    T = _pose(np.random.default_rng(7))
    uv, P = _project(T)
    z = P[:, 2].copy()
    z[:40] = np.nan
    with pytest.raises(ValueError, match="too few valid depths at the corners: 14 of 54"):
        bd.marker_pose_from_corners(uv, z, K, BOARD)
    z = P[:, 2] + np.where(np.arange(54) % 2, 0.03, -0.03)  # depth disagrees with a rigid board
    with pytest.raises(ValueError, match="inconsistent with depth"):
        bd.marker_pose_from_corners(uv, z, K, BOARD, method="umeyama")
    uv_bad = uv.copy()
    uv_bad[::2] += 8.0  # corners no rigid board can explain
    with pytest.raises(ValueError, match="inconsistent with corners"):
        bd.marker_pose_from_corners(uv_bad, np.full(54, np.nan), K, BOARD, method="pnp")
    with pytest.raises(ValueError, match=r"uv must be \(54, 2\)"):
        bd.marker_pose_from_corners(uv[:10], P[:10, 2], K, BOARD)
    with pytest.raises(ValueError, match="method must be"):
        bd.marker_pose_from_corners(uv, P[:, 2], K, BOARD, method="icp")


def _render_board(dst_quad, size=(512, 424), px_per_sq=40, dtype=np.uint8):
    cols, rows = BOARD.cols_inner + 1, BOARD.rows_inner + 1
    margin = px_per_sq
    hb, wb = rows * px_per_sq + 2 * margin, cols * px_per_sq + 2 * margin
    img = np.full((hb, wb), 255, np.uint8)
    for i in range(rows):
        for j in range(cols):
            if (i + j) % 2 == 0:
                y0, x0 = margin + i * px_per_sq, margin + j * px_per_sq
                img[y0 : y0 + px_per_sq, x0 : x0 + px_per_sq] = 0
    src_quad = np.float32([[0, 0], [wb, 0], [wb, hb], [0, hb]])
    Hm = cv2.getPerspectiveTransform(src_quad, np.float32(dst_quad))
    out = cv2.warpPerspective(img, Hm, size, flags=cv2.INTER_AREA, borderValue=255)
    ii, jj = np.divmod(np.arange(BOARD.n_corners), BOARD.cols_inner)
    # pixel centres sit at integer coordinates, so a square edge lies at k * px_per_sq - 0.5
    inner = np.column_stack([margin + (jj + 1) * px_per_sq, margin + (ii + 1) * px_per_sq]) - 0.5
    truth = cv2.perspectiveTransform(inner.reshape(-1, 1, 2), Hm).reshape(-1, 2)
    if dtype == np.uint16:
        out = (out.astype(np.uint16) * 37 + 500).astype(np.uint16)  # IR-like 16-bit range
    return out, truth


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_find_corners_on_rendered_board(dtype):
    quad = [[110, 90], [400, 110], [390, 320], [120, 300]]
    img, truth = _render_board(quad, dtype=dtype)
    uv = bd.find_corners(img, BOARD)
    assert uv is not None and uv.shape == (54, 2)
    # OpenCV may start from the opposite corner; either order must match to sub-pixel
    err = min(np.abs(uv - truth).max(), np.abs(uv[::-1] - truth).max())
    assert err < 0.3


def test_find_corners_none_on_blank():
    assert bd.find_corners(np.full((424, 512), 128, np.uint8), BOARD) is None
    with pytest.raises(ValueError, match=r"ir_image must be \(H, W\)"):
        bd.find_corners(np.zeros((4, 4, 3), np.uint8), BOARD)
