"""Separate the rigid head from the body and the chair: which reference pixels are skull and face.

A seated patient shows the camera a neck, shoulders, a chest and a headrest next to the head.
They do not move with the head; a reference that holds them is pulled towards the still body
whenever the head turns (a head turning 10 deg about the neck with still shoulders in view was
tracked 3.2 mm / 7.1 deg RMS, the rotation all but lost: tests/bench/seated_head.py --legacy).
Two stages keep the reference to the rigid head:

- At initialisation (:func:`initial_head_mask`, on the averaged reference grid): the pixels
  connected to the cranium (seed pixels above the H_track origin, near its vertical axis) by
  steps smaller than ``max_step_m`` between neighbouring pixels, and islands wholly near the
  origin and not behind it, none farther below the origin than ``jaw_below_m`` (the neck under
  the jaw). A headrest behind the skull, the shoulders and
  the wall meet the head's silhouette across a depth step, so they are other components.
- While tracking (:class:`MotionSegmenter`): each model pixel weighs two explanations of the
  live depth, "moves with the head" (the model point carried by the tracked pose, compared with
  the live depth where it lands) and "stays still in the camera" (the live depth at its own
  pixel), as a running log-likelihood ratio with Gaussian noise. A pixel whose ratio passes
  ``drop_llr`` is dropped from the model for good: a neck or a shoulder that stayed while the
  head moved. Where the head does not move, both explanations agree and nothing is learnt.

Live points are filtered the same way (:func:`static_background`): a live pixel within
``background_tol_m`` of the still background known at that pixel (the reference frames'
non-head pixels and every dropped pixel) is not head, and neither is a live point farther
below the predicted origin than ``jaw_below_m`` or deeper than it by ``behind_origin_m``.

Pure numpy (scipy.ndimage for the connected components); grids are the reference's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SegmentSettings:
    """Head/body segmentation parameters (lengths metres).

    Attributes
    ----------
    enabled : bool
        False keeps every reference pixel within the head radius and every live point in the
        crop (the tracker before segmentation).
    max_step_m : float
        Neighbouring reference pixels whose depths differ by more than this are not connected
        (a surface seen at 75 deg incidence at 1 m steps ~10 mm a pixel on a Kinect v2; the
        headrest and shoulders sit centimetres behind the head's silhouette).
    max_step_per_m : float
        ``max_step_m`` grows by this per metre of depth beyond 1 m (pixels grow with depth).
    seed_above_m : float
        Seed pixels lie at least this far above the H_track origin (the cranium, the forehead).
    seed_half_width_m : float
        ... within this of its vertical axis, laterally, and within ``seed_max_distance_m`` of
        the origin (not a wall above the head).
    seed_max_distance_m : float
        See ``seed_half_width_m``.
    island_radius_m : float
        A component not linked to the seeds is head too when every pixel of it lies within
        this of the origin and none deeper than the origin by ``behind_origin_m``: on the
        harsh profile (1.5 m, head turned 35 deg, hair holes) 57 of 1392 reference points of
        the turned cheek were cut off by steps and holes and lost.
    jaw_below_m : float
        Reference pixels and live points farther than this below the H_track origin (along the
        reference camera's down axis, a seated patient upright at reference time) are neck, not
        head. The localiser puts the origin about at the ear axis; an adult chin is 9-12 cm
        below it. 0.11 keeps the chin: at 0.085 its loss cost the empty scene's turn (average
        head, nominal) 0.05 mm / 0.07 deg RMS (tests/bench/head_tracking.py's frames); the
        neck under the chin is cut from it by a depth step anyway.
    lower_below_m, lower_front_m : float
        Between ``lower_below_m`` below the origin and the jaw line only points at least
        ``lower_front_m`` in front of the origin (towards the camera at reference time) are
        head: the chin, not the throat. The neck meets the jaw's underside in a crease, not a
        depth step, so on an exact sensor the neck down to the jaw line stayed linked to the
        head (pseudo-real row, ideal: 0.044 mm / 0.059 deg against 0.030 / 0.032 with the body
        blanked).
    behind_origin_m : float
        Live points deeper than the predicted H_track origin by more than this (camera z) are
        not head: the visible head's silhouette is about at the origin's depth, a headrest
        behind the skull 9 cm or more deeper. Points of the headrest the head hid when the
        reference was built (no background known there) lowered the fitness of a turned head
        at 1.5 m to LOST (harsh profile, tests/bench/seated_head.py).
    max_slope_px_m : float
        Model pixels whose depth changes by more than this to a neighbour pixel (steep, seen
        at grazing incidence) give no motion evidence: the carried point's depth is compared at
        the nearest live pixel, and on a steep slope that rounding alone exceeds the noise.
    noise_m : float
        Depth noise sigma of the likelihoods (a Kinect v2 at 1 m: ~1.5 mm).
    clip_m : float
        Residuals are clipped here before they enter the likelihoods (an occlusion, a hole).
    drop_llr : float
        A model pixel whose log-likelihood ratio (still over head) exceeds this is dropped.
    llr_halflife_frames : float
        Half-life of the ratio's memory (frames of evidence): noise alone (either explanation
        fits as well) keeps it within a few units instead of a random walk that grows.
    background_tol_m : float
        A live pixel within this of the still background at its pixel is dropped.
    """

    enabled: bool = True
    max_step_m: float = 0.012
    max_step_per_m: float = 0.01
    seed_above_m: float = 0.02
    seed_half_width_m: float = 0.04
    seed_max_distance_m: float = 0.12
    island_radius_m: float = 0.11
    jaw_below_m: float = 0.11
    lower_below_m: float = 0.06
    lower_front_m: float = 0.045
    behind_origin_m: float = 0.04
    max_slope_px_m: float = 0.003
    noise_m: float = 0.0015
    clip_m: float = 0.008
    drop_llr: float = 20.0
    llr_halflife_frames: float = 20.0
    background_tol_m: float = 0.006

    def __post_init__(self) -> None:
        if min(self.max_step_m, self.noise_m, self.clip_m, self.background_tol_m) <= 0:
            raise ValueError(
                "max_step_m, noise_m, clip_m and background_tol_m must be > 0, got "
                f"{self.max_step_m}, {self.noise_m}, {self.clip_m}, {self.background_tol_m}"
            )
        if self.drop_llr <= 0 or self.llr_halflife_frames <= 0:
            raise ValueError(
                f"drop_llr and llr_halflife_frames must be > 0, got {self.drop_llr}, "
                f"{self.llr_halflife_frames}"
            )


def initial_head_mask(
    grid_cam: np.ndarray, valid: np.ndarray, centre_cam: np.ndarray, settings: SegmentSettings
) -> np.ndarray:
    """(h, w) bool: the reference pixels that are head (see the module docstring).

    Neighbouring pixels (4-connected) are linked when their depths differ by less than
    ``max_step_m`` (growing with depth); the head is every component holding a seed pixel,
    plus the islands wholly near the origin and not behind it, above the jaw line.

    Parameters
    ----------
    grid_cam : (h, w, 3) float
        Reference points on the pixel grid, camera frame, metres.
    valid : (h, w) bool
        Pixels with a point.
    centre_cam : (3,) float
        H_track origin in the camera, metres.
    settings : SegmentSettings
    """
    from scipy.ndimage import maximum
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    s = settings
    h, w = valid.shape
    rel = grid_cam - np.asarray(centre_cam, float)
    ok = valid & below_jaw_ok(rel[..., 1], rel[..., 2], s)
    z = np.where(ok, grid_cam[..., 2], 0.0)
    step = s.max_step_m + s.max_step_per_m * np.clip(z - 1.0, 0.0, None)
    idx = np.arange(h * w).reshape(h, w)
    link_r = ok[:, :-1] & ok[:, 1:] & (np.abs(np.diff(z, axis=1)) < step[:, :-1])
    link_d = ok[:-1, :] & ok[1:, :] & (np.abs(np.diff(z, axis=0)) < step[:-1, :])
    rows = np.concatenate([idx[:, :-1][link_r], idx[:-1, :][link_d]])
    cols = np.concatenate([idx[:, 1:][link_r], idx[1:, :][link_d]])
    graph = coo_matrix((np.ones(rows.size, bool), (rows, cols)), shape=(h * w, h * w))
    n, labels = connected_components(graph, directed=False)
    labels = labels.reshape(h, w)
    seeds = ok & (rel[..., 1] <= -s.seed_above_m) & (np.abs(rel[..., 0]) <= s.seed_half_width_m)
    seeds &= np.einsum("...i,...i->...", rel, rel) <= s.seed_max_distance_m**2
    head_ids = np.unique(labels[seeds])
    # Islands cut off by holes or steep steps (a turned cheek between hair holes) are head when
    # wholly near the origin and not behind it: a headrest lies behind, the neck below the jaw
    # line, shoulders and walls farther out.
    ids = np.arange(n)
    lab = np.where(ok, labels, -1)
    far = maximum(np.einsum("...i,...i->...", rel, rel), lab, ids)
    deep = maximum(rel[..., 2], lab, ids)
    islands = ids[(far <= s.island_radius_m**2) & (deep <= s.behind_origin_m)]
    return ok & np.isin(labels, np.concatenate([head_ids, islands]))


def below_jaw_ok(below_m: np.ndarray, forward_m: np.ndarray, settings: SegmentSettings):
    """(...) bool: head-frame points (``below_m`` under the origin along its down axis,
    ``forward_m`` deeper than it along its viewing axis, both metres) that may be head as far
    as the jaw line goes: not below ``jaw_below_m``, and past ``lower_below_m`` only in front
    of the origin by ``lower_front_m`` or more (the chin, not the throat behind it)."""
    s = settings
    return (below_m <= s.jaw_below_m) & (
        (below_m <= s.lower_below_m) | (forward_m <= -s.lower_front_m)
    )


def static_background(depth_grid_m: np.ndarray, head: np.ndarray) -> np.ndarray:
    """(h, w) float64: the still background's depth (m) on the reference grid, 0 where unknown:
    the reference's valid pixels that are not head (``depth_grid_m`` > 0 and ~``head``)."""
    return np.where((depth_grid_m > 0) & ~head, depth_grid_m, 0.0)


def on_background(
    points_cam: np.ndarray,
    background_m: np.ndarray,
    origin_px: tuple[int, int],
    intrinsics: tuple[float, float, float, float],
    tol_m: float,
) -> np.ndarray:
    """(n,) bool: which live points (n, 3, camera frame, m) lie within ``tol_m`` of the still
    background ``background_m`` (h, w; grid pixel (i, j) is image pixel (v0 + i, u0 + j), 0
    unknown) at their own pixel; points off the grid are not."""
    fx, fy, cx, cy = intrinsics
    u0, v0 = origin_px
    h, w = background_m.shape
    z = points_cam[:, 2]
    inv_z = 1.0 / np.maximum(z, 1e-3)
    iu = np.rint(fx * points_cam[:, 0] * inv_z + cx - u0).astype(np.intp)
    iv = np.rint(fy * points_cam[:, 1] * inv_z + cy - v0).astype(np.intp)
    on = (iu >= 0) & (iv >= 0) & (iu < w) & (iv < h)
    b = np.zeros(z.shape)
    b[on] = background_m[iv[on], iu[on]]
    return (b > 0) & (np.abs(z - b) < tol_m)


class MotionSegmenter:
    """Per-pixel evidence on the reference grid that a model pixel stays still while the head
    moves (see the module docstring).

    Parameters
    ----------
    origin_px : (int, int)
        ``(u0, v0)`` of the reference grid in the image.
    shape : (int, int)
        ``(h, w)`` of the grid.
    intrinsics : (fx, fy, cx, cy)
        Pixels.
    settings : SegmentSettings
    """

    def __init__(self, origin_px, shape, intrinsics, settings: SegmentSettings) -> None:
        self.s = settings
        self.origin_px = (int(origin_px[0]), int(origin_px[1]))
        self.k = tuple(float(x) for x in intrinsics)
        h, w = shape
        fx, fy, cx, cy = self.k
        u0, v0 = self.origin_px
        self._rx = ((np.arange(w) + u0 - cx) / fx)[None, :].repeat(h, axis=0)
        self._ry = ((np.arange(h) + v0 - cy) / fy)[:, None].repeat(w, axis=1)
        self.llr = np.zeros((h, w))
        self.frames = 0

    def update(
        self, depth_mm: np.ndarray, model_depth_m: np.ndarray, T_cam_model: np.ndarray,
        T_model_cam0: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """Add one tracked frame's evidence; returns (h, w) bool, the pixels to drop now.

        Parameters
        ----------
        depth_mm : (H, W) uint16
            The live frame.
        model_depth_m : (h, w) float
            Model surface depth along the reference camera's rays, 0 where none.
        T_cam_model : (4, 4)
            The frame's registered pose of the model frame in the camera.
        T_model_cam0 : (4, 4)
            The reference camera in the model frame (its points ``ray * z`` map into M by it).
        """
        s = self.s
        fx, fy, cx, cy = self.k
        u0, v0 = self.origin_px
        h, w = model_depth_m.shape
        H, W = depth_mm.shape
        have = model_depth_m > 0
        # Flat enough: both central differences (a missing neighbour counts as steep).
        zp = np.pad(np.where(have, model_depth_m, 1e3), 1, constant_values=1e3)
        du = np.abs(zp[1:-1, 2:] - zp[1:-1, :-2]) * 0.5
        dv = np.abs(zp[2:, 1:-1] - zp[:-2, 1:-1]) * 0.5
        flat = have & (du <= s.max_slope_px_m) & (dv <= s.max_slope_px_m)
        ii, jj = np.nonzero(flat)
        z0 = model_depth_m[ii, jj]
        p0 = np.stack([self._rx[ii, jj] * z0, self._ry[ii, jj] * z0, z0], axis=1)
        # Still: the live depth at the pixel's own image pixel.
        vs, us = ii + v0, jj + u0
        inside = (vs >= 0) & (us >= 0) & (vs < H) & (us < W)
        d_still = np.zeros(z0.size)
        d_still[inside] = depth_mm[vs[inside], us[inside]] * 1e-3
        # With the head: the model point carried into the live camera.
        T = T_cam_model @ T_model_cam0
        p1 = p0 @ T[:3, :3].T + T[:3, 3]
        z1 = np.maximum(p1[:, 2], 1e-3)
        u1 = np.rint(fx * p1[:, 0] / z1 + cx).astype(np.intp)
        v1 = np.rint(fy * p1[:, 1] / z1 + cy).astype(np.intp)
        in1 = (v1 >= 0) & (u1 >= 0) & (v1 < H) & (u1 < W)
        d_head = np.zeros(z0.size)
        d_head[in1] = depth_mm[v1[in1], u1[in1]] * 1e-3
        ok = (d_still > 0) & (d_head > 0)
        c2 = s.clip_m * s.clip_m
        e_still = np.minimum((d_still - z0) ** 2, c2)
        e_head = np.minimum((d_head - p1[:, 2]) ** 2, c2)
        ev = np.where(ok, (e_head - e_still) / (2.0 * s.noise_m**2), 0.0)
        a = 0.5 ** (1.0 / s.llr_halflife_frames)
        self.llr *= a
        self.llr[ii, jj] += ev
        self.frames += 1
        return have & (self.llr > s.drop_llr)
