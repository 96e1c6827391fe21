"""The detect step of the hand-eye procedure: the board's corners in the mean IR image of a
pose, the depth at each corner over its frames, and the marker pose fitted to them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator.config import CalibratorSettings


@dataclass
class Seen:
    """What one pose saw: corners (n, 2) px as found, depth per corner (n,) m, the fit."""

    uv: np.ndarray
    depth_m: np.ndarray
    pose: bd.MarkerPose


def analyse_frames(
    ir_frames: np.ndarray,
    depth_frames: np.ndarray,
    K: np.ndarray,
    board: bd.Checkerboard,
    settings: CalibratorSettings,
    dist: np.ndarray | None = None,
) -> Seen | str:
    """Corners in the mean IR image, depth per corner over the frames, the marker pose.

    Parameters
    ----------
    ir_frames : (k, H, W); depth_frames : (k, H, W) uint16 mm; K : (3, 3)

    Returns
    -------
    Seen, or a string starting with "not_found:" or "inconsistent:" saying why not.
    """
    ir = np.asarray(ir_frames, dtype=np.float64)
    ir = ir.mean(axis=0) if ir.ndim == 3 else ir
    uv = bd.find_corners(ir, board)
    if uv is None:
        return f"not_found: no {board.cols_inner}x{board.rows_inner} corner grid in the IR image"
    depth_m = bd.sample_depth(depth_frames, uv)
    try:
        pose = fit_marker(uv, depth_m, K, board, settings, dist)
    except ValueError as error:
        return f"inconsistent: {error}"
    return Seen(uv, depth_m, pose)


def fit_marker(uv, depth_m, K, board, settings, dist=None) -> bd.MarkerPose:
    """The marker pose fitted to corners ``uv`` (n, 2) px with depth ``depth_m`` (n,) m, as the
    settings ask (method, noise, acceptance limits); ValueError when it is not acceptable."""
    return bd.marker_pose_from_corners(
        uv,
        depth_m,
        K,
        board,
        dist=dist,
        method=settings.marker_method,
        sigma_px=settings.sigma_px,
        sigma_depth_m=settings.sigma_depth_m,
        max_rms_m=settings.max_marker_rms_m,
        max_reproj_px=settings.max_reproj_px,
    )
