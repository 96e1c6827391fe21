"""The coil's error relative to the phantom head from joint logs (evaluation/evaluate.py)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from phantom_scenario import T_FLANGE_COIL, calibration, session

from tmsbot.services.evaluation.evaluate import (
    JointLog,
    RobotsCalibration,
    coil_figures,
    head_poses,
    head_tracker_figures,
)


def test_the_offset_at_rest_and_the_lag_in_motion_are_measured():
    phantom, coil, window = session(lag_s=0.04, offset_mm=0.5)
    fig = coil_figures(phantom, coil, calibration(), window)
    # At rest only the offset remains: 0.5 mm, no rotation.
    assert_allclose(fig["at_rest"]["position"]["rms_mm"], 0.5, atol=0.01)
    # (the 40 ms after the swing stops abruptly the coil still catches up: p95, not max)
    assert fig["at_rest"]["orientation"]["p95_deg"] < 0.05
    # Moving, the coil 40 ms behind a 12 deg, 0.25 Hz swing adds up to 0.76 deg.
    assert fig["moving"]["n"] > 0.4 * fig["n"]
    assert_allclose(
        fig["moving"]["orientation"]["max_deg"], 12 * 2 * np.pi * 0.25 * 0.04, rtol=0.05
    )
    assert fig["lag_ms"] == pytest.approx(40.0, abs=2.0)
    # Without a calibration covariance nor stamp uncertainty nothing is predicted.
    none = coil_figures(phantom, coil, calibration(), window, stamp_sigma_ms=0.0)
    assert none["predicted_sigma"]["all"]["rms_mm"] == 0.0


def test_the_predicted_uncertainty_matches_monte_carlo_of_the_calibration():
    """The propagated 1-sigma of the RMS figures against the spread of the figures over
    calibrations drawn from the covariance (seeded): within 35 % (40 draws)."""
    rng = np.random.default_rng(5)
    sd = np.array([2e-4] * 3 + [3e-4] * 3 + [3e-4] * 3 + [2e-4] * 3)  # rad, m
    cov = np.diag(sd**2)
    phantom, coil, window = session(lag_s=0.02, offset_mm=1.0, duration_s=8.0)
    cal = calibration(cov)
    fig = coil_figures(phantom, coil, cal, window, stamp_sigma_ms=0.0)
    draws = []
    for _ in range(40):
        c = cal.perturbed(rng.normal(0.0, sd))
        f = coil_figures(phantom, coil, c, window, stamp_sigma_ms=0.0, propagate=False)
        draws.append((f["position"]["rms_mm"], f["orientation"]["rms_deg"]))
    spread = np.std(np.asarray(draws), axis=0)
    predicted = fig["predicted_sigma"]["all"]
    assert_allclose([predicted["rms_mm"], predicted["rms_deg"]], spread, rtol=0.35)


def test_the_tracker_is_judged_against_the_phantoms_kinematics():
    from scipy.spatial.transform import Rotation

    from tmsbot.schemas.geometry import invert, make_transform

    phantom, _, _ = session(duration_s=8.0)
    cal = calibration()
    T_base_cam = make_transform(Rotation.from_rotvec([2.0, 0.3, -0.4]).as_matrix(), [0.2, 1.0, 0.7])
    t = phantom.stamp_ns[::15]
    H = head_poses(phantom.q[::15], cal)
    X = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix(), [0.01, 0.0, -0.02])
    rng = np.random.default_rng(2)
    jitter = np.stack([make_transform(np.eye(3), rng.normal(0, 0.2e-3, 3)) for _ in t])
    T_cam_track = invert(T_base_cam) @ H @ X @ jitter  # the tracker's own head frame, noisy
    fig = head_tracker_figures(phantom, cal, T_base_cam, t, T_cam_track, np.zeros(t.size, int))
    assert fig["n"] == t.size
    # 0.2 mm per axis: about 0.35 mm RMS, whatever frame the tracker keeps.
    assert_allclose(fig["fitted_offset"]["position"]["rms_mm"], 0.2 * np.sqrt(3), rtol=0.2)
    assert fig["fitted_offset"]["orientation"]["rms_deg"] < 1e-6


def test_bad_input_is_refused_with_its_shape():
    with pytest.raises(ValueError, match=r"\(n,\) stamps and \(n, 6\) joints"):
        JointLog(np.arange(3), np.zeros((3, 5)))
    with pytest.raises(ValueError, match="increasing stamps"):
        JointLog(np.array([2, 1]), np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"covariance must be a finite \(12, 12\)"):
        RobotsCalibration("ur5", "ur5", T_FLANGE_COIL, np.eye(4), np.eye(4), np.eye(4), np.eye(6))
    phantom, coil, (lo, hi) = session(duration_s=4.0)
    with pytest.raises(ValueError, match="nothing to evaluate"):
        coil_figures(phantom, coil, calibration(), (hi + 10**9, hi + 2 * 10**9))
