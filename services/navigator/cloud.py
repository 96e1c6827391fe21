"""The camera's head cloud in the tracker's head frame H, averaged over several depth frames:
what the MRI face is registered to.

Each frame is back-projected, cropped to a ball around H's origin (the tracker puts it at the
head's centre) and mapped into H by its head pose; the points of every frame are then averaged
on a voxel grid in H. One frame's depth noise (~1 mm on the face) is too much to tell subjects
apart or to predict a TRE from; the mean of ~10 frames in a voxel a pixel wide (~3 mm at 1 m)
averages it as a still camera's per-pixel mean would, and a head that moved between frames is
averaged in its own frame. A voxel that fewer than ``min_share`` of the frames reached is
dropped (the edges of the view, a blink).

Pure: arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.schemas.geometry import check_transform


def back_project(depth_mm: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(n, 3) camera-frame points (m) of the measured pixels of a (H, W) depth image (mm, 0 =
    none; OpenCV axes: x right, y down, z forward)."""
    d = np.asarray(depth_mm)
    if d.ndim != 2:
        raise ValueError(f"depth_mm must be (H, W), got {d.shape}")
    v, u = np.nonzero(d > 0)
    z = d[v, u].astype(np.float64) * 1e-3
    return np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=1)


@dataclass(frozen=True)
class HeadCloud:
    """A head cloud in H.

    Attributes
    ----------
    points_m : (n, 3)
        Voxel means (m), head frame H.
    viewpoint_m : (3,)
        The camera's centre in H (mean over the frames), for the registration's visibility.
    frames : int
        Frames averaged.
    R_head_cam : (3, 3)
        The camera's axes in H at the newest frame.
    """

    points_m: np.ndarray
    viewpoint_m: np.ndarray
    frames: int
    R_head_cam: np.ndarray


def fuse_frames(
    clouds_cam_m: list[np.ndarray],
    T_cam_heads: list[np.ndarray],
    radius_m: float = 0.15,
    voxel_m: float = 0.003,
    min_share: float = 0.5,
) -> HeadCloud:
    """Average camera-frame clouds of one head on a voxel grid in its frame H.

    Parameters
    ----------
    clouds_cam_m : list of (n_i, 3)
        Each frame's points (m), camera frame.
    T_cam_heads : list of (4, 4)
        Each frame's head pose (H in the camera, m).
    radius_m : float
        Points farther than this from H's origin are not the head.
    voxel_m : float
        Voxel edge (m).
    min_share : float
        A voxel's points must come from at least this share of the frames (by count).

    Raises
    ------
    ValueError
        No frame, lists of different lengths, a non-rigid pose, bad parameters.
    """
    if not clouds_cam_m or len(clouds_cam_m) != len(T_cam_heads):
        raise ValueError(
            f"need as many clouds as head poses (>= 1), got {len(clouds_cam_m)} and "
            f"{len(T_cam_heads)}"
        )
    if radius_m <= 0.0 or voxel_m <= 0.0 or not 0.0 <= min_share <= 1.0:
        raise ValueError(
            f"need radius_m > 0, voxel_m > 0, 0 <= min_share <= 1; got {radius_m}, {voxel_m}, "
            f"{min_share}"
        )
    parts, eyes = [], []
    T = None
    for p, T_cam_head in zip(clouds_cam_m, T_cam_heads, strict=True):
        T = check_transform(T_cam_head, "T_cam_head")
        R, t = T[:3, :3], T[:3, 3]
        q = (np.asarray(p, dtype=np.float64) - t) @ R  # camera -> H
        parts.append(q[np.einsum("ij,ij->i", q, q) < radius_m * radius_m])
        eyes.append(-R.T @ t)
    pts = np.concatenate(parts) if parts else np.empty((0, 3))
    if len(pts) == 0:
        return HeadCloud(np.empty((0, 3)), np.mean(eyes, axis=0), len(parts), T[:3, :3].T)
    keys = np.floor(pts / voxel_m).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, pts)
    keep = counts >= max(1.0, min_share * len(parts))
    means = sums[keep] / counts[keep, None]
    return HeadCloud(means, np.mean(eyes, axis=0), len(parts), T[:3, :3].T)


def expected_R_head_ras(
    viewpoint_m: np.ndarray, up_head: np.ndarray, centre_m: np.ndarray | None = None
) -> np.ndarray:
    """(3, 3) the MRI's RAS axes in H as a markerless set-up expects them: the patient faces
    the camera (anterior toward it) with the head up (superior along the room's up).

    ``check_registration(..., R_frame_ras_expected=...)`` refuses a fit turned or mirrored
    against these. ``up_head`` (3,) is the room's up in H (from the calibration: the robot
    base's +z).
    """
    up = np.asarray(up_head, dtype=np.float64)
    up = up / np.linalg.norm(up)
    c = np.zeros(3) if centre_m is None else np.asarray(centre_m, dtype=np.float64)
    toward = np.asarray(viewpoint_m, dtype=np.float64) - c
    anterior = toward - (toward @ up) * up
    if np.linalg.norm(anterior) < 1e-6:
        raise ValueError("the camera looks straight down: no anterior direction to expect")
    anterior /= np.linalg.norm(anterior)
    right = np.cross(anterior, up)
    return np.stack([right, anterior, up], axis=1)
