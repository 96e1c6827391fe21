"""Tests for services/head_tracker/jitter.py (the registrations' measured frame-to-frame
spread) and the pose filter that matches its measurement covariance to it (smooth.py)."""

import numpy as np
import pytest

from tmsbot.schemas.geometry import pose_error, rotation_from_vector
from tmsbot.services.head_tracker.jitter import JitterEstimate
from tmsbot.services.head_tracker.smooth import PoseFilter, SmoothingSettings

PERIOD_NS = 33_333_333
R_CAM_FACING = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def moving(k: int, w_rad_s=(0.0, 0.3, 0.1), v_m_s=(0.01, -0.02, 0.0)) -> np.ndarray:
    """T_cam_head (4, 4) of a head turning and moving at a constant rate, frame k (30 Hz)."""
    t = k * PERIOD_NS * 1e-9
    T = np.eye(4)
    T[:3, :3] = rotation_from_vector(np.asarray(w_rad_s) * t) @ R_CAM_FACING
    T[:3, 3] = np.array([0.02, -0.03, 1.0]) + np.asarray(v_m_s) * t
    return T


def noisy(T: np.ndarray, rng, sigma_rad: float, sigma_m: float) -> np.ndarray:
    out = T.copy()
    out[:3, :3] = rotation_from_vector(rng.normal(0.0, sigma_rad, 3)) @ T[:3, :3]
    out[:3, 3] += rng.normal(0.0, sigma_m, 3)
    return out


def test_the_spread_of_white_noise_on_a_moving_head_is_measured():
    """Known white spreads on a head turning at 18 deg/s: both estimates within 10 % (seeded,
    600 second differences x 3 axes; over 8 seeds of 200 they scattered 0.87-1.11), with the
    frame stamps jittered by +-3 ms."""
    rng = np.random.default_rng(7)
    j = JitterEstimate(window=600, min_samples=15)
    stamp = 0
    for k in range(602):
        stamp += PERIOD_NS + int(rng.integers(-3_000_000, 3_000_000))
        T = noisy(moving(k), rng, np.radians(0.5), 0.0005)
        j.add(T[:3, :3], T[:3, 3], stamp)
    assert j.samples == 600
    assert j.sigma_rad() == pytest.approx(np.radians(0.5), rel=0.1)
    assert j.sigma_m() == pytest.approx(0.0005, rel=0.1)


def test_a_sudden_turn_is_not_taken_for_noise():
    """A head still, then turning at 60 deg/s within one frame (an acceleration of 1800
    deg/s^2, a second difference of 2 deg): the median keeps the estimate at the noise's."""
    rng = np.random.default_rng(3)
    j = JitterEstimate(window=45)
    for k in range(45):
        w = (0.0, 0.0, 0.0) if k < 30 else (0.0, np.radians(60.0), 0.0)
        T = noisy(moving(k, w_rad_s=w, v_m_s=(0.0, 0.0, 0.0)), rng, np.radians(0.05), 5e-5)
        j.add(T[:3, :3], T[:3, 3], k * PERIOD_NS)
    assert j.sigma_rad() < np.radians(0.08), np.degrees(j.sigma_rad())


def test_no_estimate_before_enough_frames_and_a_reset_forgets():
    j = JitterEstimate(window=45, min_samples=15)
    for k in range(16):
        T = moving(k)
        j.add(T[:3, :3], T[:3, 3], k * PERIOD_NS)
    assert j.samples == 14 and j.sigma_rad() is None and j.sigma_m() is None
    T = moving(16)
    j.add(T[:3, :3], T[:3, 3], 16 * PERIOD_NS)
    assert j.sigma_rad() is not None
    j.reset()
    assert j.samples == 0 and j.sigma_m() is None
    with pytest.raises(ValueError, match="window"):
        JitterEstimate(window=10, min_samples=15)


def _filter_run(settings, sigma_rad, sigma_m, cov_says_rad, seed=5):
    """A still head for 4 s, then a step to 40 deg/s (frame 120); measurements with white
    noise of the given spread, each with a covariance that says ``cov_says_rad`` (and the
    same ratio in translation). Returns the filtered poses' RMS errors (m, rad) before the
    step (frames 30-119) and 0.1-0.4 s after it (frames 123-131)."""
    rng = np.random.default_rng(seed)
    f = PoseFilter(settings)
    cov_says_m = cov_says_rad * sigma_m / sigma_rad
    cov = np.diag([cov_says_rad**2] * 3 + [cov_says_m**2] * 3) / settings.cov_scale**2
    T0 = moving(0, w_rad_s=(0.0, 0.0, 0.0), v_m_s=(0.0, 0.0, 0.0))
    still, after = [], []
    for k in range(132):
        if k < 120:
            truth = T0
        else:
            truth = T0.copy()
            turn = rotation_from_vector([0.0, np.radians(40.0) * (k - 120) * PERIOD_NS * 1e-9, 0])
            truth[:3, :3] = turn @ T0[:3, :3]
        out = f.update(noisy(truth, rng, sigma_rad, sigma_m), k * PERIOD_NS, cov)
        if 30 <= k < 120:
            still.append(pose_error(out, truth))
        elif k >= 123:
            after.append(pose_error(out, truth))
    rms = lambda e: np.sqrt(np.mean(np.square(e), axis=0))  # noqa: E731
    return rms(still), rms(after)


def test_the_filter_smooths_a_noisy_sensor_its_covariance_underrates():
    """Registrations 10 times noisier than their covariance says (0.5 deg against 0.05): with
    the spread measured, the still head's filtered rotation scatters at most 0.6 times the
    raw 0.87 deg (3 axes) and at most 0.8 times as much as when the covariance is trusted
    (fails without the matching; seeds 0-4: 0.38-0.45 against 0.63-0.66 deg over 3 s)."""
    slow = SmoothingSettings(accel_sigma_rad_s2=float(np.radians(30.0)), accel_sigma_m_s2=0.03)
    raw_rad = np.sqrt(3) * np.radians(0.5)
    (_, matched), _ = _filter_run(slow, np.radians(0.5), 0.0005, np.radians(0.05))
    from dataclasses import replace

    (_, trusted), _ = _filter_run(replace(slow, adaptive_noise=False), np.radians(0.5), 0.0005,
                                  np.radians(0.05))  # fmt: skip
    assert matched < 0.6 * raw_rad, (np.degrees(matched), np.degrees(raw_rad))
    assert matched < 0.8 * trusted, (np.degrees(matched), np.degrees(trusted))


def test_the_filter_follows_a_clean_sensor_its_covariance_overrates():
    """Registrations 10 times cleaner than their covariance says (0.01 deg against 0.1), a
    turn starting at 40 deg/s: with the spread measured, 0.1-0.4 s after the start the filter
    is within 0.1 deg of the head; trusting the covariance it lags by more than 0.2 deg."""
    from dataclasses import replace

    slow = SmoothingSettings(accel_sigma_rad_s2=float(np.radians(30.0)), accel_sigma_m_s2=0.03)
    _, (_, matched) = _filter_run(slow, np.radians(0.01), 1e-5, np.radians(0.1))
    _, (_, trusted) = _filter_run(replace(slow, adaptive_noise=False), np.radians(0.01), 1e-5,
                                  np.radians(0.1))  # fmt: skip
    assert np.degrees(matched) < 0.1, np.degrees(matched)
    assert np.degrees(trusted) > 0.2, np.degrees(trusted)


def test_noise_window_below_the_estimate_minimum_is_refused():
    with pytest.raises(ValueError, match="noise_window"):
        SmoothingSettings(noise_window=10)
