"""Tests of services/motion_compensator/predict.py: velocity fit, prediction, pose history."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import check_transform
from tmsbot.services.motion_compensator.predict import (
    PoseHistory,
    fit_pose,
    fit_velocity,
    line_weights,
    predict,
)


def moving_pose(t_s, v=(0.03, -0.01, 0.02), w=(0.0, 0.3, 0.4)):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(w) * t_s).as_matrix()
    T[:3, 3] = np.array([0.1, 0.0, 1.0]) + np.asarray(v) * t_s
    return T


def test_constant_twist_is_recovered_and_predicted():
    stamps = np.arange(5) * 33_000_000
    Ts = np.stack([moving_pose(s * 1e-9) for s in stamps])
    vel = fit_velocity(stamps, Ts)
    np.testing.assert_allclose(vel.linear_m_s, (0.03, -0.01, 0.02), atol=1e-9)
    np.testing.assert_allclose(vel.angular_rad_s, (0.0, 0.3, 0.4), atol=1e-6)
    T_ahead = predict(Ts[-1], vel, 0.05)
    np.testing.assert_allclose(T_ahead, moving_pose(stamps[-1] * 1e-9 + 0.05), atol=1e-7)


def test_noisy_fit_beats_holding_the_last_pose():
    rng = np.random.default_rng(3)
    stamps = np.arange(6) * 33_000_000
    Ts = np.stack([moving_pose(s * 1e-9) for s in stamps])
    Ts[:, :3, 3] += rng.normal(0, 0.0002, (6, 3))
    truth = moving_pose(stamps[-1] * 1e-9 + 0.05)
    held = np.linalg.norm(Ts[-1, :3, 3] - truth[:3, 3])
    ahead = np.linalg.norm(predict(Ts[-1], fit_velocity(stamps, Ts), 0.05)[:3, 3] - truth[:3, 3])
    assert ahead < 0.5 * held


def test_fit_pose_is_exact_on_a_line_and_averages_noise():
    stamps = np.arange(15) * 33_000_000
    Ts = np.stack([moving_pose(s * 1e-9) for s in stamps])
    mid = int(stamps[-1] - 40_000_000)
    np.testing.assert_allclose(fit_pose(stamps, Ts, mid), moving_pose(mid * 1e-9), atol=1e-6)
    np.testing.assert_allclose(fit_pose(stamps[:1], Ts[:1], 5), Ts[0])
    # 0.2 mm of noise per pose: the fitted pose at the last stamp is better than that pose.
    rng = np.random.default_rng(4)
    errors_fit, errors_last = [], []
    for _ in range(200):
        noisy = Ts.copy()
        noisy[:, :3, 3] += rng.normal(0, 0.0002, (15, 3))
        truth = Ts[-1, :3, 3]
        errors_fit.append(np.linalg.norm(fit_pose(stamps, noisy, stamps[-1])[:3, 3] - truth))
        errors_last.append(np.linalg.norm(noisy[-1, :3, 3] - truth))
    assert np.sqrt(np.mean(np.square(errors_fit))) < 0.6 * np.sqrt(np.mean(np.square(errors_last)))
    with pytest.raises(ValueError, match="at least one pose"):
        fit_pose(stamps[:0], Ts[:0], 0)


def test_history_nearest_velocity_and_gaps():
    h = PoseHistory(keep_ns=1_000_000_000)
    for k in range(10):
        assert h.append(k * 33_000_000, moving_pose(k * 0.033))
    assert not h.append(0, np.eye(4))  # older than the newest: ignored
    stamp, T = h.nearest(100_000_000)
    assert stamp == 99_000_000
    np.testing.assert_allclose(h.velocity(5, 120_000_000).linear_m_s, (0.03, -0.01, 0.02))
    h.append(2_000_000_000, moving_pose(2.0))  # after a gap: one pose, no velocity
    assert len(h) == 1 + sum(1 for k in range(10) if k * 33_000_000 >= 1_000_000_000)
    np.testing.assert_allclose(h.velocity(5, 120_000_000).linear_m_s, 0.0)


def test_rejections():
    with pytest.raises(ValueError, match=r"T must be \(4, 4\), got \(3, 4\)"):
        check_transform(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="orthonormal"):
        check_transform(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError, match="strictly increasing"):
        fit_velocity(np.array([0, 0]), np.stack([np.eye(4)] * 2))
    with pytest.raises(ValueError, match="Ts must be"):
        fit_velocity(np.array([0, 1]), np.eye(4))


def test_line_weights_are_the_least_squares_line_of_polyfit():
    rng = np.random.default_rng(7)
    for n in (2, 3, 5, 15, 60):
        # Irregular frame intervals (20-50 ms) ending at an epoch-sized stamp, as the tracker's.
        stamps = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(20_000_000, 50_000_000, n))
        y = rng.normal(0.0, 0.1, (n, 6))
        t = (stamps - stamps[-1]) * 1e-9
        coef = line_weights(stamps) @ y
        for k in range(6):
            np.testing.assert_allclose(coef[:, k], np.polyfit(t, y[:, k], 1), rtol=1e-9, atol=1e-12)


def test_fast_fit_equals_the_reference_formula():
    """fit_velocity and fit_pose against the formula they replaced: np.linalg.lstsq of
    [t, 1] on positions and scipy's rotation vectors relative to the newest pose."""
    rng = np.random.default_rng(8)
    for _ in range(50):
        n = int(rng.integers(2, 16))
        stamps = np.cumsum(rng.integers(20_000_000, 50_000_000, n))
        Ts = np.stack(
            [
                moving_pose(s * 1e-9, v=rng.normal(0, 0.05, 3), w=rng.normal(0, 0.5, 3))
                for s in stamps
            ]
        )
        Ts[:, :3, 3] += rng.normal(0, 0.0005, (n, 3))
        t = (stamps - stamps[-1]) * 1e-9
        R_last = Ts[-1, :3, :3]
        y = np.column_stack(
            [Ts[:, :3, 3], Rotation.from_matrix(Ts[:, :3, :3] @ R_last.T).as_rotvec()]
        )
        coef, *_ = np.linalg.lstsq(np.column_stack([t, np.ones(n)]), y, rcond=None)
        vel = fit_velocity(stamps, Ts)
        np.testing.assert_allclose(vel.linear_m_s, coef[0, :3], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(vel.angular_rad_s, coef[0, 3:], rtol=1e-9, atol=1e-12)
        at = int(stamps[-1]) + int(rng.integers(-100_000_000, 100_000_000))
        y_at = coef[1] + coef[0] * (at - int(stamps[-1])) * 1e-9
        expected = np.eye(4)
        expected[:3, :3] = Rotation.from_rotvec(y_at[3:]).as_matrix() @ R_last
        expected[:3, 3] = y_at[:3]
        np.testing.assert_allclose(fit_pose(stamps, Ts, at), expected, atol=1e-12)
        horizon_s = float(rng.uniform(0, 0.15))
        ahead = np.eye(4)
        ahead[:3, :3] = Rotation.from_rotvec(vel.angular_rad_s * horizon_s).as_matrix() @ R_last
        ahead[:3, 3] = Ts[-1, :3, 3] + vel.linear_m_s * horizon_s
        np.testing.assert_allclose(predict(Ts[-1], vel, horizon_s), ahead, atol=1e-12)
