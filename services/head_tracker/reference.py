"""Build the head's reference model from a few frames of a still head, and define H_track.

Kinect depth noise (~1-2 mm at 1 m, plus 1 mm quantisation) is the largest error source of a
frame-to-frame or frame-to-first-frame tracker. Averaging the depth of each pixel over N frames
of a still head divides that noise by ~sqrt(N) in the reference without blurring it laterally,
so every later frame is registered to a nearly noise-free surface.

The tracked head frame H_track is defined at reference time: its origin is the head centre the
localiser estimated (inside the skull, behind the visible face), its axes are the camera
axes at reference time (x right, y down, z forward as seen then). It is therefore NOT the
anatomical frame (+x nose, ...): the constant ``T_head_track_anatomical`` between the two is
whatever the head's pose was at reference time, and the motion compensator's coil target must
be expressed in H_track (e.g. by registering the coil target once at calibration time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cloud import _ray_grids, check_depth
from .localise import HeadBox
from .segment import SegmentSettings, initial_head_mask, static_background


@dataclass(frozen=True)
class ReferenceSettings:
    """Reference building parameters.

    Attributes
    ----------
    n_frames : int
        Frames of a still head averaged into the reference.
    max_motion_mm : float
        A frame whose median depth change from the running mean, smoothed over
        ``motion_window_px`` squared pixels, exceeds this restarts the accumulation (the head
        was not still). Smoothed because motion moves neighbouring pixels alike while the
        sensor's white noise does not: at 1.5 m with dark hair (the ``harsh`` Kinect v2
        profile, ~3 mm per pixel) the raw per-pixel median exceeded 2 mm on a still head and
        the reference restarted on every frame.
    motion_window_px : int
        Side of that smoothing window (1 = per pixel).
    min_valid_fraction : float
        A pixel enters the reference only if valid in at least this fraction of the frames.
    head_radius_m : float
        Points farther than this from the localised head centre are dropped (background).
    normal_radius_m : float
        Neighbourhood radius for normal estimation.
    erode_px : int
        Pixels of the head mask's border dropped: silhouette pixels are seen at grazing
        incidence (noisy) and make ICP pairs flip in and out between iterations.
    min_points : int
        Fewer reference points than this is an error (no head in the crop).
    """

    n_frames: int = 8
    max_motion_mm: float = 2.0
    motion_window_px: int = 5
    min_valid_fraction: float = 0.75
    head_radius_m: float = 0.16
    normal_radius_m: float = 0.008
    erode_px: int = 2
    min_points: int = 500


@dataclass(frozen=True)
class ReferenceModel:
    """The head surface in the tracked head frame H_track, flat and as an organised image.

    H_track's axes are the reference camera's axes, so a point's H_track coordinates are its
    reference-camera coordinates minus ``T_cam_head0[:3, 3]``.

    Attributes
    ----------
    points_head : (n, 3) float64
        Surface points, metres, in H_track.
    normals_head : (n, 3) float64
        Unit normals pointing out of the head (towards the camera at reference time).
    T_cam_head0 : (4, 4) float64
        Pose of H_track in the camera at reference time (identity rotation, origin at the
        reference centroid).
    depth_grid_m : (h, w) float64
        Averaged depth of the reference crop, metres, 0 where not head; pixel (i, j) of the grid
        is image pixel (v0 + i, u0 + j).
    normal_grid : (h, w, 3) float64
        Normals on the same grid (zeros where not head).
    origin_px : (int, int)
        ``(u0, v0)`` of the grid in the image.
    intrinsics : (float, float, float, float)
        ``(fx, fy, cx, cy)`` of the reference camera, pixels.
    n_frames : int
        Frames averaged.
    radius_m : float
        Largest distance of a reference point from the H_track origin.
    background_grid_m : (h, w) float64 or None
        Averaged depth of the crop's pixels that are not head (neck, shoulders, headrest,
        wall: segment.initial_head_mask), metres, 0 where head or unknown; None when the
        reference was not segmented.
    """

    points_head: np.ndarray
    normals_head: np.ndarray
    T_cam_head0: np.ndarray
    depth_grid_m: np.ndarray
    normal_grid: np.ndarray
    origin_px: tuple[int, int]
    intrinsics: tuple[float, float, float, float]
    n_frames: int
    radius_m: float
    background_grid_m: np.ndarray | None = None


def _estimate_normals(points: np.ndarray, radius_m: float, max_nn: int = 30) -> np.ndarray:
    """Unit normals (n, 3) of ``points`` (n, 3, metres), oriented towards the camera origin.

    Principal axes of each point's neighbourhood (its ``max_nn`` nearest within ``radius_m``,
    itself included): the normal is the least-variance axis, as open3d's hybrid search gives
    (tested against it). scipy's KD-tree instead of open3d keeps open3d, 170 MB resident,
    out of the head tracker. A point with fewer than three neighbours gets the viewing ray.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    k = min(max_nn, p.shape[0])
    dist, idx = cKDTree(p).query(p, k=k, distance_upper_bound=radius_m)
    dist, idx = dist.reshape(len(p), k), idx.reshape(len(p), k)
    found = np.isfinite(dist)  # missing neighbours have index len(p)
    q = np.take(np.vstack([p, np.zeros(3)]), idx, axis=0)  # (n, k, 3)
    w = found[..., None].astype(np.float64)
    count = np.maximum(found.sum(axis=1), 1)[:, None]
    mean = (q * w).sum(axis=1) / count
    d = (q - mean[:, None, :]) * w
    cov = np.einsum("nki,nkj->nij", d, d)
    normals = np.linalg.eigh(cov)[1][:, :, 0]  # eigenvalues ascending: least variance first
    few = found.sum(axis=1) < 3
    normals[few] = p[few] / np.maximum(np.linalg.norm(p[few], axis=1, keepdims=True), 1e-12)
    flip = np.einsum("ij,ij->i", normals, p) > 0  # towards the camera: n . (0 - p) >= 0
    normals[flip] *= -1.0
    return normals


