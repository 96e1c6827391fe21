"""Tests for services/head_tracker/smooth.py (the constant-velocity pose filter) and the
registration covariance it is fed (register.Registration.cov_head)."""

import numpy as np
import pytest

from tmsbot.schemas.geometry import pose_error, rotation_from_vector
from tmsbot.services.head_tracker.smooth import PoseFilter, SmoothingSettings
from tmsbot.services.head_tracker.tracker import HeadTracker
from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import DepthRenderer, Intrinsics, KinectNoise

PERIOD_NS = 33_333_333
R_CAM_FACING = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def pose(k: int, w_rad_s=(0.0, 0.4, 0.1), v_m_s=(0.01, -0.02, 0.005)) -> np.ndarray:
    """T_cam_head of a head turning and moving at a constant rate, frame k (30 Hz)."""
    t = k * PERIOD_NS * 1e-9
    T = np.eye(4)
    T[:3, :3] = rotation_from_vector(np.asarray(w_rad_s) * t) @ R_CAM_FACING
    T[:3, 3] = np.array([0.02, -0.03, 1.0]) + np.asarray(v_m_s) * t
    return T


def test_constant_velocity_motion_is_followed_without_lag():
    """Exact measurements of constant-rate motion: after a few frames the filter reports them
    (no steady-state lag; 23 deg/s and 23 mm/s here)."""
    f = PoseFilter()
    for k in range(60):
        out = f.update(pose(k), k * PERIOD_NS)
    d_m, a_rad = pose_error(out, pose(59))
    assert d_m < 1e-6 and a_rad < 1e-6, (d_m, a_rad)
    np.testing.assert_allclose(f.velocity[:3], [0.0, 0.4, 0.1], atol=1e-4)
    np.testing.assert_allclose(f.velocity[3:], [0.01, -0.02, 0.005], atol=1e-5)
    pred = f.predict(60 * PERIOD_NS)
    d_m, a_rad = pose_error(pred, pose(60))
    assert d_m < 1e-6 and a_rad < 1e-6, (d_m, a_rad)


def test_noise_on_a_still_head_is_reduced():
    """White noise of the stated spread on a still head, and accelerations stated small (a
    tracking index sigma_a dt^2 / sigma_meas of ~0.07, whose steady-state alpha-beta gains
    scatter the output ~0.5 times the input): the filtered poses scatter at most 0.6 times as
    much (seeded). The defaults' index is ~1.5, where the gain is smaller."""
    rng = np.random.default_rng(4)
    s = SmoothingSettings(accel_sigma_rad_s2=float(np.radians(10.0)), accel_sigma_m_s2=0.01)
    f = PoseFilter(s)
    raw, filt = [], []
    for k in range(150):
        T = pose(0)
        T[:3, :3] = rotation_from_vector(rng.normal(0.0, s.meas_sigma_rad, 3)) @ T[:3, :3]
        T[:3, 3] += rng.normal(0.0, s.meas_sigma_m, 3)
        out = f.update(T, k * PERIOD_NS)
        if k >= 30:
            raw.append(pose_error(T, pose(0)))
            filt.append(pose_error(out, pose(0)))
    raw, filt = np.sqrt(np.mean(np.square(raw), axis=0)), np.sqrt(np.mean(np.square(filt), axis=0))
    assert np.all(filt < 0.6 * raw), (filt, raw)


def test_a_covariance_says_which_directions_to_trust():
    """A measurement that is off along one axis only, with a large variance on that axis and a
    tiny one elsewhere, barely moves the pose along that axis."""
    f = PoseFilter()
    for k in range(10):
        f.update(pose(0), k * PERIOD_NS)
    T = pose(0)
    T[:3, 3] += [0.0, 0.0, 0.002]  # 2 mm off along the camera's z
    R = R_CAM_FACING  # H_track axes -> camera: a camera-z variance is a head-axis one
    cov_cam = np.diag([1e-10] * 3 + [1e-10, 1e-10, 1e-4])
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R.T
    out = f.update(T, 10 * PERIOD_NS, A @ cov_cam @ A.T / f.s.cov_scale**2)
    assert abs(out[2, 3] - pose(0)[2, 3]) < 1e-4
    # The same offset with a small variance there is taken.
    f2 = PoseFilter()
    for k in range(10):
        f2.update(pose(0), k * PERIOD_NS)
    out2 = f2.update(T, 10 * PERIOD_NS, np.eye(6) * 1e-12)
    assert abs(out2[2, 3] - T[2, 3]) < 2e-4


