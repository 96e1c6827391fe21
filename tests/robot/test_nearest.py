"""Tests for robot/nearest.py: the solution nearest the current joints, limits, weights."""

import numpy as np
import pytest
from kinematics_support import GENERIC_Q, PI, POS_TOL_M, pose_errors

from tmsbot import robot as kin


def test_nearest_returns_current_configuration_for_current_pose():
    rng = np.random.default_rng(5)
    Q = rng.uniform(-2 * PI, 2 * PI, (300, 6))
    T = kin.forward_batch(Q)
    for q, Tq in zip(Q, T, strict=True):
        np.testing.assert_allclose(kin.nearest(Tq, q), q, atol=1e-8)
    qb, found = kin.nearest_batch(T, Q)
    assert found.all()
    np.testing.assert_allclose(qb, Q, atol=1e-8)


def test_nearest_crosses_pi_without_a_full_turn():
    goal = np.array([-3.1, -1.2, 1.3, -1.1, 1.4, 0.2])
    current = goal.copy()
    current[0] = 3.1
    best = kin.nearest(kin.forward(goal), current)
    assert best[0] == pytest.approx(-3.1 + 2 * PI, abs=1e-9)  # 3.1832, not -3.1
    np.testing.assert_allclose(best[1:], goal[1:], atol=1e-9)
    qb, _ = kin.nearest_batch(kin.forward(goal)[None], current)
    np.testing.assert_allclose(qb[0], best, atol=1e-12)


def test_nearest_joint_limits_drop_and_shift_solutions():
    q = np.array([0.4, -2.0, 1.9, -1.5, 1.1, 0.6])
    T = kin.forward(q)
    # Elbow-down only (q3 <= 0): the current, elbow-up configuration is dropped.
    lim = np.tile([-2 * PI, 2 * PI], (6, 1))
    lim[2] = (-PI, 0.0)
    best = kin.nearest(T, q, joint_limits=lim)
    assert best is not None and best[2] <= 0.0
    assert max(pose_errors(kin.forward(best), T)) < POS_TOL_M
    # A limit nothing satisfies: no solution.
    lim[0] = (2.0, 2.1)
    assert kin.nearest(T, q, joint_limits=lim) is None
    qb, found = kin.nearest_batch(T[None], q, joint_limits=lim)
    assert not found[0] and np.isnan(qb[0]).all()
    # Near the +2 pi stop the nearest equivalent (6.38) is out of range; a turn back is chosen.
    current = q.copy()
    current[5] = 6.2
    goal = q.copy()
    goal[5] = 0.1
    best = kin.nearest(kin.forward(goal), current)
    assert best[5] == pytest.approx(0.1, abs=1e-9)
    qb, _ = kin.nearest_batch(kin.forward(goal)[None], current)
    np.testing.assert_allclose(qb[0], best, atol=1e-12)


def test_nearest_weights_change_the_choice():
    T = kin.forward(GENERIC_Q)
    S, valid = kin.inverse_batch(T[None])
    a, b = S[0, 0], S[0, 1]  # one elbow pair: same q1, q5, q6
    current = a.copy()
    current[1] = b[1]  # unweighted: a is |a2 - b2| away, b is |a3 - b3| + |a4 - b4| away
    heavy_q2 = np.array([1.0, 100.0, 1.0, 1.0, 1.0, 1.0])
    heavy_q3q4 = np.array([1.0, 1.0, 100.0, 100.0, 1.0, 1.0])
    pick_b = kin.nearest(T, current, weights=heavy_q2)
    pick_a = kin.nearest(T, current, weights=heavy_q3q4)
    # Branch b, each angle moved to its equivalent nearest the current one (q3, q4 by +2 pi).
    np.testing.assert_allclose(kin.wrap_angle(pick_b - b), 0.0, atol=1e-12)
    assert np.all(np.abs(pick_b - current) <= PI)
    np.testing.assert_allclose(pick_a, a, atol=1e-12)
    qb, _ = kin.nearest_batch(T[None], current, weights=heavy_q2)
    np.testing.assert_allclose(qb[0], pick_b, atol=1e-12)


def test_nearest_rejects_bad_arguments():
    T = kin.forward(GENERIC_Q)
    q = GENERIC_Q
    with pytest.raises(ValueError, match=r"weights must be \(6,\), got \(3,\)"):
        kin.nearest(T, q, weights=np.ones(3))
    with pytest.raises(ValueError, match="weights must be finite and >= 0"):
        kin.nearest(T, q, weights=-np.ones(6))
    with pytest.raises(ValueError, match=r"joint_limits must be \(6, 2\)"):
        kin.nearest(T, q, joint_limits=np.zeros((6, 3)))
    with pytest.raises(ValueError, match=r"q_current must be \(6,\), got \(7,\)"):
        kin.nearest(T, np.zeros(7))
    with pytest.raises(ValueError, match="q_current must be finite"):
        kin.nearest(T, [0, 0, 0, np.inf, 0, 0])


def test_nearest_batch_matches_nearest():
    rng = np.random.default_rng(11)
    Q = rng.uniform(-PI, PI, (200, 6))
    cur = Q + rng.uniform(-0.8, 0.8, Q.shape)
    T = kin.forward_batch(Q)
    qb, found = kin.nearest_batch(T, cur)
    for i in range(200):
        single = kin.nearest(T[i], cur[i])
        assert found[i] == (single is not None)
        # Same choice, or an exact tie in cost (elbow pairs can tie to the last bit).
        cost_single, cost_batch = np.abs(single - cur[i]).sum(), np.abs(qb[i] - cur[i]).sum()
        assert cost_batch == pytest.approx(cost_single, abs=1e-12)
        if not np.allclose(qb[i], single, atol=1e-9):
            assert max(pose_errors(kin.forward(qb[i]), T[i])) < POS_TOL_M
    with pytest.raises(ValueError, match=r"q_current must be \(6,\) or \(200, 6\)"):
        kin.nearest_batch(T, cur[:5])


def test_solve_nearest_is_nearest_and_the_solution_count_from_one_solve():
    rng = np.random.default_rng(11)
    T_flange_tool = np.eye(4)
    T_flange_tool[2, 3] = 0.075
    elbow_down = np.tile([-2 * PI, 2 * PI], (6, 1))
    elbow_down[2] = (-PI, 0.0)
    narrow = elbow_down.copy()
    narrow[0] = (2.0, 2.1)  # solutions exist, but mostly none within the limits
    weights = np.array([2.0, 1.0, 1.0, 0.5, 0.5, 0.25])
    seen = {"ok": 0, "limits": 0, "unreachable": 0}
    for i in range(300):
        q = rng.uniform(-PI, PI, 6)
        T = kin.forward(q, T_flange_tool=T_flange_tool)
        if i % 10 == 0:
            T[:3, 3] *= 3.0  # out of reach
        current = q + rng.normal(0.0, 0.05, 6)
        for limits in (None, elbow_down, narrow):
            got, n = kin.solve_nearest(T, current, "ur5", weights, limits, T_flange_tool)
            expected = kin.nearest(T, current, "ur5", weights, limits, T_flange_tool)
            assert n == len(kin.inverse(T, "ur5", T_flange_tool=T_flange_tool))
            if expected is None:
                assert got is None
                seen["unreachable" if n == 0 else "limits"] += 1
            else:
                np.testing.assert_array_equal(got, expected)
                seen["ok"] += 1
    assert all(seen.values()), seen