class ReferenceBuilder:
    """Accumulates per-pixel depth over a fixed crop until ``n_frames`` still frames are in.

    Parameters
    ----------
    fx, fy, cx, cy : float
        Pinhole intrinsics, pixels.
    settings : ReferenceSettings, optional
    """

    def __init__(
        self,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        settings: ReferenceSettings | None = None,
        segment: SegmentSettings | None = None,
    ) -> None:
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.s = settings or ReferenceSettings()
        #: Head/body segmentation of the averaged crop (segment.py); None or disabled: none.
        self.segment = segment
        self.reset()

    def reset(self) -> None:
        """Forget every accumulated frame."""
        self._box: HeadBox | None = None
        self._sum: np.ndarray | None = None
        self._count: np.ndarray | None = None
        self.n = 0

    @property
    def ready(self) -> bool:
        """True once ``n_frames`` still frames are accumulated."""
        return self.n >= self.s.n_frames

    def add(self, depth_mm: np.ndarray, box: HeadBox) -> bool:
        """Add one frame with its localised head; returns True when the reference is ready.

        The crop of the first frame is kept for all; a frame that moved restarts the
        accumulation from itself.
        """
        check_depth(depth_mm)
        if self._box is None:
            self._box = box
            self._shape = depth_mm.shape
        u0, v0, u1, v1 = self._box.roi
        crop = depth_mm[v0:v1, u0:u1].astype(np.float64)
        valid = crop > 0
        if self.n > 0:
            mean = self._sum / np.maximum(self._count, 1)
            seen = self._count > 0
            if self.segment is not None and self.segment.enabled:
                # Only the head's depth range judges stillness: a wall 0.5 m behind a head at
                # 1.5 m, noisier than the head and most of the crop, restarted the reference on
                # still frames (harsh profile, tests/bench/seated_head.py). Counted against the
                # pixels seen in that range, not the whole crop: with a headrest, a chair and a
                # wall filling most of the crop (sim.clinic seen from the front at 1 m) every
                # frame counted as moved and the reference never started.
                seen &= np.abs(mean * 1e-3 - self._box.depth_m) < self.s.head_radius_m
            both = valid & seen
            if both.sum() < 0.5 * max(1, seen.sum()):
                moved = True
            else:
                moved = self._median_change_mm(crop - mean, both) > self.s.max_motion_mm
            if moved:
                self.reset()
                return self.add(depth_mm, box)
        if self._sum is None:
            self._sum = np.zeros_like(crop)
            self._count = np.zeros(crop.shape, dtype=np.int32)
        self._sum[valid] += crop[valid]
        self._count[valid] += 1
        self.n += 1
        return self.ready

    def _median_change_mm(self, diff_mm: np.ndarray, both: np.ndarray) -> float:
        """Median |depth change| (mm) over pixels valid in both, each averaged over its
        ``motion_window_px`` window of such pixels (``diff_mm``, ``both``: (h, w))."""
        k = self.s.motion_window_px
        if k <= 1:
            return float(np.median(np.abs(diff_mm[both])))
        import cv2

        m = both.astype(np.float32)
        num = cv2.boxFilter(np.where(both, diff_mm, 0.0).astype(np.float32), -1, (k, k),
                            normalize=False)  # fmt: skip
        den = cv2.boxFilter(m, -1, (k, k), normalize=False)
        return float(np.median(np.abs(num[both] / den[both])))

    def build(self) -> ReferenceModel:
        """Average the accumulated depth, back-project, segment, and define H_track.

        Raises
        ------
        ValueError
            When fewer than ``n_frames`` frames are in or too few head points remain.
        """
        if not self.ready or self._box is None:
            raise ValueError(f"reference needs {self.s.n_frames} frames, got {self.n}")
        box = self._box
        u0, v0, u1, v1 = box.roi
        keep = self._count >= np.ceil(self.s.min_valid_fraction * self.n)
        z = np.where(keep, self._sum / np.maximum(self._count, 1), 0.0) * 1e-3
        rx, ry = _ray_grids(*self._shape, self.fx, self.fy, self.cx, self.cy)
        rx, ry = rx[v0:v1, u0:u1], ry[v0:v1, u0:u1]
        grid = np.stack([rx * z, ry * z, z], axis=-1)
        centre = box.centre_cam(self.fx, self.fy, self.cx, self.cy)
        background = None
        if self.segment is not None and self.segment.enabled:
            # Neck, shoulders, headrest and wall out before the radius cut, so they are known
            # as still background (segment.py) wherever the crop saw them.
            head = initial_head_mask(grid, keep, centre, self.segment)
            background = static_background(np.where(keep, z, 0.0), head)
            keep &= head
        keep &= np.linalg.norm(grid - centre, axis=-1) < self.s.head_radius_m
        if self.s.erode_px > 0:
            from scipy.ndimage import binary_erosion

            keep = binary_erosion(keep, iterations=self.s.erode_px)
        n = int(keep.sum())
        if n < self.s.min_points:
            raise ValueError(f"reference needs >= {self.s.min_points} head points, got {n}")
        pts = grid[keep]
        normals = _estimate_normals(pts, self.s.normal_radius_m)
        # The origin is the localised head centre (inside the skull, behind the face), so a head
        # model centred on it (the motion compensator's safety sphere) needs no orientation.
        T = np.eye(4)
        T[:3, 3] = centre
        normal_grid = np.zeros_like(grid)
        normal_grid[keep] = normals
        p_head = pts - centre
        return ReferenceModel(
            points_head=p_head,
            normals_head=normals,
            T_cam_head0=T,
            depth_grid_m=np.where(keep, z, 0.0),
            normal_grid=normal_grid,
            origin_px=(u0, v0),
            intrinsics=(self.fx, self.fy, self.cx, self.cy),
            n_frames=self.n,
            radius_m=float(np.linalg.norm(p_head, axis=1).max()),
            background_grid_m=background,
        )


