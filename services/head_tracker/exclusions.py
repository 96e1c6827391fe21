"""Known things in view that are not head (the coil's box, the arm's links as capsules), and
the depth pixels they cover blanked."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Exclusion:
    """A box of known things in view (the coil, its mount) whose points are not head.

    Attributes
    ----------
    T_cam_box : (4, 4) float64
        Pose of the box's frame in the camera (e.g. ``T_cam_coil``), metres.
    lower_m, upper_m : (3,) float64
        Box corners in that frame, metres.
    """

    T_cam_box: np.ndarray
    lower_m: np.ndarray
    upper_m: np.ndarray

    def inside(self, p_cam: np.ndarray) -> np.ndarray:
        """(...,) bool: which of the points ``p_cam`` (..., 3) lie inside the box."""
        R, t = self.T_cam_box[:3, :3], self.T_cam_box[:3, 3]
        q = (p_cam - t.astype(np.float32)) @ R.astype(np.float32)  # = R.T @ (p - t), per row
        lo, hi = self.lower_m, self.upper_m
        # Axis by axis: np.all over a last axis of 3 cost 4x the comparisons themselves.
        x, y, z = q[..., 0], q[..., 1], q[..., 2]
        return (
            (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2])
        )

    def near(self, centre_cam: np.ndarray, radius_m: float) -> bool:
        """False when no point within ``radius_m`` of ``centre_cam`` (3,) can be in the box."""
        lo, hi = np.asarray(self.lower_m, float), np.asarray(self.upper_m, float)
        c = self.T_cam_box[:3, :3] @ (0.5 * (lo + hi)) + self.T_cam_box[:3, 3]
        return bool(np.linalg.norm(c - centre_cam) <= radius_m + 0.5 * np.linalg.norm(hi - lo))

    def pixel_roi(self, fx: float, fy: float, cx: float, cy: float, height: int, width: int):
        """Half-open pixel box (u0, v0, u1, v1) holding the box's image, or None if unseen."""
        lo, hi = np.asarray(self.lower_m, float), np.asarray(self.upper_m, float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])  # fmt: skip
        c = corners @ self.T_cam_box[:3, :3].T + self.T_cam_box[:3, 3]
        if np.all(c[:, 2] <= 1e-3):
            return None
        if np.any(c[:, 2] <= 1e-3):  # straddles the camera plane: the whole image
            return 0, 0, width, height
        u, v = fx * c[:, 0] / c[:, 2] + cx, fy * c[:, 1] / c[:, 2] + cy
        u0, v0 = max(int(np.floor(u.min())), 0), max(int(np.floor(v.min())), 0)
        u1, v1 = min(int(np.ceil(u.max())) + 1, width), min(int(np.ceil(v.max())) + 1, height)
        return None if u0 >= u1 or v0 >= v1 else (u0, v0, u1, v1)


@dataclass(frozen=True)
class CapsuleExclusion:
    """A capsule of known things in view (an arm link): points within ``radius_m`` of the
    segment ``a_cam`` -> ``b_cam`` (each (3,), camera frame, metres)."""

    a_cam: np.ndarray
    b_cam: np.ndarray
    radius_m: float

    def inside(self, p_cam: np.ndarray) -> np.ndarray:
        """(...,) bool: which of the points ``p_cam`` (..., 3) lie inside the capsule."""
        a = np.asarray(self.a_cam, np.float32)
        ab = np.asarray(self.b_cam, np.float32) - a
        ap = p_cam - a
        s = np.clip((ap @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = ap - s[..., None] * ab
        return np.einsum("...i,...i->...", d, d) <= self.radius_m**2

    def near(self, centre_cam: np.ndarray, radius_m: float) -> bool:
        """False when no point within ``radius_m`` of ``centre_cam`` (3,) can be in the capsule."""
        a, b = np.asarray(self.a_cam, float), np.asarray(self.b_cam, float)
        ab, ac = b - a, np.asarray(centre_cam, float) - a
        s = np.clip(ac @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        return bool(np.linalg.norm(ac - s * ab) <= radius_m + self.radius_m)

    def pixel_roi(self, fx: float, fy: float, cx: float, cy: float, height: int, width: int):
        """Half-open pixel box holding the capsule's image (its bounding box's), or None."""
        lo = np.minimum(self.a_cam, self.b_cam) - self.radius_m
        hi = np.maximum(self.a_cam, self.b_cam) + self.radius_m
        return Exclusion(np.eye(4), lo, hi).pixel_roi(fx, fy, cx, cy, height, width)


def mask_exclusions(
    depth_mm: np.ndarray,
    k: tuple,
    exclude: tuple,
    clip: tuple[int, int, int, int] | None = None,
) -> np.ndarray:
    """``depth_mm`` (H, W) uint16 with the pixels whose points fall in any exclusion set to 0.

    ``exclude``: :class:`Exclusion` boxes and :class:`CapsuleExclusion` capsules. Only their
    projected rectangles are back-projected, cut to ``clip`` (u0, v0, u1, v1; the head's
    region) when given, so an arm link across the image costs nothing away from the head.
    Returns the input itself when nothing is masked, else a copy.
    """
    if not exclude:
        return depth_mm
    fx, fy, cx, cy = k
    height, width = depth_mm.shape
    out = depth_mm
    for box in exclude:
        roi = box.pixel_roi(fx, fy, cx, cy, height, width)
        if roi is None:
            continue
        u0, v0, u1, v1 = roi
        if clip is not None:
            u0, v0 = max(u0, clip[0]), max(v0, clip[1])
            u1, v1 = min(u1, clip[2]), min(v1, clip[3])
            if u0 >= u1 or v0 >= v1:
                continue
        z = out[v0:v1, u0:u1].astype(np.float32) * np.float32(1e-3)
        u = (np.arange(u0, u1, dtype=np.float32) - np.float32(cx)) / np.float32(fx)
        v = (np.arange(v0, v1, dtype=np.float32) - np.float32(cy)) / np.float32(fy)
        p = np.stack(np.broadcast_arrays(u[None, :] * z, v[:, None] * z, z), axis=-1)
        hit = box.inside(p) & (z > 0)
        if hit.any():
            if out is depth_mm:
                out = depth_mm.copy()
            out[v0:v1, u0:u1][hit] = 0
    return out
