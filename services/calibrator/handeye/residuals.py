"""The hand-eye residuals: per-pose errors of ``M_i X`` against ``Y N_i``, the camera-frame
residual the maximum-likelihood fit weighs, and its Jacobian in the 12 perturbation parameters
``[t_X mm, w_X rad, t_Y mm, w_Y rad]``."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import (
    invert,
    make_transform,
    rotation_from_vector,
    rotation_vector,
)


def pose_errors(
    M: np.ndarray, N: np.ndarray, X: np.ndarray, Y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose disagreement of M_i X and Y N_i.

    Parameters
    ----------
    M, N : (n, 4, 4); X, Y : (4, 4)

    Returns
    -------
    err_mm : (n,) translation distance in mm.
    err_deg : (n,) rotation angle of (Y N_i)^-1 M_i X in degrees.
    """
    A = M @ X
    B = Y @ N
    err_mm = 1000.0 * np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1)
    dR = np.swapaxes(B[:, :3, :3], 1, 2) @ A[:, :3, :3]
    err_deg = np.degrees(np.linalg.norm(rotation_vector(dR), axis=1)) if len(M) else np.zeros(0)
    return err_mm, err_deg


def camera_residuals(M: np.ndarray, N: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Predicted minus measured marker pose, per pose, in the camera frame.

    With ``P_i = Y^-1 M_i X`` (the T_cam_marker that X and Y predict) the residual is
    ``[1000 (t_P - t_N), rotvec(R_P R_N^T)]``: mm, then rad, both along the camera's axes (z the
    optical axis). A measurement ``t_N = t + dt``, ``R_N = exp(dw) R`` gives ``-[dt, dw]``.

    Parameters
    ----------
    M, N : (n, 4, 4); X, Y : (4, 4)

    Returns
    -------
    (n, 6) float
    """
    P = invert(Y)[None] @ M @ X[None]
    e_t = 1000.0 * (P[:, :3, 3] - N[:, :3, 3])
    if not len(M):
        return np.zeros((0, 6))
    e_r = rotation_vector(P[:, :3, :3] @ np.swapaxes(N[:, :3, :3], 1, 2))
    return np.concatenate([e_t, e_r], axis=1)


def rss(M: np.ndarray, N: np.ndarray, X: np.ndarray, Y: np.ndarray) -> float:
    """The seed's RSS: sum_i ||(M_i X - Y N_i)[:3, :4]||_F^2, translations in metres."""
    D = (M @ X - Y @ N)[:, :3, :]
    return float(np.sum(D**2))


def apply_params(p: np.ndarray, X0: np.ndarray, Y0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """X, Y (4, 4) of X0, Y0 perturbed by p = [t_X mm, w_X rad, t_Y mm, w_Y rad] (rotations
    perturbed on the right)."""
    X = make_transform(X0[:3, :3] @ rotation_from_vector(p[3:6]), X0[:3, 3] + p[0:3] / 1000.0)
    Y = make_transform(Y0[:3, :3] @ rotation_from_vector(p[9:12]), Y0[:3, 3] + p[6:9] / 1000.0)
    return X, Y


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def _so3_jacobian(phi: np.ndarray, inverse_left: bool) -> np.ndarray:
    """(n, 3) rotation vectors -> (n, 3, 3): the right Jacobian J_r, or the inverse left one.

    J_r(phi) maps a small change of phi to the body-frame change of exp(phi); J_l^-1(phi) maps a
    small left perturbation exp(d) exp(phi) to the change of its rotation vector (Barfoot,
    State Estimation for Robotics, 2017, eqs. 7.77a and 7.79a).
    """
    th = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = _skew(phi)
    K2 = K @ K
    small = th < 1e-6
    t = np.where(small, 1.0, th)
    eye = np.eye(3)
    if inverse_left:
        c = np.where(small, 1.0 / 12.0, 1.0 / t**2 - (1.0 + np.cos(t)) / (2.0 * t * np.sin(t)))
        return eye - 0.5 * K + c * K2
    a = np.where(small, 0.5, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0, (t - np.sin(t)) / t**3)
    return eye - a * K + b * K2


def residuals_and_jacobian(
    p: np.ndarray, M: np.ndarray, N: np.ndarray, X0: np.ndarray, Y0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame residuals (n, 6) at ``apply_params(p, X0, Y0)`` and their Jacobian (n, 6, 12).

    With P = Y^-1 M X: d t_P = R_Y^T R_M dt_X - R_Y^T dt_Y + [t_P]x w_Y (w_Y right perturbation
    of R_Y), and the rotation residual phi = log(R_P R_N^T) moves by J_l^-1(phi) (R0 w_X - w_Y),
    R0 = R_Y^T R_M R_X; the parameters' own exp() adds J_r(p_w).
    """
    X, Y = apply_params(p, X0, Y0)
    e = camera_residuals(M, N, X, Y)
    n = len(M)
    RYt = Y[:3, :3].T
    RYtRM = RYt[None] @ M[:, :3, :3]
    t_P = np.einsum("nij,j->ni", RYtRM, X[:3, 3]) + (M[:, :3, 3] - Y[:3, 3]) @ RYt.T
    R0 = RYtRM @ X[:3, :3]
    Jl_inv = _so3_jacobian(e[:, 3:], inverse_left=True)
    J = np.zeros((n, 6, 12))
    J[:, :3, 0:3] = RYtRM
    J[:, :3, 6:9] = -RYt
    J[:, :3, 9:12] = 1000.0 * _skew(t_P)
    J[:, 3:, 3:6] = Jl_inv @ R0
    J[:, 3:, 9:12] = -Jl_inv
    J[:, :, 3:6] = J[:, :, 3:6] @ _so3_jacobian(p[None, 3:6], inverse_left=False)
    J[:, :, 9:12] = J[:, :, 9:12] @ _so3_jacobian(p[None, 9:12], inverse_left=False)
    return e, J


#: Noise-covariance families tried on the residuals, with their free parameters: one variance
#: per block (isotropic translation and rotation), one per camera axis, full 3x3 blocks, full
#: 6x6. The family with the least BIC is kept, so isotropic noise is not weighed by sampling
