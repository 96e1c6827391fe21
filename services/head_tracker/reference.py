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


@dataclass(frozen=True)
class ReferenceSettings:
    """Reference building parameters.

    Attributes
    ----------
    n_frames : int
        Frames of a still head averaged into the reference.
    max_motion_mm : float
        A frame whose median per-pixel depth change from the running mean exceeds this
        restarts the accumulation (the head was not still).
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
        self, fx: float, fy: float, cx: float, cy: float, settings: ReferenceSettings | None = None
    ) -> None:
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.s = settings or ReferenceSettings()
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
            both = valid & (self._count > 0)
            if both.sum() < 0.5 * max(1, (self._count > 0).sum()):
                moved = True
            else:
                moved = np.median(np.abs(crop[both] - mean[both])) > self.s.max_motion_mm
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
        )
