"""Tests of schemas/tracking.py: head poses, goals, targets, calibration results, truth."""

import numpy as np
import pytest
from pydantic import ValidationError

from tmsbot.schemas.base import Header
from tmsbot.schemas.geometry import Pose
from tmsbot.schemas.tracking import (
    CalibrationResult,
    CoilGoal,
    HeadPose,
    ResidualStats,
    SimTruth,
    Target,
)

H = Header(stamp_ns=10, seq=1, frame_id="cam", source_stamp_ns=10)
IDENTITY = Pose.from_matrix(np.eye(4))


def test_head_pose_requires_pose_when_tracking():
    lost = HeadPose(header=H, state="LOST", reason="no head")
    assert HeadPose.from_json(lost.to_json()) == lost
    tracking = HeadPose(
        header=H, state="TRACKING", T_cam_head=IDENTITY, fitness=0.9, inlier_rmse_m=0.001
    )
    assert HeadPose.from_json(tracking.to_json()) == tracking
    with pytest.raises(ValidationError, match="T_cam_head is required"):
        HeadPose(header=H, state="TRACKING")
    with pytest.raises(ValidationError, match="state"):
        HeadPose(header=H, state="MAYBE")
    with pytest.raises(ValidationError, match="fitness"):
        HeadPose(header=H, state="LOST", fitness=-1)


def test_goal_and_target_round_trip():
    goal = CoilGoal(header=H, T_base_coil=IDENTITY, T_flange_coil=IDENTITY, mode="approach")
    assert CoilGoal.from_json(goal.to_json()) == goal
    target = Target(header=H, T_head_coil=IDENTITY, name="c3")
    assert Target.from_json(target.to_json()) == target
    with pytest.raises(ValidationError, match="mode"):
        CoilGoal(header=H, T_base_coil=IDENTITY, T_flange_coil=IDENTITY, mode="dance")


def test_calibration_result_round_trip():
    stats = ResidualStats(n=10, rms_mm=0.5, max_mm=1.0, rms_deg=0.05, max_deg=0.1)
    result = CalibrationResult(
        header=H,
        created_iso="2026-12-13T00:00:00Z",
        robot_id="sim-ur5",
        camera_id="sim-kinect",
        T_base_cam=IDENTITY,
        T_flange_marker=IDENTITY,
        sigma_T_base_cam=(0.1, 0.1, 0.1, 0.01, 0.01, 0.01),
        sigma_T_flange_marker=(0.1,) * 6,
        train=stats,
        test=stats,
        rss=1e-6,
        n_poses=50,
    )
    assert CalibrationResult.from_json(result.to_json()) == result
    with pytest.raises(ValidationError, match="rms_mm"):
        ResidualStats(n=1, rms_mm=float("nan"), max_mm=0, rms_deg=0, max_deg=0)


def test_sim_truth_round_trip():
    truth = SimTruth(
        header=H,
        T_base_head=IDENTITY,
        T_base_cam=IDENTITY,
        T_base_flange=IDENTITY,
        T_base_coil=IDENTITY,
        T_cam_head=IDENTITY,
        coil_error_mm=0.4,
        coil_error_deg=0.1,
        coil_clearance_mm=3.0,
    )
    assert SimTruth.from_json(truth.to_json()) == truth


@pytest.mark.parametrize("x_m", [1e308, -1e308, 6.0])
def test_poses_outside_the_workspace_are_refused(x_m):
    """A goal 1e308 m (or 6 m) away is finite but no place for a coil: refused at decode."""
    good = CoilGoal(header=H, T_base_coil=IDENTITY, T_flange_coil=IDENTITY).to_json()
    bad = good.replace(b'"position_m":[0.0', f'"position_m":[{x_m!r}'.encode(), 1)
    assert bad != good
    with pytest.raises(ValidationError, match="T_base_coil.position_m"):
        CoilGoal.from_json(bad)


def test_head_pose_figures_are_plausible():
    for field, value in (("fitness", 1.5), ("inlier_rmse_m", 6.0), ("n_points", 10**9)):
        with pytest.raises(ValidationError, match=field):
            HeadPose(header=H, state="LOST", **{field: value})


def test_head_pose_velocity_is_six_finite_plausible_numbers():
    pose = Pose.from_matrix(np.eye(4))
    ok = HeadPose(header=H, state="TRACKING", T_cam_head=pose, velocity_cam=(0.1, 0, 0, 0.01, 0, 0))
    assert HeadPose.from_json(ok.to_json()).velocity_cam == ok.velocity_cam
    for bad in ((25.0, 0, 0, 0, 0, 0), (0, 0, 0, 0, 0, 6.0), (0, 0, 0), (float("nan"),) * 6):
        with pytest.raises(ValidationError, match="velocity_cam"):
            HeadPose(header=H, state="TRACKING", T_cam_head=pose, velocity_cam=bad)
