"""A face fit's statistics: its surface RMS, the share of the face it fits and its covariance,
with the residuals' own correlation and the camera's depth errors no residual shows.

Covariance (point-to-plane Gauss-Newton): with a small rigid motion (w, t) applied in the
cloud's frame, residual i changes by ``n_i . (w x p_i + t)``, so ``J_i = [p_i x n_i, n_i]``
and ``H = sum J_i J_i^T``; white residuals of variance ``s^2`` would give ``s^2 H^-1``. The
residuals of neighbouring depth pixels are correlated (one noise field, one surface), so the
covariance is the sandwich ``H^-1 J^T Sigma J H^-1`` with ``Sigma`` from the residuals' own
correlation with distance (``correlated_covariance``). A point ``x`` then moves by
``[-[x]_x, I] (w, t)``: its covariance and RMS error (the predicted TRE) follow
(``Registration.predicted_tre_mm``). A depth offset common to the whole face (the sensor's
correlated noise, a depth correction's residual) shifts the fit along the line of sight
without any residual showing it, and a depth error smooth over the face turns it: both come
from the camera's own figures.
"""

from __future__ import annotations

import numpy as np

from tmsbot.services.navigator.refine import visible_face
from tmsbot.services.navigator.registration_types import RegistrationSettings


def fit_statistics(
    T: np.ndarray,
    face_m: np.ndarray,
    face_normals: np.ndarray,
    cloud_m: np.ndarray,
    s: RegistrationSettings,
    viewpoint_m: np.ndarray | None = None,
) -> tuple[float, float, np.ndarray]:
    """(surface RMS mm, inlier fraction, covariance (6, 6)) of a fit (module docstring).

    Over the face points facing the viewpoint: an inlier has a cloud point within twice
    ``inlier_mm`` (the cloud's pixels are ~3 mm apart at 1 m) and a point-to-plane residual
    within ``inlier_mm``.
    """
    from scipy.spatial import cKDTree

    facing = visible_face(T, face_m, face_normals, cloud_m, viewpoint_m, np.inf)
    p = face_m[facing] @ T[:3, :3].T + T[:3, 3]
    n = face_normals[facing] @ T[:3, :3].T
    if len(p) < 6:
        return np.inf, 0.0, np.full((6, 6), np.inf)
    d, j = cKDTree(cloud_m).query(p)
    r = np.einsum("ij,ij->i", p - cloud_m[j], n)
    inlier = (d < 2.0 * s.inlier_mm * 1e-3) & (np.abs(r) < s.inlier_mm * 1e-3)
    if inlier.sum() < 6:
        return np.inf, float(inlier.mean()), np.full((6, 6), np.inf)
    rms_m = float(np.sqrt(np.mean(r[inlier] ** 2)))
    cov = correlated_covariance(p[inlier], n[inlier], r[inlier], s, viewpoint_m)
    if viewpoint_m is not None and s.depth_offset_mm > 0.0:
        # A depth offset common to the whole face is a shift along the line of sight that no
        # residual shows (every point moves along its own ray).
        view = p[inlier].mean(axis=0) - np.asarray(viewpoint_m, dtype=np.float64)
        view /= np.linalg.norm(view)
        cov[3:, 3:] += (s.depth_offset_mm * 1e-3) ** 2 * np.outer(view, view)
    return rms_m * 1e3, float(inlier.mean()), cov


def residual_correlation(
    points_m: np.ndarray, residuals_m: np.ndarray, bin_mm: float, max_mm: float, rng
) -> tuple[np.ndarray, np.ndarray]:
    """Empirical correlation of the residuals with distance: (bin edges (b + 1,) mm, rho (b,)),
    rho clipped at 0, from up to 1200 of the points (every pair)."""
    from scipy.spatial.distance import pdist

    k = min(len(points_m), 1200)
    idx = rng.choice(len(points_m), k, replace=False) if k < len(points_m) else np.arange(k)
    r = residuals_m[idx] - residuals_m[idx].mean()
    var = float(np.mean(r * r))
    d_mm = 1e3 * pdist(points_m[idx])
    i, j = np.triu_indices(k, 1)
    edges = np.arange(0.0, max_mm + bin_mm, bin_mm)
    which = np.digitize(d_mm, edges) - 1
    prod = r[i] * r[j]
    rho = np.zeros(len(edges) - 1)
    for b in range(len(rho)):
        m = which == b
        if m.any() and var > 0.0:
            rho[b] = max(float(prod[m].mean()) / var, 0.0)
    return edges, rho


def correlated_covariance(
    p: np.ndarray,
    n: np.ndarray,
    r: np.ndarray,
    s: RegistrationSettings,
    viewpoint_m: np.ndarray | None = None,
) -> np.ndarray:
    """(6, 6) covariance of the point-to-plane fit when neighbouring residuals are correlated
    (the sandwich ``H^-1 J^T Sigma J H^-1``).

    The residuals split into a smooth part, correlated over ``rho(d)`` measured from the
    residuals themselves (``residual_correlation``; rho of the first bin is the smooth part's
    share), and a white part. The smooth part's term is summed over a subsample of the points
    (a field a few mm long is the same seen through fewer points), the white part's over all.
    Neither needs a tuned figure: both come from this fit's residuals.

    What the residuals cannot show is the camera's depth error that is smooth over the whole
    face: the fit absorbs it (an offset becomes a shift, a gradient a turn). With a viewpoint,
    that field is added from the camera's own figures (``field_sigma_mm``, Gaussian
    correlation over ``field_length_px`` in the image): a depth error ``e`` along the ray
    ``u_i`` moves residual i by ``e (n_i . u_i)``.
    """
    from scipy.spatial.distance import pdist, squareform

    rng = np.random.default_rng(0)
    var = float(np.mean((r - r.mean()) ** 2))
    J = np.hstack([np.cross(p, n), n])
    H_all = J.T @ J
    edges, rho = residual_correlation(p, r, s.correlation_bin_mm, s.correlation_max_mm, rng)
    smooth = float(rho[0]) if len(rho) else 0.0
    k = min(len(p), s.correlation_points)
    idx = rng.choice(len(p), k, replace=False) if k < len(p) else np.arange(k)
    D = 1e3 * squareform(pdist(p[idx]))
    which = np.minimum(np.digitize(D, edges) - 1, len(rho))
    R = np.append(rho, 0.0)[which]
    np.fill_diagonal(R, smooth)
    Jk = J[idx]
    Hk_inv = np.linalg.pinv(Jk.T @ Jk)
    Sigma = var * R
    if viewpoint_m is not None and s.field_sigma_mm > 0.0:
        ray = p[idx] - np.asarray(viewpoint_m, dtype=np.float64)
        depth = np.linalg.norm(ray, axis=1)
        u = ray / depth[:, None]
        # Image distance (px) between points: their angle apart times the focal length.
        cosang = np.clip(u @ u.T, -1.0, 1.0)
        px = s.focal_px * np.arccos(cosang)
        g = np.einsum("ij,ij->i", n[idx], u)
        field = (s.field_sigma_mm * 1e-3) ** 2 * np.exp(-0.5 * (px / s.field_length_px) ** 2)
        Sigma = Sigma + field * np.outer(g, g)
    M = Jk.T @ Sigma @ Jk
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    M = (V * np.maximum(w, 0.0)) @ V.T
    return Hk_inv @ M @ Hk_inv + var * (1.0 - smooth) * np.linalg.pinv(H_all)
