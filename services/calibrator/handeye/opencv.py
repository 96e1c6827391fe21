"""OpenCV's hand-eye solvers as peers of :func:`calibrate` (benchmark only): the robot-world
solver and the relative-motion hand-eye solvers, with our frames mapped onto theirs."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import (
    invert,
    make_transform,
    project_to_so3,
)
from tmsbot.services.calibrator.handeye.checks import validate_pair


def _cv_lists(T: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A stack (n, 4, 4) as OpenCV's hand-eye functions take it: rotations (3, 3), t (3, 1)."""
    return [A[:3, :3] for A in T], [A[:3, 3].reshape(3, 1) for A in T]


def opencv_robot_world(
    M: np.ndarray, N: np.ndarray, method: str = "SHAH"
) -> tuple[np.ndarray, np.ndarray]:
    """Solve M_i X = Y N_i with cv2.calibrateRobotWorldHandEye (peer for the benchmark).

    OpenCV solves A_i X' = Z B_i with A = cTw (world2cam), X' = wTb (base2world),
    Z = cTg (gripper2cam), B = gTb (base2gripper), for a camera on the gripper looking at a
    fixed pattern. Inverting ours gives N_i^-1 Y^-1 = X^-1 M_i^-1, so its "camera" is our marker,
    its "world" our camera and its "gripper" our flange: A = N^-1 (T_marker_cam),
    B = M^-1 (T_flange_base), and its outputs are wTb = T_cam_base = Y^-1 and
    cTg = T_marker_flange = X^-1.

    Parameters
    ----------
    M, N : (n, 4, 4); method : "SHAH" or "LI"

    Returns
    -------
    X : (4, 4) T_flange_marker; Y : (4, 4) T_base_cam
    """
    import cv2

    M, N, _ = validate_pair(M, N)
    flag = {
        "SHAH": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
        "LI": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
    }[method.upper()]
    R_b2w, t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
        *_cv_lists(invert(N)), *_cv_lists(invert(M)), method=flag
    )
    Y = invert(make_transform(np.asarray(R_b2w), np.asarray(t_b2w).ravel()))
    X = invert(make_transform(np.asarray(R_g2c), np.asarray(t_g2c).ravel()))
    return X, Y


def opencv_hand_eye(
    M: np.ndarray, N: np.ndarray, method: str = "TSAI"
) -> tuple[np.ndarray, np.ndarray]:
    """Solve M_i X = Y N_i with cv2.calibrateHandEye on the relative motions (benchmark peer).

    calibrateHandEye is written for a camera on the gripper: T_base_gripper_i T_gripper_cam
    T_cam_target_i = T_base_target for every i. Ours is the eye-to-hand case, M_i^-1 Y N_i = X,
    which is that equation with its "base" our flange and its "gripper" our base: it gets
    ``gripper2base = M^-1`` (T_flange_base) and ``target2cam = N``, and returns
    ``cam2gripper = Y``. It does not give X; X is then the mean of M_i^-1 Y N_i (chordal mean
    rotation, mean translation), the least-squares X for that Y.

    Parameters
    ----------
    M, N : (n, 4, 4); method : "TSAI", "PARK", "HORAUD", "ANDREFF" or "DANIILIDIS"

    Returns
    -------
    X : (4, 4) T_flange_marker; Y : (4, 4) T_base_cam
    """
    import cv2

    M, N, _ = validate_pair(M, N)
    flag = {
        "TSAI": cv2.CALIB_HAND_EYE_TSAI,
        "PARK": cv2.CALIB_HAND_EYE_PARK,
        "HORAUD": cv2.CALIB_HAND_EYE_HORAUD,
        "ANDREFF": cv2.CALIB_HAND_EYE_ANDREFF,
        "DANIILIDIS": cv2.CALIB_HAND_EYE_DANIILIDIS,
    }[method.upper()]
    G = invert(M)
    R_c2g, t_c2g = cv2.calibrateHandEye(*_cv_lists(G), *_cv_lists(N), method=flag)
    Y = make_transform(project_to_so3(np.asarray(R_c2g)), np.asarray(t_c2g).ravel())
    Xs = G @ Y[None] @ N
    X = make_transform(project_to_so3(Xs[:, :3, :3].sum(axis=0)), Xs[:, :3, 3].mean(axis=0))
    return X, Y
