"""Tests of services/calibrator/orderings.py: the board's four corner orderings and the choice."""

import numpy as np

from tmsbot.robot import forward
from tmsbot.services.calibrator import board as bd
from tmsbot.services.calibrator.config import CalibratorSettings
from tmsbot.services.calibrator.orderings import board_symmetries, nearest_ordering, start_ordering
from tmsbot.sim import world as sim_world


def test_board_symmetries_match_reordered_object_points():
    board = bd.Checkerboard(7, 5, 0.03)
    obj = board.object_points()
    names = []
    for name, perm, S in board_symmetries(board):
        names.append(name)
        np.testing.assert_allclose(obj[perm], obj @ S[:3, :3].T + S[:3, 3], atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(S[:3, :3]), 1.0)
    assert names == ["as_found", "reversed", "rows_flipped", "cols_flipped"]


def test_start_ordering_picks_the_upright_camera_facing_the_print():
    board = bd.Checkerboard(7, 5, 0.03)
    X = CalibratorSettings().X_guess()
    Y_true = sim_world.T_BASE_CAM
    M = forward(np.array(CalibratorSettings().start_joints_rad), "ur5")
    N_true = np.linalg.inv(Y_true) @ M @ X
    for name, _, S in board_symmetries(board):
        # whatever ordering the detector reported, the choice undoes it
        k, Y = start_ordering(N_true @ S, M, X, board, (0.0, 0.0, 1.0))
        S_k = board_symmetries(board)[k][2]
        np.testing.assert_allclose(N_true @ S @ S_k, N_true, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(Y, Y_true, atol=1e-9)


def test_nearest_ordering_undoes_the_reported_ordering_and_measures_the_rest():
    board = bd.Checkerboard(7, 5, 0.03)
    symmetries = board_symmetries(board)
    rng = np.random.default_rng(4)
    N_pred = np.eye(4)
    N_pred[:3, 3] = rng.uniform(-0.1, 0.1, 3) + (0.0, 0.0, 0.6)
    tilt = np.eye(4)  # the fit 2 deg off the prediction about the marker's x axis
    a = np.radians(2.0)
    tilt[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    for k_reported, (name, _, S) in enumerate(symmetries):
        # the detector reported ordering k: the fit is N_pred @ tilt @ inv(S), undone by S
        N_found = N_pred @ tilt @ np.linalg.inv(S)
        k, err_deg = nearest_ordering(N_found, N_pred, symmetries)
        assert k == k_reported, name
        np.testing.assert_allclose(err_deg, 2.0, atol=1e-9)
