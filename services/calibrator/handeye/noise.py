"""The noise model of the hand-eye fit: the camera-frame covariance of one marker pose's error
(a given ``N_cov`` checked, or one pooled from the residuals with its family chosen by BIC),
its whitening, and the outlier threshold."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

#: A pose whose squared Mahalanobis distance (6 dof) exceeds this is an outlier: the chi-square
#: 0.999 quantile, so on Gaussian noise one inlier pose in a thousand is lost.
OUTLIER_CHI2 = float(chi2.ppf(0.999, 6))

# floors that keep whitening finite on noiseless data: 1 nm and 1 nrad
VAR_FLOOR = np.array([1e-12] * 3 + [1e-18] * 3)


def robust_std(x: np.ndarray) -> float:
    """The standard deviation a Gaussian would have for this median absolute deviation."""
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def whitener(C: np.ndarray) -> np.ndarray:
    """(n, 6, 6) W with W^T W = C^-1 for covariances C (n, 6, 6)."""
    C = C + np.diag(VAR_FLOOR)
    return np.linalg.inv(np.linalg.cholesky(C))


COV_FAMILIES = {"isotropic": 2, "diagonal": 6, "blocks": 12, "full": 21}


def pooled_cov(e: np.ndarray) -> tuple[np.ndarray, str]:
    """Noise covariance (6, 6) from inlier residuals e (k, 6), and the family chosen (BIC)."""
    k = len(e)
    S = e.T @ e / max(k - 2.0, 1.0)  # 12 parameters take 2 poses' worth of the 6 k residuals
    S = S + np.diag(VAR_FLOOR)
    cands = {
        "isotropic": np.diag([np.trace(S[:3, :3]) / 3.0] * 3 + [np.trace(S[3:, 3:]) / 3.0] * 3),
        "diagonal": np.diag(np.diag(S)),
        "blocks": np.block([[S[:3, :3], np.zeros((3, 3))], [np.zeros((3, 3)), S[3:, 3:]]]),
        "full": S,
    }
    k_eff = max(k - 2.0, 1.0)
    best, best_bic = "isotropic", np.inf
    for name, C in cands.items():
        if COV_FAMILIES[name] >= 6 * k_eff / 2:  # not enough residuals to estimate it
            continue
        sign, logdet = np.linalg.slogdet(C)
        # -2 log-likelihood at the family's estimate: k (log det C + tr(C^-1 S)) + p log k
        bic = k_eff * (logdet + np.trace(np.linalg.solve(C, S))) + COV_FAMILIES[name] * np.log(
            k_eff
        )
        if sign > 0 and bic < best_bic:
            best, best_bic = name, bic
    return cands[best], best


def check_N_cov(N_cov: np.ndarray | None, n: int) -> np.ndarray | None:
    if N_cov is None:
        return None
    C = np.asarray(N_cov, dtype=np.float64)
    if C.shape == (6, 6):
        C = np.broadcast_to(C, (n, 6, 6))
    if C.shape != (n, 6, 6):
        raise ValueError(f"N_cov must be (6, 6) or ({n}, 6, 6), got {C.shape}")
    if not np.all(np.isfinite(C)):
        raise ValueError("N_cov has NaN or inf entries")
    if np.abs(C - np.swapaxes(C, 1, 2)).max() > 1e-9 * np.abs(C).max():
        raise ValueError("N_cov must be symmetric")
    eig = np.linalg.eigvalsh(C)
    if np.any(eig[:, 0] <= 0):
        i = int(np.argmax(eig[:, 0] <= 0))
        raise ValueError(f"N_cov[{i}] is not positive definite (least eigenvalue {eig[i, 0]:.3g})")
    return C
