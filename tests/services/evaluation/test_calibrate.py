"""Robot-to-robot calibration from touches (services/evaluation/calibrate.py), on touch sessions
of the simulated rig with seeded noise (sim/phantom_touch.py)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from tmsbot.schemas.geometry import pose_error
from tmsbot.services.evaluation.calibrate import DegeneratePosesError, solve_touches

touch = pytest.importorskip("tmsbot.sim.phantom_touch")


@pytest.fixture(scope="module")
def sessions():
    return {seed: touch.touch_session(seed=seed) for seed in (1, 2, 3)}


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_base_and_mount_are_recovered_from_twelve_poses(sessions, seed):
    s = sessions[seed]
    assert len(s["poses"]) == 12
    sol = solve_touches(s)
    X = np.asarray(s["truth"]["T_base_phantombase"])
    Y = np.asarray(s["truth"]["T_flange_head"])
    for est, true in ((sol.calibration.T_base_phantombase, X), (sol.calibration.T_flange_head, Y)):
        d_m, a_rad = pose_error(est, true)
        assert d_m * 1e3 < 1.0 and np.degrees(a_rad) < 0.2, (d_m * 1e3, np.degrees(a_rad))
    # The residuals are the touches' own noise (0.1 mm per axis: ~0.17 mm in 3D).
    assert 0.1 < sol.summary()["residual_rms_mm"] < 0.25
    # The predicted 1-sigma is of the size of the errors (seeds 1-5: errors 0.1-0.5 mm at
    # the base's origin, predicted 0.42 mm).
    base_sigma_mm = sol.sigma_base_deg_mm[1]
    d_m, _ = pose_error(sol.calibration.T_base_phantombase, X)
    assert d_m * 1e3 < 3.0 * base_sigma_mm
    assert sol.calibration.covariance.shape == (12, 12)
    assert np.all(np.linalg.eigvalsh(sol.calibration.covariance) > 0)


def test_too_few_poses_are_refused(sessions):
    s = copy.deepcopy(sessions[1])
    s["poses"] = s["poses"][:2]
    with pytest.raises(DegeneratePosesError, match="2 phantom pose.*at least 3"):
        solve_touches(s)


def test_poses_turned_about_one_axis_are_refused():
    s = touch.touch_session(seed=4, turns_deg=[(0, 0, a) for a in (0, 10, -10, 20, -20, 5)])
    with pytest.raises(DegeneratePosesError, match="about one axis"):
        solve_touches(s)


def test_poses_without_turns_are_refused():
    s = touch.touch_session(seed=4, turns_deg=[(0, 0, 0)] * 5)
    with pytest.raises(DegeneratePosesError, match="less than 3 deg"):
        solve_touches(s)


def test_a_pose_with_two_points_is_refused(sessions):
    s = copy.deepcopy(sessions[1])
    s["poses"][3]["touches"] = s["poses"][3]["touches"][:2]
    with pytest.raises(DegeneratePosesError, match="pose 3: 2 distinct point"):
        solve_touches(s)


def test_a_malformed_session_is_refused(sessions):
    with pytest.raises(ValueError, match="format must be"):
        solve_touches({"format": "other"})
    s = copy.deepcopy(sessions[1])
    s["poses"][0]["touches"][0]["point"] = "nowhere"
    with pytest.raises(ValueError, match="unknown point 'nowhere'"):
        solve_touches(s)
