"""Benchmark: handeye.calibrate against every OpenCV hand-eye method on several pose sets.

Geometry: robot base at the origin, camera ~1.2 m from it (0.6-0.7 m from the board) looking at
the flange start pose, a 9x6 checkerboard (25 mm) on the flange facing the camera. Every method
gets the same poses in the same directions (M = T_base_flange, N = T_cam_marker):
``calibrateRobotWorldHandEye`` SHAH and LI on the absolute poses, ``calibrateHandEye`` TSAI,
PARK, HORAUD, ANDREFF and DANIILIDIS on the relative motions (handeye.opencv_hand_eye says how).
Ours is ``handeye.calibrate`` with its defaults (every pose fitted, 5-fold held-out error).

Sets (noise on N only, camera side):

- ``seed_scheme_60``: the seed's +-10 mm / +-10 deg poses; marker noise 1 mm and 0.3 deg per
  axis, isotropic (applied in the marker frame, N @ [exp(dw), dt]).
- ``spread_100``: spread_scheme, +-45 deg and +-50 mm; same noise.
- ``anisotropic_100``: spread poses; noise as a real camera's board fit has it, in the camera
  frame: translation 0.3, 0.3, 2.0 mm (x, y across the image; z along the optical axis, from
  depth), rotation 0.4, 0.4, 0.05 deg (tilts; the in-plane turn is fixed by the corners).
- ``anisotropic_seed_60``: the same noise on the seed's scheme.
- ``outliers_60``: spread poses, isotropic noise, and 3 poses with a gross marker error
  (15 mm, 3 deg per axis: a bad depth patch or a mis-detection).
- ``few_8``, ``few_12``: 8 and 12 spread poses, isotropic noise.

Errors against truth for X (T_flange_marker) and Y (T_base_cam): translation mm, rotation deg;
mean over seeds. ``ratio_*`` is ours over the best OpenCV method for that figure (<= 1.0 is at
least as good). ``sigma_ratio`` is the RMS actual error over the RMS predicted 1-sigma norm (1.0
is honest). Seeds come in two groups: ``tuning`` (looked at while developing) and ``heldout``
(never looked at until the final run), reported separately. Prints one JSON object.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # BLAS threads only contend on 2 cores

import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from tmsbot.schemas.geometry import invert, look_at, make_transform, pose_error  # noqa: E402
from tmsbot.services.calibrator import board as bd  # noqa: E402
from tmsbot.services.calibrator import handeye as he  # noqa: E402
from tmsbot.services.calibrator import pose_schemes as ps  # noqa: E402

TUNING_SEEDS = list(range(0, 12))
HELDOUT_SEEDS = list(range(500, 512))
ISO_MM, ISO_DEG = 1.0, 0.3
ANISO_MM = (0.3, 0.3, 2.0)
ANISO_DEG = (0.4, 0.4, 0.05)
OPENCV = {
    "SHAH": lambda M, N: he.opencv_robot_world(M, N, "SHAH"),
    "LI": lambda M, N: he.opencv_robot_world(M, N, "LI"),
    **{
        m: (lambda M, N, m=m: he.opencv_hand_eye(M, N, m))
        for m in ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
    },
}


def geometry():
    board = bd.Checkerboard(9, 6, 0.025)
    T_base_cam = look_at(np.array([1.0, 0.35, 0.75]), np.array([0.45, 0.0, 0.35]))
    # flange z points at the camera, so the board (z out of its face) faces it
    T_start = look_at(np.array([0.45, 0.0, 0.35]), T_base_cam[:3, 3], up=(0.0, 0.0, -1.0))
    center_marker = np.array([4 * 0.025, -2.5 * 0.025, 0.0])
    R_fm = Rotation.from_euler("z", 20, degrees=True).as_matrix()
    T_flange_marker = make_transform(R_fm, np.array([0.0, 0.0, 0.02]) - R_fm @ center_marker)
    return board, T_base_cam, T_start, T_flange_marker


def iso_noise(N, rng, mm=ISO_MM, deg=ISO_DEG):
    """N @ [exp(dw), dt]: isotropic marker-frame noise, per axis 1-sigma mm and deg."""
    n = len(N)
    D = np.tile(np.eye(4), (n, 1, 1))
    D[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(deg), (n, 3))).as_matrix()
    D[:, :3, 3] = rng.normal(0, mm / 1000.0, (n, 3))
    return N @ D


def camera_noise(N, rng, mm=ANISO_MM, deg=ANISO_DEG):
    """t_N + dt, exp(dw) R_N with dt, dw per camera axis (z the optical axis)."""
    n = len(N)
    out = N.copy()
    out[:, :3, 3] += rng.normal(0, 1, (n, 3)) * np.asarray(mm) / 1000.0
    w = rng.normal(0, 1, (n, 3)) * np.radians(deg)
    out[:, :3, :3] = Rotation.from_rotvec(w).as_matrix() @ N[:, :3, :3]
    return out


def make_sets(Y, T_start, X):
    cf = X[:3, :3] @ np.array([4 * 0.025, -2.5 * 0.025, 0.0]) + X[:3, 3]
    nf = X[:3, 2]

    def spread(n):
        return lambda rng: ps.spread_scheme(
            T_start, Y, n, rng, board_center_flange_m=cf, board_normal_flange=nf
        )

    def seed(n):
        return lambda rng: ps.seed_scheme(T_start, n, rng)

    def outliers(N, rng):
        N = iso_noise(N, rng)
        bad = rng.choice(len(N), 3, replace=False)
        N[bad] = camera_noise(N[bad], rng, (15.0,) * 3, (3.0,) * 3)
        return N

    return {
        "seed_scheme_60": (seed(60), iso_noise),
        "spread_100": (spread(100), iso_noise),
        "anisotropic_100": (spread(100), camera_noise),
        "anisotropic_seed_60": (seed(60), camera_noise),
        "outliers_60": (spread(60), outliers),
        "few_8": (spread(8), iso_noise),
        "few_12": (spread(12), iso_noise),
    }


def errors(Xe, Ye, X, Y):
    xm, xr = pose_error(Xe, X)
    ym, yr = pose_error(Ye, Y)
    return np.array([1000 * xm, np.degrees(xr), 1000 * ym, np.degrees(yr)])


FIGS = ("X_mm", "X_deg", "Y_mm", "Y_deg")


def run_set(make_M, noise, X, Y, seeds):
    err = {m: [] for m in ["ours", *OPENCV]}
    sig, heldout, fit, outl, secs, family = [], [], [], [], [], []
    for s in seeds:
        rng = np.random.default_rng(s)
        M = make_M(rng)
        N = noise(invert(Y)[None] @ M @ X[None], rng)
        t0 = time.perf_counter()
        res = he.calibrate(M, N, rng_seed=s)
        secs.append(time.perf_counter() - t0)
        err["ours"].append(errors(res.X, res.Y, X, Y))
        sig.append(
            [
                np.linalg.norm(res.sigma_X[:3]),
                np.linalg.norm(res.sigma_X[3:]),
                np.linalg.norm(res.sigma_Y[:3]),
                np.linalg.norm(res.sigma_Y[3:]),
            ]
        )
        heldout.append([res.heldout_rms_mm, res.heldout_rms_deg])
        fit.append([res.fit_rms_mm, res.fit_rms_deg])
        outl.append(res.n_outliers)
        family.append(res.noise_family)
        for m, f in OPENCV.items():
            err[m].append(errors(*f(M, N), X, Y))
    mean = {m: np.mean(v, axis=0) for m, v in err.items()}
    best = {fig: min(OPENCV, key=lambda m, k=k: mean[m][k]) for k, fig in enumerate(FIGS)}
    ours = mean["ours"]
    a = np.sqrt(np.mean(np.square(err["ours"]), axis=0))
    p = np.sqrt(np.mean(np.square(sig), axis=0))
    return {
        "seeds": len(seeds),
        "mean_error": {
            m: {fig: round(float(v[k]), 4) for k, fig in enumerate(FIGS)} for m, v in mean.items()
        },
        "best_opencv": best,
        "ratio_ours_over_best_opencv": {
            fig: round(float(ours[k] / mean[best[fig]][k]), 3) for k, fig in enumerate(FIGS)
        },
        "sigma_ratio_actual_over_predicted": {
            fig: round(float(a[k] / p[k]), 3) for k, fig in enumerate(FIGS)
        },
        "predicted_sigma_rms": {fig: round(float(p[k]), 4) for k, fig in enumerate(FIGS)},
        "ours_fit_rms_mm_deg": np.round(np.mean(fit, axis=0), 4).tolist(),
        "ours_heldout_5fold_rms_mm_deg": np.round(np.mean(heldout, axis=0), 4).tolist(),
        "ours_outlier_poses_mean": round(float(np.mean(outl)), 2),
        "ours_noise_family": {f: family.count(f) for f in sorted(set(family))},
        "ours_seconds_mean": round(float(np.mean(secs)), 3),
    }


def verdict(sets: dict) -> dict:
    worst_ratio = max(max(r["ratio_ours_over_best_opencv"].values()) for r in sets.values())
    aniso = [
        max(r["ratio_ours_over_best_opencv"].values())
        for k, r in sets.items()
        if k.startswith("anisotropic")
    ]
    sig = [v for r in sets.values() for v in r["sigma_ratio_actual_over_predicted"].values()]
    return {
        "worst_ratio_any_set_any_figure": worst_ratio,
        "ratio_le_1_everywhere": bool(worst_ratio <= 1.0),
        "anisotropic_worst_ratio": max(aniso),
        "anisotropic_ge_20pct_better": bool(max(aniso) <= 0.8),
        "sigma_ratio_range": [min(sig), max(sig)],
        "sigma_within_1.5x": bool(min(sig) >= 1 / 1.5 and max(sig) <= 1.5),
    }


def marker_pose_bench(board, n_trials=40):
    """Marker-pose error per method on synthetic corners (0.15 px) and depth (1.5 mm per corner)."""
    K = np.array([[365.0, 0, 256.0], [0, 365.0, 212.0], [0, 0, 1]])
    rng = np.random.default_rng(7)
    methods = ["umeyama", "plane", "pnp", "fused"]
    errs = {m: [] for m in methods}
    obj = board.object_points()
    for _ in range(n_trials):
        R = Rotation.from_rotvec(rng.uniform(-0.6, 0.6, 3)).as_matrix() @ np.diag([1.0, -1.0, -1.0])
        c = obj.mean(axis=0)
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.6, 0.9)])
        T = make_transform(R, t - R @ c)
        P = obj @ T[:3, :3].T + T[:3, 3]
        uv = (P[:, :2] / P[:, 2:]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        uv_n = uv + rng.normal(0, 0.15, uv.shape)
        z = P[:, 2] + rng.normal(0, 0.0015, len(P))
        for m in methods:
            est = bd.marker_pose_from_corners(uv_n, z, K, board, method=m)
            d, a = pose_error(est.T_cam_marker, T)
            errs[m].append([1000 * d, np.degrees(a)])
    return {
        m: {
            "err_mm_mean_max": np.round([np.mean(e, 0)[0], np.max(e, 0)[0]], 2).tolist(),
            "err_deg_mean_max": np.round([np.mean(e, 0)[1], np.max(e, 0)[1]], 2).tolist(),
        }
        for m, e in errs.items()
    }


def main(groups=("tuning", "heldout")):
    board, Y, T_start, X = geometry()
    sets = make_sets(Y, T_start, X)
    out = {
        "bench": "handeye",
        "ours": "handeye.calibrate defaults (ML in the camera frame, every pose, 5-fold held out)",
        "error_is": "mean over seeds of |t_est - t_true| mm and rotation angle deg, X and Y",
        "noise": {
            "isotropic_mm_deg_per_axis": [ISO_MM, ISO_DEG],
            "anisotropic_camera_frame_mm": ANISO_MM,
            "anisotropic_camera_frame_deg": ANISO_DEG,
        },
    }
    for group, seeds in (("tuning", TUNING_SEEDS), ("heldout", HELDOUT_SEEDS)):
        if group not in groups:
            continue
        res = {name: run_set(mk, noise, X, Y, seeds) for name, (mk, noise) in sets.items()}
        out[group] = {"seeds": [seeds[0], seeds[-1]], "sets": res, "verdict": verdict(res)}
    out["marker_pose_methods_0.15px_1.5mm_depth"] = marker_pose_bench(board)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    import sys

    # `handeye.py tuning` while developing; no argument runs both groups (the reported figures)
    main(tuple(sys.argv[1:]) or ("tuning", "heldout"))
