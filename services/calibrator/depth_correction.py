"""Per-device depth correction of a time-of-flight camera: the fit and the board samples.

A ToF camera's depth has a systematic error that depends on distance (the "wiggling" of
continuous-wave ToF, a few mm on a Kinect v2, oscillating with distance; Lachat et al. 2015,
"First experiences with Kinect v2 sensor for close range 3D modelling", ISPRS Archives
XL-5/W4, and Sarbolandi et al. 2015, CVIU, both describe it and its removal by a per-device
depth calibration against a reference). A lab removes it as iai_kinect2's
``kinect2_calibration`` does in its depth mode (recalled, not re-read here): the camera looks
at a flat calibration board at many distances, the board's pose from its corners (the IR
image, no depth) gives the true depth of every board pixel, and the residual
``measured - true`` as a function of depth becomes a correction applied to every frame.

Here:

* :func:`board_depth_samples` turns one view of the board (IR and depth frames) into
  ``(measured, true)`` depth samples over the board's interior, the board's pose found by PnP
  on its corners only (depth is what is being calibrated, it cannot give the truth);
* :func:`fit_depth_correction` fits the bias ``b(z) = measured - true`` as a cubic B-spline of
  the *true* depth over the calibrated range (regressing on the true depth keeps the sensor's
  noise out of the regressor; the correction of a measured depth ``m`` is then the fixed point
  ``z = m - b(z)``, which converges at once since ``|b'| << 1``);
* the fit is a :class:`~tmsbot.services.common.depth_correction.DepthCorrection` (shared with
  the camera, which applies it: ``services/common/depth_correction.py``, where the file, the
  out-of-range policy and the dithered rounding are described).

All depths in metres unless a name says ``_mm``; images are (H, W).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmsbot.services.common.depth_correction import DepthCorrection, Outside

# ---------------------------------------------------------------------------------------------
# fit
# ---------------------------------------------------------------------------------------------


def _binned(z: np.ndarray, r: np.ndarray, bin_m: float, z0: float):
    """Per-bin (centre of mass in z, mean r, count) of samples in bins of ``bin_m`` from z0."""
    idx = np.floor((z - z0) / bin_m).astype(np.int64)
    n_bins = int(idx.max()) + 1
    cnt = np.bincount(idx, minlength=n_bins).astype(np.float64)
    zs = np.bincount(idx, z, minlength=n_bins)
    rs = np.bincount(idx, r, minlength=n_bins)
    keep = cnt > 0
    return zs[keep] / cnt[keep], rs[keep] / cnt[keep], cnt[keep]


def fit_depth_correction(
    measured_m: np.ndarray,
    true_m: np.ndarray,
    camera_id: str,
    *,
    knot_spacing_m: float = 0.05,
    z_range_m: tuple[float, float] | None = None,
    reject_sigma: float = 4.0,
    outside: Outside = "clamp",
    source: str = "",
    n_views: int | None = None,
) -> DepthCorrection:
    """Fit the depth bias ``measured - true`` as a smooth function of true depth.

    Least-squares cubic B-spline with interior knots every ``knot_spacing_m`` over the range,
    fitted to the means of 1 mm bins of true depth (weights: sample counts; the same fit as on
    every sample while the depth within a bin hardly varies), twice: samples further than
    ``reject_sigma`` robust sigmas from the first fit are dropped before the second.

    Parameters
    ----------
    measured_m, true_m : (n,) float
        Depth samples (m): the camera's reading and the truth (from the board's pose) of the
        same pixels. Non-finite or non-positive pairs are ignored.
    camera_id : str
        Stored with the fit.
    knot_spacing_m : float
        Knot spacing (m); 0.05 resolves a 0.47 m wiggling period with room to spare.
    z_range_m : (lo, hi) or None
        Calibrated range of true depth (m); default the 0.1 and 99.9 percentiles of
        ``true_m``. Samples outside are not used.
    reject_sigma : float
        Outlier cut (robust sigmas of the residual after the first fit).
    outside : "clamp", "raw" or "drop"
        Stored out-of-range policy (module docstring).
    source : str
        Stored description of the samples.
    n_views : int or None
        Stored count of board views (for the report).

    Returns
    -------
    DepthCorrection
        ``fit`` holds, in mm: ``rms_before_mm`` and ``rms_after_mm`` (every kept sample's
        residual, noise included), ``bias_rms_before_mm`` / ``bias_rms_after_mm`` and
        ``bias_max_after_mm`` (means of 10 mm bins of true depth: the systematic part the
        correction is for), plus the sample counts.

    Raises
    ------
    ValueError
        Too few samples, or a part of the range with no samples (a knot interval empty: the
        range is not covered; view the board there or narrow ``z_range_m``).
    """
    from scipy.interpolate import make_lsq_spline

    m = np.asarray(measured_m, dtype=np.float64).ravel()
    t = np.asarray(true_m, dtype=np.float64).ravel()
    if m.shape != t.shape:
        raise ValueError(f"measured_m and true_m must have one shape, got {m.shape}, {t.shape}")
    ok = np.isfinite(m) & np.isfinite(t) & (m > 0.0) & (t > 0.0)
    m, t = m[ok], t[ok]
    if len(t) < 100:
        raise ValueError(f"too few valid depth samples: {len(t)}")
    if z_range_m is None:
        lo, hi = (float(x) for x in np.percentile(t, [0.1, 99.9]))
    else:
        lo, hi = (float(x) for x in z_range_m)
    if not 0.0 < lo < hi:
        raise ValueError(f"bad depth range ({lo}, {hi})")
    inside = (t >= lo) & (t <= hi)
    m, t = m[inside], t[inside]
    r = m - t
    n_int = max(int(np.ceil((hi - lo) / knot_spacing_m)), 1)
    interior = np.linspace(lo, hi, n_int + 1)[1:-1]
    knots = np.concatenate([[lo] * 4, interior, [hi] * 4])
    edges = np.concatenate([[lo], interior, [hi]])
    counts = np.histogram(t, edges)[0]
    if np.any(counts == 0):
        k = int(np.argmax(counts == 0))
        raise ValueError(
            f"no samples between {edges[k]:.3f} and {edges[k + 1]:.3f} m: the range "
            f"[{lo:.3f}, {hi:.3f}] m is not covered"
        )

    keep = np.ones(len(t), dtype=bool)
    spline = None
    for _ in range(2):
        zb, rb, cb = _binned(t[keep], r[keep], 0.001, lo)
        zb[0], zb[-1] = max(zb[0], lo), min(zb[-1], hi)
        spline = make_lsq_spline(zb, rb, knots, k=3, w=np.sqrt(cb))
        e = r - spline(t)
        sigma = 1.4826 * np.median(np.abs(e[keep] - np.median(e[keep]))) + 1e-6
        new_keep = np.abs(e) <= reject_sigma * sigma
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    e = r - spline(t)

    def bias_rms(res):
        _, rb10, _ = _binned(t[keep], res[keep], 0.01, lo)
        return float(np.sqrt(np.mean(rb10**2))), float(np.max(np.abs(rb10)))

    before_rms, before_max = bias_rms(r)
    after_rms, after_max = bias_rms(e)
    fit = {
        "n_samples": int(len(t)),
        "n_kept": int(keep.sum()),
        "n_views": n_views,
        "knot_spacing_m": knot_spacing_m,
        "rms_before_mm": round(1e3 * float(np.sqrt(np.mean(r[keep] ** 2))), 4),
        "rms_after_mm": round(1e3 * float(np.sqrt(np.mean(e[keep] ** 2))), 4),
        "bias_rms_before_mm": round(1e3 * before_rms, 4),
        "bias_max_before_mm": round(1e3 * before_max, 4),
        "bias_rms_after_mm": round(1e3 * after_rms, 4),
        "bias_max_after_mm": round(1e3 * after_max, 4),
    }
    return DepthCorrection(
        camera_id=str(camera_id),
        z_min_m=lo,
        z_max_m=hi,
        knots_m=np.asarray(spline.t),
        coef_m=np.asarray(spline.c),
        outside=outside,
        fit=fit,
        source=source,
    )


# ---------------------------------------------------------------------------------------------
# samples from a board view
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoardDepthSamples:
    """Depth samples of one board view.

    Attributes
    ----------
    measured_m, true_m : (n,) float
        Every valid depth reading over the board's interior in every frame of the view (m),
        and the true depth of its pixel from the board's pose.
    T_cam_marker : (4, 4)
        The board's pose from its corners (PnP, no depth).
    reproj_rms_px : float
        Reprojection RMS of that pose.
    """

    measured_m: np.ndarray
    true_m: np.ndarray
    T_cam_marker: np.ndarray
    reproj_rms_px: float


def board_interior_mask(uv: np.ndarray, board, shape: tuple[int, int], margin_px: int = 2):
    """(H, W) bool: pixels inside the quadrilateral of the outermost inner corners, at least
    ``margin_px`` inside its border (away from the plate's edges and their flying pixels).

    Parameters
    ----------
    uv : (n, 2) px, object_points order; board : Checkerboard; shape : (H, W)
    """
    import cv2

    c, n = board.cols_inner, board.n_corners
    quad = uv[[0, c - 1, n - 1, n - c]]
    mask = np.zeros(shape, dtype=np.uint8)
    cv2.fillConvexPoly(mask, np.round(quad * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    if margin_px > 0:
        mask = cv2.erode(mask, np.ones((2 * margin_px + 1,) * 2, np.uint8))
    return mask.astype(bool)


def refine_corners(ir: np.ndarray, uv: np.ndarray, half_window_px: int = 3) -> np.ndarray:
    """(n, 2) corners ``uv`` (px) refined by ``cv2.cornerSubPix`` in a (2 h + 1)^2 window.

    The board's pose here rests on the corners alone, and the corners of
    ``board.find_corners`` (``findChessboardCornersSB``) are off by 0.15-0.45 px RMS, in
    part systematically, in the simulator's anti-aliased IR; refined they are off by
    0.11-0.14 px (measured on 12 views at 0.55-1.65 m against the projected true corners),
    and the board pose's depth error shrinks with them.
    """
    import cv2

    from tmsbot.services.calibrator.board import _to_uint8

    g = _to_uint8(np.asarray(ir))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    h = int(half_window_px)
    pts = np.asarray(uv, dtype=np.float32).reshape(-1, 1, 2).copy()
    return cv2.cornerSubPix(g, pts, (h, h), (-1, -1), crit).reshape(-1, 2).astype(np.float64)


def board_depth_samples(
    ir_frames: np.ndarray,
    depth_frames: np.ndarray,
    K: np.ndarray,
    board,
    *,
    max_reproj_px: float = 1.0,
) -> BoardDepthSamples | str:
    """``(measured, true)`` depth samples from one view of a flat checkerboard.

    The corners are found in the mean IR image (and refined, :func:`refine_corners`); the
    board's pose comes from them alone
    (``marker_pose_from_corners(method="pnp")``: the measured depth is what is calibrated);
    the true depth of a pixel (u, v) is where its ray ``K^-1 (u, v, 1)`` meets the board's
    plane. Measured depths are every non-zero reading inside :func:`board_interior_mask`.
    The pose's depth error grows with distance and shrinks with the board's size in the
    image: a 30 mm-square board gave 1-2 mm at 0.6-0.9 m and 5-10 mm at 1.6 m a view in the
    simulator, 60 mm squares 0.2-0.7 mm RMS with refined corners
    (``tmsbot.sim.depth_calibration.DEPTH_BOARD``).

    Parameters
    ----------
    ir_frames : (k, H, W) or (H, W); depth_frames : (k, H, W) or (H, W) uint16 mm
    K : (3, 3) camera matrix (undistorted images)
    board : Checkerboard
    max_reproj_px : float
        Views whose corner fit is worse are refused.

    Returns
    -------
    BoardDepthSamples, or a string starting ``not_found:`` or ``inconsistent:`` saying why not.
    """
    from tmsbot.services.calibrator import board as bd

    ir = np.asarray(ir_frames, dtype=np.float64)
    ir = ir.mean(axis=0) if ir.ndim == 3 else ir
    D = np.asarray(depth_frames)
    D = D[None] if D.ndim == 2 else D
    uv = bd.find_corners(ir, board)
    if uv is None:
        return f"not_found: no {board.cols_inner}x{board.rows_inner} corner grid in the IR image"
    uv = refine_corners(ir, uv)
    try:
        pose = bd.marker_pose_from_corners(
            uv, np.full(board.n_corners, np.nan), K, board, method="pnp",
            max_reproj_px=max_reproj_px,
        )  # fmt: skip
    except ValueError as error:
        return f"inconsistent: {error}"
    T = pose.T_cam_marker
    mask = board_interior_mask(uv, board, D.shape[1:])
    vv, uu = np.nonzero(mask)
    K = np.asarray(K, dtype=np.float64)
    rays = np.column_stack(
        [(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones(len(uu))]
    )  # (n, 3), z = 1: t along them is depth
    n = T[:3, 2]
    z_true = (T[:3, 3] @ n) / (rays @ n)
    raw = D[:, vv, uu]  # (k, n)
    valid = raw > 0
    measured = raw[valid].astype(np.float64) * 1e-3
    true = np.broadcast_to(z_true, raw.shape)[valid]
    return BoardDepthSamples(measured, np.ascontiguousarray(true), T, pose.reproj_rms_px)
