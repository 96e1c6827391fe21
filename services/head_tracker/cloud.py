"""Back-project depth images into camera-frame point clouds (numpy only, ray grids cached)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=8)
def _ray_grids(
    height: int, width: int, fx: float, fy: float, cx: float, cy: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ray slopes ``((u - cx) / fx, (v - cy) / fy)``, each (H, W) float32, read-only."""
    u = (np.arange(width, dtype=np.float64) - cx) / fx
    v = (np.arange(height, dtype=np.float64) - cy) / fy
    rx = np.broadcast_to(u[None, :], (height, width)).astype(np.float32)
    ry = np.broadcast_to(v[:, None], (height, width)).astype(np.float32)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


def check_depth(depth_mm: np.ndarray) -> np.ndarray:
    """Validate a depth image; return it unchanged.

    Raises
    ------
    ValueError
        When ``depth_mm`` is not a 2-D uint16 array.
    """
    if not isinstance(depth_mm, np.ndarray) or depth_mm.ndim != 2:
        shape = getattr(depth_mm, "shape", None)
        raise ValueError(f"depth_mm must be a 2-D (H, W) array, got shape {shape}")
    if depth_mm.dtype != np.uint16:
        raise ValueError(f"depth_mm must be uint16 millimetres, got {depth_mm.dtype}")
    return depth_mm


def check_roi(roi: tuple[int, int, int, int], height: int, width: int) -> tuple[int, int, int, int]:
    """Clip a pixel box ``(u0, v0, u1, v1)`` (half-open) to the image; raise if malformed."""
    if len(roi) != 4:
        raise ValueError(f"roi must be (u0, v0, u1, v1), got {roi!r}")
    u0, v0, u1, v1 = (int(x) for x in roi)
    u0, u1 = max(0, u0), min(width, u1)
    v0, v1 = max(0, v0), min(height, v1)
    return u0, v0, max(u0, u1), max(v0, v1)


def depth_to_points(
    depth_mm: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    roi: tuple[int, int, int, int] | None = None,
    stride: int = 1,
    min_mm: int = 1,
    max_mm: int = 65535,
) -> np.ndarray:
    """Back-project the valid pixels of a depth image into the camera frame.

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Depth along the optical axis in millimetres; 0 means invalid.
    fx, fy, cx, cy : float
        Pinhole intrinsics in pixels (OpenCV camera axes: x right, y down, z forward).
    roi : (u0, v0, u1, v1), optional
        Half-open pixel box to back-project; clipped to the image. Whole image when None.
    stride : int
        Take every ``stride``-th pixel in u and v (>= 1).
    min_mm, max_mm : int
        Keep only pixels with ``min_mm <= depth <= max_mm``.

    Returns
    -------
    (n, 3) float32
        Points in metres, camera frame, in row-major pixel order.

    Raises
    ------
    ValueError
        On a non-2-D or non-uint16 image, a bad roi or stride < 1.
    """
    check_depth(depth_mm)
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    height, width = depth_mm.shape
    rx, ry = _ray_grids(height, width, float(fx), float(fy), float(cx), float(cy))
    if roi is None:
        u0, v0, u1, v1 = 0, 0, width, height
    else:
        u0, v0, u1, v1 = check_roi(roi, height, width)
    d = depth_mm[v0:v1:stride, u0:u1:stride]
    keep = (d >= max(min_mm, 1)) & (d <= max_mm)
    z = d[keep].astype(np.float32) * np.float32(1e-3)
    out = np.empty((z.size, 3), dtype=np.float32)
    out[:, 0] = rx[v0:v1:stride, u0:u1:stride][keep] * z
    out[:, 1] = ry[v0:v1:stride, u0:u1:stride][keep] * z
    out[:, 2] = z
    return out


def pixel_to_point(u: float, v: float, depth_m: float, fx: float, fy: float, cx: float, cy: float):
    """Back-project one pixel ``(u, v)`` at ``depth_m`` metres; returns (3,) float64 metres."""
    return np.array([(u - cx) / fx * depth_m, (v - cy) / fy * depth_m, depth_m], dtype=np.float64)


def point_to_pixel(p_cam: np.ndarray, fx: float, fy: float, cx: float, cy: float):
    """Project a camera-frame point (3,) metres to ``(u, v)`` pixels (z must be > 0)."""
    x, y, z = (float(c) for c in p_cam[:3])
    return fx * x / z + cx, fy * y / z + cy
