"""The closed-form start of the hand-eye solve: QR24, the linear 24-unknown least squares of
Ernst et al. (2012), "Non-orthogonal tool/flange and robot/world calibration", Int. J. Med.
Robot. Comput. Assist. Surg. 8(4)."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import (
    make_transform,
    project_to_so3,
)
from tmsbot.services.calibrator.handeye.checks import validate_pair


def qr24(
    M: np.ndarray, N: np.ndarray, *, refit_translation: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Linear least squares solution of M_i X = Y N_i (QR24, Ernst et al. 2012).

    The 12 entries of each of X and Y (rotation blocks not constrained to be orthonormal) are
    solved from the 12 scalar equations per pose, R_M R_X = R_Y R_N and
    R_M t_X + t_M = R_Y t_N + t_Y. Translations are divided by a characteristic length (RMS of
    the input translations) so that translation and rotation unknowns are of order 1 and the
    system is well conditioned whatever the unit. The rotation blocks are then projected onto
    SO(3) (SVD, det +1), as in the paper.

    Parameters
    ----------
    M : (n, 4, 4) float
        T_base_flange, metres.
    N : (n, 4, 4) float
        T_cam_marker, metres.
    refit_translation : bool
        If True, re-solve t_X and t_Y by linear least squares with the projected rotations held
        fixed (the paper keeps the translations of the unconstrained solution). Measured by
        tests/bench/handeye.py: on the seed's +-10 deg poses with 1 mm / 0.3 deg noise the
        paper's translations are ~320 mm off, refitted ones ~5 mm; on +-45 deg poses 24 vs 1.3 mm.

    Returns
    -------
    X : (4, 4) T_flange_marker
    Y : (4, 4) T_base_cam

    Raises
    ------
    ValueError
        Bad shapes, non-finite or non-rigid input, fewer than 3 poses, or a rank-deficient
        system (the pose set does not determine X and Y).
    """
    M, N, _ = validate_pair(M, N)
    n = len(M)
    RM, tM = M[:, :3, :3], M[:, :3, 3]
    RN, tN = N[:, :3, :3], N[:, :3, 3]
    L = float(np.sqrt(0.5 * (np.mean(np.sum(tM**2, 1)) + np.mean(np.sum(tN**2, 1)))))
    L = L if L > 0 else 1.0
    I3 = np.eye(3)
    # unknowns z = [vec(R_X) (9), vec(R_Y) (9), t_X/L (3), t_Y/L (3)], vec column-major
    # per pose: kron(I3, R_M), -kron(R_N^T, I3), -kron(t_N^T / L, I3), as stacks
    A = np.zeros((n, 12, 24))
    b = np.zeros((n, 12))
    A[:, :9, :9] = np.einsum("ab,nij->naibj", I3, RM).reshape(n, 9, 9)
    A[:, :9, 9:18] = -np.einsum("nba,ij->naibj", RN, I3).reshape(n, 9, 9)
    A[:, 9:, 9:18] = -np.einsum("nb,ij->nibj", tN / L, I3).reshape(n, 3, 9)
    A[:, 9:, 18:21] = RM
    A[:, 9:, 21:24] = -I3
    b[:, 9:] = -tM / L
    A = A.reshape(-1, 24)
    b = b.reshape(-1)
    z, _, rank, sv = np.linalg.lstsq(A, b, rcond=None)
    if rank < 24 or sv[-1] < 1e-10 * sv[0]:
        raise ValueError(
            f"QR24 system is rank deficient (rank {rank} of 24, condition "
            f"{sv[0] / max(sv[-1], 1e-300):.1e}): the poses do not determine X and Y; "
            "rotate the flange about at least two different axes"
        )
    R_X = project_to_so3(z[:9].reshape(3, 3, order="F"))
    R_Y = project_to_so3(z[9:18].reshape(3, 3, order="F"))
    t_X = z[18:21] * L
    t_Y = z[21:24] * L
    if refit_translation:
        # R_M t_X - t_Y = R_Y t_N - t_M, linear in (t_X, t_Y) once the rotations are fixed
        At = np.concatenate([RM, -np.broadcast_to(I3, (n, 3, 3))], axis=2).reshape(-1, 6)
        bt = (np.einsum("ij,nj->ni", R_Y, tN) - tM).reshape(-1)
        sol = np.linalg.lstsq(At, bt, rcond=None)[0]
        t_X, t_Y = sol[:3], sol[3:]
    return make_transform(R_X, t_X), make_transform(R_Y, t_Y)
