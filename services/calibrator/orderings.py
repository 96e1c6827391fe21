"""Corner orderings of the calibration board: the four orderings a detector may report, the
marker-frame symmetry each means, and the choice of one at the start pose and at every later pose.

A board with an odd number of inner corners both ways (the default 7 x 5) looks the same turned
180 deg, and a detector may also report the grid mirrored (starting at another corner). Each of
these four orderings is a symmetry ``S`` of the object points, giving ``T_cam_marker @ S``. The
ordering is fixed at the start pose (camera in front of the printed face, camera mounted upright:
``camera_up_base``) and at every later pose the one closest to the prediction
``inv(Y_guess) @ M_i @ X_guess`` is taken, so every ``N_i`` refers to the same marker frame.
"""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import invert, rotation_angle_rad
from tmsbot.services.calibrator import board as bd


def board_symmetries(board: bd.Checkerboard) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The four corner orderings of a board and the marker-frame symmetry each one means.

    Parameters
    ----------
    board : Checkerboard

    Returns
    -------
    list of (name, perm, S): ``perm`` (n,) int reorders found corners (``uv[perm]``) and
    ``S`` (4, 4) is the rigid symmetry of the object points with
    ``object_points()[perm] == (S @ object_points())`` so the fit on ``uv[perm]`` is
    ``T_cam_marker @ S``.
    """
    idx = np.arange(board.n_corners).reshape(board.rows_inner, board.cols_inner)
    c = board.center()
    out = []
    for name, perm, diag in [
        ("as_found", idx, (1.0, 1.0, 1.0)),
        ("reversed", idx[::-1, ::-1], (-1.0, -1.0, 1.0)),
        ("rows_flipped", idx[::-1, :], (1.0, -1.0, -1.0)),
        ("cols_flipped", idx[:, ::-1], (-1.0, 1.0, -1.0)),
    ]:
        S = np.eye(4)
        S[:3, :3] = np.diag(diag)
        S[:3, 3] = c - S[:3, :3] @ c
        out.append((name, perm.ravel().copy(), S))
    return out


def start_ordering(
    T_cam_marker: np.ndarray,
    T_base_flange: np.ndarray,
    X_guess: np.ndarray,
    board: bd.Checkerboard,
    camera_up_base: np.ndarray,
) -> tuple[int, np.ndarray]:
    """Choose the corner ordering at the start pose and the first guess of T_base_cam.

    Of the orderings that put the camera in front of the printed face (marker z towards the
    camera), the one whose guess ``Y = T_base_flange @ X_guess @ inv(T_cam_marker @ S)`` has the
    image's up direction (-y of the camera) closest to ``camera_up_base`` wins.

    Returns
    -------
    (k, Y_guess): index into :func:`board_symmetries`, (4, 4) T_base_cam.
    """
    up = np.asarray(camera_up_base, dtype=np.float64)
    up = up / np.linalg.norm(up)
    best = None
    for k, (_, _, S) in enumerate(board_symmetries(board)):
        N = T_cam_marker @ S
        cam_in_marker = invert(N)[:3, 3]
        if cam_in_marker[2] <= 0:
            continue
        Y = T_base_flange @ X_guess @ invert(N)
        score = float(-Y[:3, 1] @ up)
        if best is None or score > best[0]:
            best = (score, k, Y)
    if best is None:  # cannot happen for a finite pose: two orderings always face the camera
        raise ValueError("no corner ordering puts the camera in front of the board")
    return best[1], best[2]


def nearest_ordering(
    N_found: np.ndarray, N_pred: np.ndarray, symmetries: list[tuple[str, np.ndarray, np.ndarray]]
) -> tuple[int, float]:
    """The ordering whose marker pose ``N_found @ S`` turns least from the prediction.

    Parameters
    ----------
    N_found : (4, 4) T_cam_marker as fitted on the corners as found.
    N_pred : (4, 4) T_cam_marker predicted by the first guess, ``inv(Y_guess) @ M @ X_guess``.
    symmetries : from :func:`board_symmetries`.

    Returns
    -------
    (k, error_deg): index into ``symmetries``, rotation between ``N_found @ S_k`` and the
    prediction (deg).
    """
    errs = [
        float(np.degrees(rotation_angle_rad(N_pred[:3, :3].T @ (N_found @ S)[:3, :3])))
        for _, _, S in symmetries
    ]
    k = int(np.argmin(errs))
    return k, errs[k]
