"""The camera's head cloud in the tracker's head frame H, averaged over several depth frames:
what the MRI face is registered to.

Each frame is back-projected, cropped to a ball around H's origin (the tracker puts it at the
head's centre), mapped into H by its head pose and from there into the newest frame's camera,
where the points landing on one pixel are averaged. One frame's depth noise (~1 mm on the
face) is too much to tell subjects apart or to predict a TRE from; the mean of ~10 frames is
a still camera's per-pixel mean, and a head that moved between frames is averaged in its own
frame. A 3 mm voxel grid in H instead split a pixel's samples between voxels along the ray:
on the example head either too few voxels kept (79 % of the face fitted, refused) or too
little averaged (face RMS 0.85 mm against 0.49 per pixel).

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
    newest_stamp_ns : int
        Stamp of the newest frame in it (0: not known).
    """

    points_m: np.ndarray
    viewpoint_m: np.ndarray
    frames: int
    R_head_cam: np.ndarray
    newest_stamp_ns: int = 0


def fuse_frames(
    clouds_cam_m: list[np.ndarray],
    T_cam_heads: list[np.ndarray],
    intrinsics: tuple[float, float, float, float, int, int],
    radius_m: float = 0.15,
    min_share: float = 0.8,
) -> HeadCloud:
    """Average camera-frame clouds of one head, pixel by pixel of the newest frame, in H.

    Every frame's points go into H by their own head pose and back into the newest frame's
    camera, where each lands on a pixel; a pixel's points are averaged. For a still head this
    is the per-pixel mean of the depth images; a head that moved is averaged in its own frame
    (a point lands within half a pixel of where the newest view saw it).

    Parameters
    ----------
    clouds_cam_m : list of (n_i, 3)
        Each frame's points (m), camera frame.
    T_cam_heads : list of (4, 4)
        Each frame's head pose (H in the camera, m).
    intrinsics : (fx, fy, cx, cy, width, height)
        The camera's pinhole model (px).
    radius_m : float
        Points farther than this from H's origin are not the head.
    min_share : float
        A pixel must be measured in at least this share of the frames (holes, the view's
        edges and a blink are dropped).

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
    if radius_m <= 0.0 or not 0.0 <= min_share <= 1.0:
        raise ValueError(f"need radius_m > 0, 0 <= min_share <= 1; got {radius_m}, {min_share}")
    fx, fy, cx, cy, width, height = intrinsics
    width, height = int(width), int(height)
    T_ref = check_transform(T_cam_heads[-1], "T_cam_head")
    R_ref, t_ref = T_ref[:3, :3], T_ref[:3, 3]
    sums = np.zeros((height * width, 3))
    counts = np.zeros(height * width)
    eyes = []
    for p, T_cam_head in zip(clouds_cam_m, T_cam_heads, strict=True):
        T = check_transform(T_cam_head, "T_cam_head")
        q = (np.asarray(p, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]  # camera -> H
        q = q[np.einsum("ij,ij->i", q, q) < radius_m * radius_m]
        eyes.append(-T[:3, :3].T @ T[:3, 3])
        c = q @ R_ref.T + t_ref  # H -> the newest frame's camera
        c = c[c[:, 2] > 1e-3]
        u = np.rint(fx * c[:, 0] / c[:, 2] + cx).astype(np.int64)
        v = np.rint(fy * c[:, 1] / c[:, 2] + cy).astype(np.int64)
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        idx = v[inside] * width + u[inside]
        np.add.at(sums, idx, c[inside])
        np.add.at(counts, idx, 1.0)
    keep = counts >= max(1.0, min_share * len(clouds_cam_m))
    mean_cam = sums[keep] / counts[keep, None]
    points_h = (mean_cam - t_ref) @ R_ref
    return HeadCloud(points_h, np.mean(eyes, axis=0), len(clouds_cam_m), R_ref.T)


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