@dataclass(frozen=True)
class FusionSettings:
    """How tracked frames are fused into the reference (see :class:`FusedReference`).

    Attributes
    ----------
    enabled : bool
        False keeps the initial reference for the whole session (the tracker before fusion).
    max_weight : float
        A pixel's accumulated weight (in frames) is capped here: past it the pixel is an
        exponentially forgetting mean, so a slow change of the face is followed.
    new_pixel_weight : float
        A pixel outside the initial reference becomes surface once this much weight is in.
    max_residual_m : float
        A live point farther than this from the model surface (along its normal) is not fused.
    min_cos_incidence : float
        A live point whose model normal is seen more obliquely than this (cosine of the angle
        to the live viewing ray) is not fused; Kinect noise grows fast at grazing incidence.
    residual_halflife_frames : float
        Half-life (frames) of each pixel's running mean squared residual.
    rigid_scale_m : float
        A pixel whose mean squared residual exceeds the median pixel's by ``rigid_scale_m**2
        + rigid_noise_share * median`` gets half the registration weight (a jaw or cheek that
        moves: non-rigid regions are discounted).
    rigid_noise_share : float
        How much of the median pixel's own mean squared residual (the sensor noise) enters
        that scale: 1 makes the weight the inverse of the pixel's residual variance relative
        to the median's, whatever the noise level. With only the fixed 0.8 mm scale, cheeks
        moving +-1.5 mm kept 0.4 of their weight on an exact sensor (tracked skull 0.36 mm
        RMS while talking, tests/bench/head_tracking.py, average head, ideal).
    lower_face_weight : float
        Registration weight (0..1) of the lower face (model pixels more than
        ``lower_face_below_m`` below the H_track origin along the reference camera's down
        axis: mouth, jaw, chin) while it is seen moving against the rest of the head (see
        ``talk_ratio``); 1 turns this off. Assumes the head is upright when the reference is
        built (a seated patient).
    lower_face_below_m : float
        Where that region starts, metres below the H_track origin (the localiser puts the
        origin about at the ear axis, ~3 cm above the mouth).
    talk_ratio : float
        The lower face is "moving" while the RMS over fused frames of its mean signed residual
        exceeds this many times the rest's. A region's mean over hundreds of pixels is ~0.05
        mm of noise on a Kinect v2 while speech moves the jaw's by a millimetre or more, so
        this sees talking that per-pixel residuals (noise ~1.3 mm) cannot; a rigid pose
        error moves both regions' means alike.
    region_halflife_frames : float
        Half-life (fused frames) of those RMS figures.
    fuse_every : int
        Every this many tracked frames one is fused (the model changes slowly; half the cost).
    refresh_every : int
        Fused frames between rebuilding the model's depth, normals and weights from the sums.
    anchor_every : int
        Fused frames between re-registering the initial reference to the fused model.
    """

    enabled: bool = True
    max_weight: float = 100.0
    new_pixel_weight: float = 4.0
    max_residual_m: float = 0.003
    min_cos_incidence: float = 0.4
    residual_halflife_frames: float = 15.0
    rigid_scale_m: float = 0.0002
    rigid_noise_share: float = 1.0
    lower_face_weight: float = 0.1
    lower_face_below_m: float = 0.02
    talk_ratio: float = 3.0
    region_halflife_frames: float = 8.0
    fuse_every: int = 2
    refresh_every: int = 4
    anchor_every: int = 8

    def __post_init__(self) -> None:
        if self.max_weight <= 0 or self.new_pixel_weight <= 0 or self.rigid_scale_m <= 0:
            raise ValueError("max_weight, new_pixel_weight and rigid_scale_m must be > 0")
        if not 0.0 <= self.lower_face_weight <= 1.0 or self.rigid_noise_share < 0.0:
            raise ValueError(
                f"need 0 <= lower_face_weight <= 1 and rigid_noise_share >= 0, got "
                f"{self.lower_face_weight}, {self.rigid_noise_share}"
            )
        if min(self.fuse_every, self.refresh_every, self.anchor_every) < 1:
            raise ValueError("fuse_every, refresh_every and anchor_every must be >= 1")