def test_a_gap_restarts_at_the_measurement_and_disabled_passes_through():
    f = PoseFilter()
    f.update(pose(0), 0)
    f.update(pose(1), PERIOD_NS)
    assert f.predict(PERIOD_NS + 3_000_000_000) is None  # past max_gap_s
    T = pose(100)
    np.testing.assert_array_equal(f.update(T, PERIOD_NS + 3_000_000_000), T)
    off = PoseFilter(SmoothingSettings(enabled=False))
    T2 = pose(3)
    off.update(pose(0), 0)
    np.testing.assert_array_equal(off.update(T2, PERIOD_NS), T2)


def test_rejects_non_positive_settings():
    with pytest.raises(ValueError, match="must be > 0"):
        SmoothingSettings(cov_scale=0.0)
    with pytest.raises(ValueError, match="must be > 0"):
        SmoothingSettings(meas_sigma_m=-1.0)


def test_projective_registration_reports_a_covariance():
    """The projective back end's covariance is symmetric positive definite, with sub-mm and
    sub-degree standard deviations on a Kinect-like still head."""
    V, F = head_mesh()
    r = DepthRenderer(Intrinsics(), KinectNoise(), seed=2)
    r.add_mesh("head", V, F)
    T0 = np.eye(4)
    T0[:3, :3] = R_CAM_FACING
    T0[:3, 3] = [0.02, -0.03, 1.0]
    r.set_pose("head", T0)
    tracker = HeadTracker(Intrinsics())
    for k in range(10):
        tracker.update(r.render(np.eye(4), with_truth=False).depth_mm, k * PERIOD_NS)
    depth = r.render(np.eye(4), with_truth=False).depth_mm
    c = tracker._last[1][:3, 3]
    p = tracker._cloud_near(depth, c, tracker.reference.radius_m + tracker.s.crop_margin_m)
    reg = tracker._registrar.register(p, tracker._last[1])
    cov = reg.cov_head
    assert cov.shape == (6, 6)
    np.testing.assert_allclose(cov, cov.T, rtol=1e-9, atol=1e-18)
    sd = np.sqrt(np.linalg.eigvalsh(cov))
    assert np.all(sd > 0) and np.sqrt(cov[0, 0]) < np.radians(1) and np.sqrt(cov[3, 3]) < 1e-3


def test_the_tracker_reports_its_filtered_velocity_with_each_tracked_pose():
    """A rendered head moving at 30 mm/s along the camera's x and turning at 10 deg/s about the
    camera's y: after 2 s the TrackResult's velocity_cam turns at the true rate within 2 deg/s,
    and moves as its poses do (their difference over the last 0.33 s) within 3 mm/s; a
    tracker without the filter reports none."""
    from dataclasses import replace

    from tmsbot.services.head_tracker.tracker import TRACKING, TrackerSettings

    V, F = head_mesh()
    for enabled in (True, False):
        r = DepthRenderer(Intrinsics(), KinectNoise(), seed=3)
        r.add_mesh("head", V, F)
        s = TrackerSettings()
        s = replace(s, smoothing=replace(s.smoothing, enabled=enabled))
        tracker = HeadTracker(Intrinsics(), s)
        w = np.radians(10.0)
        origins = []
        for k in range(75):
            t_s = max(0, k - 10) * PERIOD_NS * 1e-9
            T = np.eye(4)
            T[:3, :3] = rotation_from_vector([0.0, w * t_s, 0.0]) @ R_CAM_FACING
            T[:3, 3] = [0.02 + 0.03 * t_s, -0.03, 1.0]
            r.set_pose("head", T)
            res = tracker.update(r.render(np.eye(4), with_truth=False).depth_mm, k * PERIOD_NS)
            tracker.fuse_pending()
            origins.append(None if res.T_cam_head is None else res.T_cam_head[:3, 3])
        assert res.state == TRACKING
        if not enabled:
            assert res.velocity_cam is None
            continue
        v = res.velocity_cam
        np.testing.assert_allclose(v[:3], [0.0, w, 0.0], atol=np.radians(2.0))
        moved = (origins[-1] - origins[-11]) / (10 * PERIOD_NS * 1e-9)
        np.testing.assert_allclose(v[3:], moved, atol=0.003)
