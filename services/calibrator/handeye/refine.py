"""The maximum-likelihood refinement of X and Y from a start (QR24): a robust first fit, then
outliers left out and the noise covariance re-estimated until the inlier set settles, each fit
re-linearised to convergence."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from tmsbot.services.calibrator.handeye.noise import (
    OUTLIER_CHI2,
    VAR_FLOOR,
    pooled_cov,
    robust_std,
    whitener,
)
from tmsbot.services.calibrator.handeye.residuals import (
    apply_params,
    camera_residuals,
    residuals_and_jacobian,
)


def fit(M, N, X0, Y0, W, loss="linear", f_scale=1.0):
    """Minimise sum |W_i e_i|^2 (or a robust loss of it) over X, Y from X0, Y0.

    Returns (X, Y, status, J) with J (6k, 12) the whitened Jacobian at the solution.
    """
    cache: dict = {}

    def eval_(p, X_ref, Y_ref):
        key = p.tobytes()
        if key not in cache:
            cache.clear()
            e, J = residuals_and_jacobian(p, M, N, X_ref, Y_ref)
            cache[key] = (
                np.einsum("nij,nj->ni", W, e).ravel(),
                np.einsum("nij,njk->nik", W, J).reshape(-1, 12),
            )
        return cache[key]

    X, Y, status = X0, Y0, 0
    for _ in range(6):  # re-linearise at the solution: the perturbation is only locally exact
        r = least_squares(
            lambda p, X_ref, Y_ref: eval_(p, X_ref, Y_ref)[0],
            np.zeros(12),
            jac=lambda p, X_ref, Y_ref: eval_(p, X_ref, Y_ref)[1],
            args=(X, Y),
            method="lm" if loss == "linear" else "trf",
            loss=loss,
            f_scale=f_scale,
            x_scale=np.array([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3] * 2),
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
            max_nfev=500,
        )
        X, Y, status = *apply_params(r.x, X, Y), r.status
        cache.clear()
        if (
            np.abs(r.x[[0, 1, 2, 6, 7, 8]]).max() < 1e-7
            and np.abs(r.x[[3, 4, 5, 9, 10, 11]]).max() < 1e-10
        ):
            break
    return X, Y, status, eval_(np.zeros(12), X, Y)[1]


def refine(M, N, N_cov, X0, Y0) -> dict:
    """The maximum-likelihood fit from (X0, Y0); a dict of X, Y, inlier (n,) bool, noise_cov
    (6, 6), noise_family, scale (of N_cov's sigmas), status, J (whitened Jacobian, inliers)."""
    n = len(M)

    def scaled(C, e, mask):
        d2 = np.sum(np.einsum("nij,nj->ni", whitener(C), e) ** 2, axis=1)
        return float(np.sum(d2[mask]) / max(6 * mask.sum() - 12, 1))

    e = camera_residuals(M, N, X0, Y0)
    if N_cov is None:
        s_t = max(robust_std(e[:, :3].ravel()), 1e-6)
        s_r = max(robust_std(e[:, 3:].ravel()), 1e-9)
        C = np.broadcast_to(np.diag([s_t**2] * 3 + [s_r**2] * 3), (n, 6, 6))
    else:
        d2 = np.sum(np.einsum("nij,nj->ni", whitener(N_cov), e) ** 2, axis=1)
        C = N_cov * (np.median(d2) / chi2.median(6))
    # robust start: outliers (a wrong board detection) must not steer the first fit
    X, Y, status, J = fit(M, N, X0, Y0, whitener(C), loss="soft_l1", f_scale=2.0)
    e = camera_residuals(M, N, X, Y)
    if N_cov is None:  # per-axis median absolute deviation: robust to the outliers still in
        s = np.array([max(robust_std(e[:, j]), f) for j, f in enumerate(np.sqrt(VAR_FLOOR))])
        C = np.broadcast_to(np.diag(s**2), (n, 6, 6))
    inlier = np.zeros(n, bool)
    family, scale = "given", 1.0
    for _ in range(10):
        d2 = np.sum(np.einsum("nij,nj->ni", whitener(C), e) ** 2, axis=1)
        new = d2 <= OUTLIER_CHI2
        if new.sum() < max(3, (n + 1) // 2):  # never leave out the majority
            new = d2 <= np.sort(d2)[max(3, (n + 1) // 2) - 1]
        if np.array_equal(new, inlier):
            break
        inlier = new
        X, Y, status, J = fit(M[inlier], N[inlier], X, Y, whitener(C[inlier]))
        e = camera_residuals(M, N, X, Y)
        if N_cov is None:
            C1, family = pooled_cov(e[inlier])
            C = np.broadcast_to(C1, (n, 6, 6))
        else:
            scale = scaled(N_cov, e, inlier)
            C = N_cov * scale
    X, Y, status, J = fit(M[inlier], N[inlier], X, Y, whitener(C[inlier]))
    return {
        "X": X,
        "Y": Y,
        "inlier": inlier,
        "noise_cov": np.mean(C, axis=0),
        "noise_family": family,
        "scale": float(np.sqrt(scale)),
        "status": status,
        "J": J,
    }