class FusedReference:
    """The reference surface, improved by every tracked frame, on the initial reference's grid.

    The model is a depth image seen from the reference camera in the model frame M (the frame
    the registrar tracks), as the initial reference is: pixel (i, j) holds the weighted mean of
    the depths at which fused live surfaces cross that pixel's ray. A live point (mapped into
    M by its frame's registered pose) adds to the pixel it projects into the depth at which the
    plane through it, with the model's normal there, crosses the pixel's ray, so its sub-pixel
    position adds no error on slopes (first order). The initial reference starts with the
    weight of its frames; pixels it did not have (surface turned into view since, the eroded
    rim) become surface once enough weight is in. Noise averages out (a pixel's depth error
    falls as 1 / sqrt(weight) for noise that changes between frames) and newly seen surface is
    added (Keller et al. 2013, "Real-time 3D reconstruction in dynamic scenes using point-based
    fusion", do the same with surfels; a grid is enough for one head seen from one side).

    Non-rigid regions: each pixel keeps a running mean of its squared residual after
    registration. A pixel whose residual exceeds the median pixel's (a jaw, a cheek, a
    talking mouth: they move against the skull) is discounted in registration, ``1 / (1 +
    excess / scale**2)``, with ``scale**2 = rigid_scale_m**2 + median`` (the inverse of
    its residual variance relative to the median pixel's), and fused with that weight, so
    the model keeps the skull. Per-pixel residuals see a jaw only where it moves more than
    the sensor's noise; so the lower face as a region is watched too: while the RMS of its
    mean signed residual exceeds ``talk_ratio`` times the rest's, it gets
    ``lower_face_weight`` (``talking``).

    The frame does not drift: M can creep (each fused frame carries its own pose error), so
    the tracked head frame H_track stays defined by the initial reference's points; the
    tracker re-registers them to the fused model every ``anchor_every`` frames and reports
    ``T_cam_head = T_cam_model @ T_model_head`` (see tracker.py).

    Parameters
    ----------
    reference : ReferenceModel
        The initial reference; its grid, origin and intrinsics are the model's.
    settings : FusionSettings, optional
    """

    def __init__(self, reference: ReferenceModel, settings: FusionSettings | None = None):
        self.s = settings or FusionSettings()
        self.ref = reference
        fx, fy, cx, cy = reference.intrinsics
        self._k = (fx, fy, cx, cy)
        self._c0 = reference.T_cam_head0[:3, 3].copy()
        z0 = reference.depth_grid_m
        h, w = z0.shape
        u0, v0 = reference.origin_px
        self._rx = ((np.arange(w) + u0 - cx) / fx)[None, :].repeat(h, axis=0)
        self._ry = ((np.arange(h) + v0 - cy) / fy)[:, None].repeat(w, axis=1)
        valid0 = z0 > 0
        self.weight = np.where(valid0, float(reference.n_frames), 0.0)
        self._sum = z0 * self.weight
        self.depth_grid_m = z0.copy()
        self.normal_grid = reference.normal_grid.copy()
        self.residual2_m2 = np.zeros((h, w))  # running mean squared residual
        self._seen = np.zeros((h, w), dtype=bool)  # pixels with a residual yet
        # The lower face (see FusionSettings.lower_face_weight) and its weight: 1 until it is
        # seen moving against the rest; mean squared region residuals (lower, rest).
        y_head = self._ry * z0 - self._c0[1]
        self.lower_face = valid0 & (y_head > self.s.lower_face_below_m)
        self.prior_weight = np.ones((h, w))
        self.region_ms_m2 = np.zeros(2)
        self.talking = False
        self.rigid_weight = self.prior_weight.copy()
        #: Pixels that are not head (dropped by :meth:`drop`); never surface again.
        self.banned = np.zeros((h, w), dtype=bool)
        self.frames_fused = 0
        self.version = 0

    @property
    def valid(self) -> np.ndarray:
        """(h, w) bool: pixels that are model surface."""
        return self.depth_grid_m > 0

    def drop(self, mask: np.ndarray) -> None:
        """Remove the pixels ``mask`` (h, w) bool from the model for good (not head: the
        segmentation's verdict, segment.MotionSegmenter); fusion never adds them again."""
        self.banned |= mask
        for a in (self.weight, self._sum, self.depth_grid_m, self.rigid_weight):
            a[mask] = 0.0
        self.normal_grid[mask] = 0.0
        self.version += 1

    def points_head(self) -> tuple[np.ndarray, np.ndarray]:
        """Model surface points (n, 3) and unit normals (n, 3) in M, metres."""
        keep = self.valid
        z = self.depth_grid_m[keep]
        p = np.stack([self._rx[keep] * z, self._ry[keep] * z, z], axis=1) - self._c0
        return p, self.normal_grid[keep]

    def fuse(self, points_cam: np.ndarray, T_model_cam: np.ndarray) -> int:
        """Fuse one tracked frame's head points; returns how many were fused.

        Parameters
        ----------
        points_cam : (n, 3) float
            Live head points, camera frame, metres.
        T_model_cam : (4, 4) float64
            The frame's registered pose of the camera in M (the registrar's frame).
        """
        fx, fy, cx, cy = self._k
        R, t = T_model_cam[:3, :3], T_model_cam[:3, 3]
        p = np.asarray(points_cam, dtype=np.float64)
        c = p @ R.T + (t + self._c0)  # reference-camera coordinates
        h, w = self.depth_grid_m.shape
        u0, v0 = self.ref.origin_px
        z = c[:, 2]
        ok = z > 1e-3
        inv_z = 1.0 / np.where(ok, z, 1.0)
        iu = np.rint(fx * c[:, 0] * inv_z + cx - u0).astype(np.intp)
        iv = np.rint(fy * c[:, 1] * inv_z + cy - v0).astype(np.intp)
        ok &= (iu >= 0) & (iv >= 0) & (iu < w) & (iv < h)
        sel = np.flatnonzero(ok)
        c, pix = c[sel], iv[sel] * w + iu[sel]
        zf = self.depth_grid_m.ravel()[pix]
        nf = self.normal_grid.reshape(-1, 3)[pix]
        r = np.stack([self._rx.ravel()[pix], self._ry.ravel()[pix], np.ones(pix.size)], axis=1)
        have = zf > 0
        # Residual along the model normal, and the live viewing ray's incidence on it (the
        # normal in the camera: R.T @ n; the ray: the live point's direction).
        e = np.einsum("ij,ij->i", c - zf[:, None] * r, nf)
        ray = p[sel] / np.linalg.norm(p[sel], axis=1, keepdims=True)
        cos_inc = -np.einsum("ij,ij->i", ray, nf @ R)
        nr = np.einsum("ij,ij->i", nf, r)
        good = have & (np.abs(e) < self.s.max_residual_m) & (cos_inc > self.s.min_cos_incidence)
        good &= nr < -1e-3  # the normal faces the reference camera: the ray crossing is stable
        # Depth at which the plane through the live point crosses the pixel's ray.
        z_new = np.where(good, np.einsum("ij,ij->i", c, nf) / np.where(good, nr, -1.0), 0.0)
        wgt = np.where(good, self.rigid_weight.ravel()[pix] * np.clip(cos_inc, 0.0, 1.0), 0.0)
        # Pixels that are not surface yet take the point's own depth (no normal to use there).
        banned = self.banned.ravel()[pix]
        good &= ~banned
        new = ~have & ~banned
        z_new = np.where(new, c[:, 2], z_new)
        wgt = np.where(new, 1.0, np.where(banned, 0.0, wgt))
        n_cells = h * w
        self._sum.ravel()[:] += np.bincount(pix, wgt * z_new, n_cells)
        self.weight.ravel()[:] += np.bincount(pix, wgt, n_cells)
        # Running residual per pixel (every paired point, fused or not: a jaw moving far is
        # exactly what must be seen here).
        paired = have & (np.abs(e) < 4.0 * self.s.max_residual_m)
        cnt = np.bincount(pix[paired], minlength=n_cells)
        got = cnt > 0
        mean_e2 = np.bincount(pix[paired], e[paired] ** 2, n_cells)[got] / cnt[got]
        a = 1.0 - 0.5 ** (1.0 / self.s.residual_halflife_frames)
        r2 = self.residual2_m2.ravel()
        # A pixel's first residual is taken whole; later ones blend in.
        blend = np.where(self._seen.ravel()[got], a, 1.0)
        r2[got] += blend * (mean_e2 - r2[got])
        self._seen.ravel()[got] = True
        # Mean signed residual of the lower face and of the rest (see FusionSettings.talk_ratio).
        low = self.lower_face.ravel()[pix[paired]]
        if low.any() and (~low).any():
            means = np.array([e[paired][low].mean(), e[paired][~low].mean()])
            b = 1.0 - 0.5 ** (1.0 / self.s.region_halflife_frames)
            first = self.region_ms_m2 == 0.0
            self.region_ms_m2 = np.where(
                first, means**2, self.region_ms_m2 + b * (means**2 - self.region_ms_m2)
            )
        over = self.weight > self.s.max_weight
        if over.any():
            scale = self.s.max_weight / self.weight[over]
            self.weight[over] *= scale
            self._sum[over] *= scale
        self.frames_fused += 1
        return int(np.count_nonzero(good) + np.count_nonzero(new))

    def refresh(self) -> None:
        """Rebuild depth, normals and registration weights from the sums (cheap: the grid).

        Normals come from central differences two pixels apart on the fused surface (its noise
        is averaged, so the differences are clean); a pixel without four surface neighbours
        keeps the normal it had, and a new pixel without them waits.
        """
        z = np.where(self.weight > 0, self._sum / np.maximum(self.weight, 1e-12), 0.0)
        had = self.depth_grid_m > 0
        surface = (had | (self.weight >= self.s.new_pixel_weight)) & ~self.banned
        z = np.where(surface, z, 0.0)
        P = np.stack([self._rx * z, self._ry * z, z], axis=-1)
        s = 2
        n = np.zeros_like(P)
        tu = P[s:-s, 2 * s :] - P[s:-s, : -2 * s]
        tv = P[2 * s :, s:-s] - P[: -2 * s, s:-s]
        cr = np.cross(tv, tu)
        norm = np.linalg.norm(cr, axis=-1)
        ok = (
            (z[s:-s, 2 * s :] > 0) & (z[s:-s, : -2 * s] > 0)
            & (z[2 * s :, s:-s] > 0) & (z[: -2 * s, s:-s] > 0) & (norm > 1e-12)
            & (np.abs(tu[..., 2]) < 0.02) & (np.abs(tv[..., 2]) < 0.02)
        )  # fmt: skip
        inner = np.where(ok[..., None], cr / np.maximum(norm, 1e-12)[..., None], 0.0)
        flip = np.einsum("...i,...i->...", inner, P[s:-s, s:-s]) > 0
        inner[flip] *= -1.0
        n[s:-s, s:-s] = inner
        fresh = np.zeros(z.shape, dtype=bool)
        fresh[s:-s, s:-s] = ok
        normals = np.where(fresh[..., None], n, self.normal_grid)
        has_normal = np.linalg.norm(normals, axis=-1) > 0.5
        surface &= has_normal
        self.depth_grid_m = np.where(surface, z, 0.0)
        self.normal_grid = np.where(surface[..., None], normals, 0.0)
        self.lower_face = surface & (self._ry * z - self._c0[1] > self.s.lower_face_below_m)
        lo, rest = self.region_ms_m2
        self.talking = bool(rest > 0.0 and lo > self.s.talk_ratio**2 * rest)
        self.prior_weight = np.where(self.lower_face & self.talking, self.s.lower_face_weight, 1.0)
        seen = self._seen & surface
        self.rigid_weight = self.prior_weight.copy()
        if seen.any():
            base = float(np.median(self.residual2_m2[seen]))
            excess = np.clip(self.residual2_m2 - base, 0.0, None)
            scale2 = self.s.rigid_scale_m**2 + self.s.rigid_noise_share * base
            self.rigid_weight = self.prior_weight * np.where(
                seen, 1.0 / (1.0 + excess / scale2), 1.0
            )
        self.version += 1
