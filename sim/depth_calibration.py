"""Depth calibration in the simulator: a flat board at many distances, rendered with a sensor
profile, turned into the product's :class:`depth_correction.DepthCorrection` (the fit and the
file are the calibrator's; only the rendered collection is the simulator's).

A standalone collection, not the hand-eye procedure: the board stands in front of the camera
(on a stand, not the arm, whose reach and the hand-eye scheme's 0.6-0.9 m do not span a
working range of 0.55-1.65 m), at ``n_views`` distances spread over the range (more of them
far away, in a shuffled order), each tilted up to ``max_tilt_deg`` about both board axes and
moved across the image, ``frames_per_view`` frames a view (``CAPTURE_PERIOD_S`` apart). The
scene holds the board only (no head) and its own seed (:data:`DEFAULT_SEED`), apart from the
head-tracking bench's scenes.

The board is larger than the hand-eye board on the flange (30 mm squares): its pose from
corners alone fixes depth to 5-10 mm a view at 1.6 m with 30 mm squares, to 0.2-0.7 mm RMS
a view (0.55-1.65 m, corners refined) with :data:`DEPTH_BOARD`'s 60 mm squares (an A1
print), measured in this simulator.
"""

from __future__ import annotations

import numpy as np

from tmsbot.services.calibrator import depth_correction as dc
from tmsbot.services.common.depth_correction import DepthCorrection, Outside

#: (squares across, squares down, square m, white margin m): 8 x 6 inner corners, 60 mm.
DEPTH_BOARD = (9, 7, 0.06, 0.03)
#: Seed of the calibration scene (the head-tracking bench uses 100-104 and 200-204).
DEFAULT_SEED = 9001
#: Time between captured calibration frames (s): a view is captured, the board moved and
#: held still for the next, so frames are seconds apart, not a video's 1/30 s.
CAPTURE_PERIOD_S = 0.5
#: Working range spanned by the views (m): the tracker's heads sit at 1.0 m (nominal) and
#: 1.5 m (harsh) and move by a few cm.
DEFAULT_RANGE_M = (0.55, 1.65)


def view_poses(
    n_views: int,
    z_range_m: tuple[float, float],
    rng: np.random.Generator,
    max_tilt_deg: float = 25.0,
    max_offset_frac: float = 0.12,
) -> np.ndarray:
    """(n_views, 4, 4) T_cam_board: the board's printed face toward the camera, its centre at
    depths spread over ``z_range_m`` (m) with a density growing as z^2, shuffled; tilted by
    up to ``max_tilt_deg`` about its x and y axes; moved across the image by up to
    ``max_offset_frac`` of the depth (m per m), so a view's board spans a few cm of depth and
    lies at different image positions."""
    from scipy.spatial.transform import Rotation

    lo, hi = z_range_m
    # Stratified in z^3: view density grows as z^2, where the pose's depth error (~z^2) is
    # worst and a view's board covers fewest pixels.
    q = (np.arange(n_views) + rng.uniform(0.0, 1.0, n_views)) / n_views
    z = (lo**3 + q * (hi**3 - lo**3)) ** (1.0 / 3.0)
    z = z[rng.permutation(n_views)]
    R_face = np.diag([1.0, -1.0, -1.0])  # board z toward the camera (-z of the camera)
    out = np.tile(np.eye(4), (n_views, 1, 1))
    for i in range(n_views):
        tilt = rng.uniform(-max_tilt_deg, max_tilt_deg, 2)
        out[i, :3, :3] = R_face @ Rotation.from_euler("xy", tilt, degrees=True).as_matrix()
        off = rng.uniform(-1.0, 1.0, 2) * max_offset_frac * z[i]
        out[i, :3, 3] = [off[0], 0.8 * off[1], z[i]]
    return out


