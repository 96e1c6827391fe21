"""Tests of services/motion_compensator/goal.py: teaching inverts the goal chain."""

import numpy as np
import pytest

from tmsbot.services.motion_compensator.goal import coil_goal, teach_target

from support import random_T


def test_teach_then_goal_gives_back_the_taught_coil_pose():
    rng = np.random.default_rng(7)
    T_base_cam, T_cam_head, T_base_coil = (random_T(rng) for _ in range(3))
    T_head_coil = teach_target(T_base_cam, T_cam_head, T_base_coil)
    np.testing.assert_allclose(
        coil_goal(T_base_cam, T_cam_head, T_head_coil), T_base_coil, atol=1e-12
    )
    # The head moves: the goal moves rigidly with it.
    T_move = random_T(rng)
    moved = coil_goal(T_base_cam, T_cam_head @ T_move, T_head_coil)
    np.testing.assert_allclose(
        np.linalg.inv(T_base_cam @ T_cam_head @ T_move) @ moved, T_head_coil, atol=1e-12
    )


def test_goal_rejects_a_non_transform():
    with pytest.raises(ValueError, match=r"T_cam_head must be \(4, 4\)"):
        coil_goal(np.eye(4), np.eye(3), np.eye(4))
