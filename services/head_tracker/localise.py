"""Find the head in a depth image with Meyer et al.'s adaptive detection filter (numpy + cv2).

Meyer, Gupta, Kim, Kautz, Niebles, "Robust model-based 3D head pose estimation", ICCV 2015,
section 3.1: mask the depth band, then score every pixel by a box filter sized to the expected
head at that pixel's depth. Box sums come from one integral image, so the whole filter is
O(pixels) whatever the box sizes. The score is the head-sized box's fill minus the fill of a
ring around its sides and top (the neck and shoulders below are not penalised), so a wall or a
torso inside the band scores low while an isolated head-sized blob scores high.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cloud import check_depth


@dataclass(frozen=True)
class LocaliseSettings:
    """Detection filter parameters; lengths in metres.

    Attributes
    ----------
    d_min_m, d_max_m : float
        Depth band in which a head may be.
    head_width_m, head_height_m : float
        Expected head extent across and along the image's vertical axis.
    ring_factor : float
        Outer box size over inner box size for the penalty ring (sides and top).
    centre_behind_surface_m : float
        Head centre lies this far behind the mean depth of the visible head surface
        (2/3 of the radius for a sphere; 0.075 m fits the simulated adult head seen
        frontally, whose nose and brows stand proud of the face).
    centre_below_m : float
        Head centre (ear axis) lies this far below the silhouette centroid, along the image's
        down axis: the skull is taller above the ears than the jaw is below them.
    crop_factor : float
        Crop box size over the expected head size.
    min_score : float
        Best score below this means "no head".
    min_pixels : int
        Fewer in-band pixels inside the head box than this means "no head".
    grid_stride : int
        Candidate centres are scored on this pixel grid (box sums stay exact).
    """

    d_min_m: float = 0.4
    d_max_m: float = 1.6
    head_width_m: float = 0.16
    head_height_m: float = 0.22
    ring_factor: float = 1.5
    centre_behind_surface_m: float = 0.075
    centre_below_m: float = 0.012
    crop_factor: float = 1.35
    min_score: float = 0.3
    min_pixels: int = 150
    grid_stride: int = 2

    def __post_init__(self) -> None:
        if not 0.0 < self.d_min_m < self.d_max_m:
            raise ValueError(f"need 0 < d_min_m < d_max_m, got {self.d_min_m}, {self.d_max_m}")
        if self.head_width_m <= 0 or self.head_height_m <= 0:
            raise ValueError("head_width_m and head_height_m must be > 0")
        if self.ring_factor <= 1.0 or self.crop_factor <= 0.0 or self.grid_stride < 1:
            raise ValueError("need ring_factor > 1, crop_factor > 0, grid_stride >= 1")


@dataclass(frozen=True)
class HeadBox:
    """A detected head.

    Attributes
    ----------
    u, v : float
        Pixel of the head centre (sub-pixel).
    depth_m : float
        Estimated depth of the head centre (behind the visible surface), metres.
    u0, v0, u1, v1 : int
        Half-open crop box, larger than the head, clipped to the image.
    score : float
        Detection score in [-1, 1]; higher is more head-like.
    surface_depth_m : float
        Mean depth of the in-band pixels inside the head box, metres.
    """

    u: float
    v: float
    depth_m: float
    u0: int
    v0: int
    u1: int
    v1: int
    score: float
    surface_depth_m: float

    @property
    def roi(self) -> tuple[int, int, int, int]:
        """The crop box as ``(u0, v0, u1, v1)``."""
        return self.u0, self.v0, self.u1, self.v1

    def centre_cam(self, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
        """Head centre in the camera frame, (3,) float64 metres."""
        z = self.depth_m
        return np.array([(self.u - cx) / fx * z, (self.v - cy) / fy * z, z])


def _box_sum(ii: np.ndarray, u0, v0, u1, v1) -> np.ndarray:
    """Sums of the mask over half-open boxes from integral image ``ii`` ((H+1, W+1))."""
    return ii[v1, u1] - ii[v0, u1] - ii[v1, u0] + ii[v0, u0]


def localise_head(
    depth_mm: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    settings: LocaliseSettings | None = None,
) -> HeadBox | None:
    """Locate the head centre and a crop box around it.

    Parameters
    ----------
    depth_mm : (H, W) uint16
        Depth image in millimetres, 0 = invalid.
    fx, fy, cx, cy : float
        Pinhole intrinsics in pixels.
    settings : LocaliseSettings, optional
        Filter parameters; defaults when None.

    Returns
    -------
    HeadBox or None
        None for an empty or all-invalid image, or when no pixel scores above
        ``settings.min_score``.

    Raises
    ------
    ValueError
        When ``depth_mm`` is not a 2-D uint16 array.
    """
    import cv2

    s = settings or LocaliseSettings()
    check_depth(depth_mm)
    height, width = depth_mm.shape
    lo, hi = int(s.d_min_m * 1000), int(s.d_max_m * 1000)
    mask = (depth_mm >= lo) & (depth_mm <= hi)
    if not mask.any():
        return None
    ii = cv2.integral(mask.view(np.uint8), sdepth=cv2.CV_32S)

    # Candidates: in-band pixels on a coarse grid; each sizes its own box from its depth.
    g = s.grid_stride
    sub = mask[::g, ::g]
    vs, us = np.nonzero(sub)
    vs = vs * g
    us = us * g
    z = depth_mm[vs, us].astype(np.float32) * 1e-3
    hw = (0.5 * s.head_width_m * fx) / z
    hh = (0.5 * s.head_height_m * fy) / z

    def clip_u(a):
        return np.clip(np.rint(a).astype(np.int32), 0, width)

    def clip_v(a):
        return np.clip(np.rint(a).astype(np.int32), 0, height)

    iu0, iu1 = clip_u(us - hw), clip_u(us + hw + 1)
    iv0, iv1 = clip_v(vs - hh), clip_v(vs + hh + 1)
    # Fill is taken over the nominal box area, so boxes cut by the image edge score lower.
    a_in = (2 * hw + 1) * (2 * hh + 1)
    s_in = _box_sum(ii, iu0, iv0, iu1, iv1).astype(np.float32)
    k = s.ring_factor
    ou0, ou1 = clip_u(us - k * hw), clip_u(us + k * hw + 1)
    ov0, ov1 = clip_v(vs - k * hh), iv1
    s_out = _box_sum(ii, ou0, ov0, ou1, ov1).astype(np.float32)
    fill_in = s_in / a_in
    # The ring's fill is taken over its in-image part only, so a wall cut by the image edge
    # is not mistaken for an isolated blob.
    a_ring = (ou1 - ou0) * (ov1 - ov0) - (iu1 - iu0) * (iv1 - iv0)
    fill_ring = np.clip(s_out - s_in, 0, None) / np.maximum(a_ring, 1).astype(np.float32)
    score = fill_in - fill_ring
    best = int(np.argmax(score))
    if score[best] < s.min_score or s_in[best] < s.min_pixels:
        return None

    # Refine: centroid (pixel and depth) of in-band pixels in the best box that lie on the
    # same surface as the best pixel (drops a background within the band).
    bu0, bu1, bv0, bv1 = iu0[best], iu1[best], iv0[best], iv1[best]
    patch = depth_mm[bv0:bv1, bu0:bu1].astype(np.float32) * 1e-3
    pm = mask[bv0:bv1, bu0:bu1]
    near = pm & (np.abs(patch - z[best]) < 0.6 * s.head_height_m)
    if near.sum() < s.min_pixels:
        return None
    pv, pu = np.nonzero(near)
    u_c = float(pu.mean() + bu0)
    surface = float(patch[near].mean())
    v_c = float(pv.mean() + bv0) + s.centre_below_m * fy / surface
    depth_c = surface + s.centre_behind_surface_m
    cw = s.crop_factor * 0.5 * s.head_width_m * fx / surface
    ch = s.crop_factor * 0.5 * s.head_height_m * fy / surface
    return HeadBox(
        u=u_c,
        v=v_c,
        depth_m=depth_c,
        u0=int(max(0, np.floor(u_c - cw))),
        v0=int(max(0, np.floor(v_c - ch))),
        u1=int(min(width, np.ceil(u_c + cw) + 1)),
        v1=int(min(height, np.ceil(v_c + ch) + 1)),
        score=float(score[best]),
        surface_depth_m=surface,
    )