def calibrate_depth_sim(
    noise="nominal",
    *,
    n_views: int = 160,
    frames_per_view: int = 4,
    z_range_m: tuple[float, float] = DEFAULT_RANGE_M,
    seed: int = DEFAULT_SEED,
    camera_id: str = "sim-kinect-v2",
    board_geometry: tuple[int, int, float, float] = DEPTH_BOARD,
    knot_spacing_m: float = 0.08,
    outside: Outside = "clamp",
    frame_period_s: float | None = CAPTURE_PERIOD_S,
) -> tuple[DepthCorrection, dict]:
    """Render the board at ``n_views`` poses with sensor profile ``noise`` and fit a correction.

    Parameters
    ----------
    noise : str or SensorProfile
        The simulator's sensor profile (``sim.kinect_noise``): the "device" calibrated.
    n_views, frames_per_view : int
    z_range_m : (lo, hi), metres
        Depths of the board's centre; the calibrated range is the 0.1-99.9 % span of the true
        depths seen (a tilted board reaches a little beyond the centres').
    seed : int
        Scene and noise seed.
    camera_id : str
    board_geometry : (cols, rows, square_m, margin_m)
        Squares, not inner corners.
    knot_spacing_m : float
    outside : "clamp", "raw" or "drop"
    frame_period_s : float or None
        Simulated time between two captured frames (s); None keeps the profile's 1/30 s.
        The profile's correlated depth field (2-5 s time constants) does not average out
        over frames 1/30 s apart: 640 such frames (21 s) left its mean over the board as a
        0.17 mm (nominal) / 0.39 mm (harsh) offset in the fitted curve.

    Returns
    -------
    (DepthCorrection, report)
        ``report``: views used and refused (with reasons), mean board-pose depth error against
        the simulator's truth (mm, at the board centre, the truth's only use), wall time.
    """
    import time

    from tmsbot.services.calibrator import board as bd
    from tmsbot.sim.kinect import DepthRenderer, Intrinsics
    from tmsbot.sim.kinect_noise import sensor_profile

    t0 = time.perf_counter()
    K = Intrinsics()
    cols, rows, square_m, margin_m = board_geometry
    profile = sensor_profile(noise) if isinstance(noise, str) else noise
    if frame_period_s is not None:
        profile = profile.with_(frame_period_s=frame_period_s)
    renderer = DepthRenderer(K, profile, seed=seed)
    renderer.add_plane_board("board", cols, rows, square_m, margin_m)
    board = bd.Checkerboard(cols - 1, rows - 1, square_m)
    rng = np.random.default_rng([seed, 0xD])
    measured, true, refused, pose_err_mm = [], [], [], []
    for i, T in enumerate(view_poses(n_views, z_range_m, rng)):
        renderer.set_pose("board", T)
        frames = [renderer.render(np.eye(4), with_truth=False) for _ in range(frames_per_view)]
        got = dc.board_depth_samples(
            np.stack([f.ir for f in frames]), np.stack([f.depth_mm for f in frames]),
            K.matrix(), board,
        )  # fmt: skip
        if isinstance(got, str):
            refused.append({"view": i, "depth_m": round(float(T[2, 3]), 3), "reason": got})
            continue
        measured.append(got.measured_m)
        true.append(got.true_m)
        c = T[:3, 3]
        n = got.T_cam_marker[:3, 2]
        pose_err_mm.append(1e3 * ((got.T_cam_marker[:3, 3] @ n) / ((c / c[2]) @ n) - c[2]))
    if not measured:
        raise ValueError(f"no usable board view: {refused[:3]}")
    name = noise if isinstance(noise, str) else getattr(noise, "name", "custom")
    corr = dc.fit_depth_correction(
        np.concatenate(measured), np.concatenate(true), camera_id,
        knot_spacing_m=knot_spacing_m, outside=outside, n_views=len(measured),
        source=f"simulator: board {cols}x{rows} squares of {square_m * 1e3:.0f} mm, "
        f"{len(measured)} views at {z_range_m[0]}-{z_range_m[1]} m, "
        f"{frames_per_view} frames each, profile {name}, seed {seed}",
    )  # fmt: skip
    e = np.asarray(pose_err_mm)
    report = {
        "views_used": len(measured),
        "views_refused": refused,
        "board_pose_depth_error_mm": {
            "mean": round(float(e.mean()), 3),
            "rms": round(float(np.sqrt(np.mean(e**2))), 3),
        },
        "wall_s": round(time.perf_counter() - t0, 2),
    }
    return corr, report
