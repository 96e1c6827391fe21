"""The live points the head tracker registers: the crop around the head's predicted centre
(none inside an exclusion), without the still background or what lies below the jaw."""

from __future__ import annotations

import numpy as np

from .cloud import depth_to_points
from .segment import below_jaw_ok, on_background


class LivePoints:
    """The live points' part of :class:`~tmsbot.services.head_tracker.tracker.HeadTracker`: it
    reads the intrinsics, settings, reference, background and last pose the tracker keeps."""

    def _head_region(self) -> tuple[int, int, int, int] | None:
        """Pixel box around the last tracked head (reference radius + 5 cm), None if unknown."""
        if self.reference is None or self._last is None:
            return None
        fx, fy, cx, cy = self.k
        c = self._last[1][:3, 3]
        z = max(float(c[2]), 0.1)
        r = self.reference.radius_m + 0.05
        hu, hv = fx * r / max(z - r, 0.05), fy * r / max(z - r, 0.05)
        u, v = fx * c[0] / z + cx, fy * c[1] / z + cy
        return int(u - hu), int(v - hv), int(np.ceil(u + hu)) + 1, int(np.ceil(v + hv)) + 1

    def _cloud_near(
        self, depth_mm: np.ndarray, centre_cam: np.ndarray, radius_m: float, exclude: tuple = ()
    ):
        """Live points within ``radius_m`` of ``centre_cam``, from its projected bounding box,
        none inside an exclusion of ``exclude``."""
        fx, fy, cx, cy = self.k
        z = max(float(centre_cam[2]), 0.1)
        u = fx * centre_cam[0] / z + cx
        v = fy * centre_cam[1] / z + cy
        hu, hv = fx * radius_m / max(z - radius_m, 0.05), fy * radius_m / max(z - radius_m, 0.05)
        roi = (int(u - hu), int(v - hv), int(np.ceil(u + hu)) + 1, int(np.ceil(v + hv)) + 1)
        p = depth_to_points(depth_mm, fx, fy, cx, cy, roi=roi, stride=self.s.stride)
        d = p - centre_cam.astype(np.float32)
        keep = np.einsum("ij,ij->i", d, d) < radius_m * radius_m
        for box in exclude:
            if box.near(centre_cam, radius_m):
                keep &= ~box.inside(p)
        return np.compress(keep, p, axis=0)  # 4x faster than p[keep] on (n, 3) rows

    def _head_points(
        self, p: np.ndarray, centre_cam: np.ndarray, T_cam_head: np.ndarray | None
    ) -> np.ndarray:
        """The live points ``p`` (n, 3) that may be head (segment.py): not on the still
        background, not deeper than the head centre ``centre_cam`` (3,) by ``behind_origin_m``
        and (given the predicted ``T_cam_head``) not below the jaw."""
        if self._background is None:
            return p
        ref, s = self.reference, self.s.segment
        keep = ~on_background(p, self._background, ref.origin_px, self.k, s.background_tol_m)
        keep &= p[:, 2] <= np.float32(centre_cam[2] + s.behind_origin_m)
        if T_cam_head is not None:
            R, t = T_cam_head[:3, :3], T_cam_head[:3, 3]
            q = (p - t.astype(np.float32)) @ R[:, 1:].astype(np.float32)  # H_track's y, z
            keep &= below_jaw_ok(q[:, 0], q[:, 1], s)
        return np.compress(keep, p, axis=0)
