"""Camera intrinsics from checkerboard views (Zhang's method through cv2.calibrateCamera)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .board import Checkerboard


@dataclass(frozen=True)
class IntrinsicsResult:
    """Outcome of :func:`calibrate_intrinsics`.

    Attributes
    ----------
    K : (3, 3) camera matrix, px.
    dist : (5,) distortion (k1, k2, p1, p2, k3), OpenCV's model.
    rms_px : float
        RMS reprojection error over all corners of all views, px.
    per_view_rms_px : (v,) RMS reprojection error per view, px.
    T_cam_marker : (v, 4, 4) board pose per view, metres.
    """

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    per_view_rms_px: np.ndarray
    T_cam_marker: np.ndarray


def calibrate_intrinsics(
    views: list[np.ndarray],
    board: Checkerboard,
    image_size: tuple[int, int],
    *,
    flags: int = 0,
) -> IntrinsicsResult:
    """Intrinsics and distortion from several views of a checkerboard.

    Parameters
    ----------
    views : list of (n, 2) float
        Corners of each view in Checkerboard.object_points order (from board.find_corners), px.
    board : Checkerboard
    image_size : (width, height) px
    flags : int
        cv2.calibrateCamera flags (e.g. cv2.CALIB_FIX_K3).

    Returns
    -------
    IntrinsicsResult

    Raises
    ------
    ValueError
        Fewer than 3 views, a view of the wrong shape or with NaN, or a bad image size.
    """
    import cv2

    if len(views) < 3:
        raise ValueError(f"need at least 3 views for intrinsics, got {len(views)}")
    if len(image_size) != 2 or min(image_size) <= 0:
        raise ValueError(f"image_size must be (width, height) > 0, got {image_size}")
    obj = board.object_points().astype(np.float32)
    img_pts = []
    for k, v in enumerate(views):
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (board.n_corners, 2):
            raise ValueError(f"view {k} must be ({board.n_corners}, 2), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"view {k} has NaN or inf corners")
        img_pts.append(v.astype(np.float32).reshape(-1, 1, 2))
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        [obj] * len(views), img_pts, tuple(int(x) for x in image_size), None, None, flags=flags
    )
    per_view = []
    Ts = []
    for rv, tv, uv in zip(rvecs, tvecs, img_pts, strict=True):
        proj, _ = cv2.projectPoints(obj, rv, tv, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - uv).reshape(-1, 2) ** 2, axis=1)))))
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rv)[0]
        T[:3, 3] = np.asarray(tv).ravel()
        Ts.append(T)
    return IntrinsicsResult(
        K=np.asarray(K, dtype=np.float64),
        dist=np.asarray(dist, dtype=np.float64).ravel()[:5],
        rms_px=float(rms),
        per_view_rms_px=np.array(per_view),
        T_cam_marker=np.stack(Ts),
    )
