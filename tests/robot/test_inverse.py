"""Tests for robot/inverse.py: the closed-form inverse, its singular poses, input validation."""

import math

import numpy as np
import pytest
from kinematics_support import (
    GENERIC_Q,
    PI,
    POS_TOL_M,
    ROT_TOL,
    UR5,
    assert_maps_back,
    pose_errors,
)

from tmsbot import robot as kin
from tmsbot.schemas.geometry import check_transform


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10"])
def test_round_trip_10000_random_configurations(model):
    rng = np.random.default_rng(2024)
    Q = rng.uniform(-PI, PI, (10_000, 6))
    T = kin.forward_batch(Q, model)
    S, valid = kin.inverse_batch(T, model)
    assert S.shape == (10_000, 8, 6) and valid.shape == (10_000, 8)
    assert np.isnan(S[~valid]).all() and not np.isnan(S[valid]).any()
    assert np.all(S[valid] > -PI) and np.all(S[valid] <= PI)
    # Every returned solution maps back to the goal.
    Tback = kin.forward_batch(np.where(valid[..., None], S, 0.0).reshape(-1, 6), model)
    Tback = Tback.reshape(-1, 8, 4, 4)[valid]
    pos, rot = pose_errors(Tback, np.broadcast_to(T[:, None], (10_000, 8, 4, 4))[valid])
    assert pos < POS_TOL_M and rot < ROT_TOL
    # The configuration that made the pose is among them (mod 2 pi). Near-singular samples lose
    # a few digits in joint space (not in pose space), hence 1e-8 rad here.
    dq = np.abs(kin.wrap_angle(S - Q[:, None, :])).max(axis=2)
    assert np.nanmin(dq, axis=1).max() < 1e-8
    # The scalar path gives the same set.
    for i in range(0, 10_000, 250):
        single = kin.inverse(T[i], model)
        assert len(single) == valid[i].sum()
        np.testing.assert_allclose(np.sort(single, 0), np.sort(S[i][valid[i]], 0), atol=1e-12)


def test_generic_pose_has_eight_distinct_solutions():
    q = GENERIC_Q
    T = kin.forward(q)
    Q = kin.inverse(T)
    assert Q.shape == (8, 6)
    assert_maps_back(Q, T)
    gaps = [np.abs(kin.wrap_angle(Q[i] - Q[j])).max() for i in range(8) for j in range(i)]
    assert min(gaps) > 0.1
    S, valid = kin.inverse_batch(T[None])
    assert valid.all()
    np.testing.assert_allclose(np.sort(S[0], 0), np.sort(Q, 0), atol=1e-12)
    # Slot 4 * shoulder + 2 * wrist + elbow: elbow pairs share q1, q5, q6 and flip q3.
    np.testing.assert_allclose(S[0, 0::2, [0, 4, 5]], S[0, 1::2, [0, 4, 5]], atol=0)
    np.testing.assert_allclose(S[0, 0::2, 2], -S[0, 1::2, 2], atol=0)


def test_inverse_with_tool_offset_solves_for_the_tool_pose():
    T_flange_tool = np.eye(4)
    T_flange_tool[:3, 3] = (0.0, 0.03, 0.12)
    q = np.array([-0.8, -1.9, -1.3, 0.5, -0.9, 2.2])
    T_base_tool = kin.forward(q, "ur5", T_flange_tool)
    Q = kin.inverse(T_base_tool, "ur5", T_flange_tool=T_flange_tool)
    assert len(Q) == 8
    assert_maps_back(Q, T_base_tool, T_flange_tool=T_flange_tool)
    S, valid = kin.inverse_batch(T_base_tool[None], "ur5", T_flange_tool=T_flange_tool)
    assert valid.sum() == 8
    best = kin.nearest(T_base_tool, q, T_flange_tool=T_flange_tool)
    np.testing.assert_allclose(best, q, atol=1e-10)


@pytest.mark.parametrize("q5", [0.0, PI, -PI, 1e-11, 3e-10, 1e-9])
def test_wrist_singularity_is_well_defined(q5):
    q = np.array([0.2, -1.0, 1.2, -0.5, q5, 0.7])
    T = kin.forward(q)
    Q = kin.inverse(T, q6_ref=0.7)
    assert 1 <= len(Q) <= 8
    assert_maps_back(Q, T)
    if abs(math.sin(q5)) < kin.WRIST_SINGULAR_TOL:
        # Joints 4 and 6 are parallel on this shoulder branch: one wrist branch (two elbows),
        # q6 is the reference. The other shoulder branch is not singular.
        singular = np.abs(np.sin(Q[:, 4])) < kin.WRIST_SINGULAR_TOL
        assert 1 <= singular.sum() <= 2
        np.testing.assert_allclose(Q[singular, 5], 0.7, atol=1e-15)
        Q2 = kin.inverse(T, q6_ref=-2.0)
        assert len(Q2) == len(Q)
        np.testing.assert_allclose(Q2[singular, 5], -2.0, atol=1e-15)
        assert_maps_back(Q2, T)
    S, valid = kin.inverse_batch(T[None], q6_ref=0.7)
    assert valid.sum() >= len(Q)
    Tb = kin.forward_batch(S[0][valid[0]])
    assert max(pose_errors(Tb, np.broadcast_to(T, Tb.shape))) < POS_TOL_M
    # Standing still at a singular pose: nearest keeps the current configuration. Just off the
    # singularity q4 and q6 are conditioned ~1/sin(q5) in joint space (not in pose space).
    np.testing.assert_allclose(kin.nearest(T, q), q, atol=1e-6)


def test_shoulder_singularity_merges_the_shoulder_branches():
    # Wrist point (frame-5 origin) in the plane of joints 1 and 2: a2 c2 + a3 c23 + d5 s234 = 0.
    u = UR5
    q2, q3 = -PI / 2 + 0.1, -0.1
    q234 = math.asin(-(u["a2"] * math.cos(q2) + u["a3"] * math.cos(q2 + q3)) / u["d5"])
    q = np.array([0.5, q2, q3, q234 - q2 - q3, 0.8, -0.3])
    T = kin.forward(q)
    p5 = T[:3, 3] - u["d6"] * T[:3, 2]
    assert math.hypot(p5[0], p5[1]) == pytest.approx(u["d4"], abs=1e-12)
    Q = kin.inverse(T)
    assert 1 <= len(Q) <= 4  # the two q1 branches are one
    assert_maps_back(Q, T)
    np.testing.assert_allclose(kin.nearest(T, q), q, atol=1e-6)
    S, valid = kin.inverse_batch(T[None])
    np.testing.assert_allclose(S[0, :4][valid[0, :4]], S[0, 4:][valid[0, 4:]], atol=1e-12)


def test_elbow_singularity_arm_stretched():
    q = np.array([0.3, -0.6, 0.0, 0.9, 1.3, -1.0])
    T = kin.forward(q)
    Q = kin.inverse(T)
    assert len(Q) < 8  # the elbow pair of this branch is one solution where the arm is straight
    assert np.sum(np.abs(Q[:, 2]) < 1e-9) == 1
    assert_maps_back(Q, T)
    np.testing.assert_allclose(kin.nearest(T, q), q, atol=1e-6)


def test_unreachable_pose_gives_no_solution():
    T = np.eye(4)
    T[:3, 3] = (2.0, 0.0, 0.3)  # 2 m away: UR5 reach is about 0.95 m
    assert kin.inverse(T).shape == (0, 6)
    assert kin.nearest(T, np.zeros(6)) is None
    S, valid = kin.inverse_batch(np.stack([T, kin.forward(np.ones(6))]))
    assert not valid[0].any() and np.isnan(S[0]).all()
    assert valid[1].any()
    q, found = kin.nearest_batch(np.stack([T, kin.forward(np.ones(6))]), np.ones(6))
    assert found.tolist() == [False, True]
    assert np.isnan(q[0]).all()
    np.testing.assert_allclose(q[1], np.ones(6), atol=1e-9)
    # A wrist point inside the shoulder cylinder (r < d4) is unreachable too: flange pointing
    # up on the base axis puts the wrist point at r = 0.
    T = np.eye(4)
    T[:3, 3] = (0.0, 0.0, 0.4)
    assert kin.inverse(T).shape == (0, 6)


def test_check_transform_rejects_bad_input():
    T = kin.forward(np.ones(6))
    np.testing.assert_array_equal(check_transform(T), T)
    with pytest.raises(ValueError, match=r"T_base_flange must be \(4, 4\), got \(3, 4\)"):
        kin.inverse(T[:3])
    bad = T.copy()
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"T_base_flange must be finite, got nan at \[1, 3\]"):
        kin.inverse(bad)
    bad = T.copy()
    bad[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"must be finite, got inf at \[0, 0\]"):
        kin.nearest(bad, np.zeros(6))
    bad = T.copy()
    bad[:3, :3] *= 1.01
    with pytest.raises(ValueError, match=r"T_base_flange rotation is not orthonormal"):
        kin.inverse(bad)
    bad = T.copy()
    bad[:3, 0] *= -1.0
    with pytest.raises(ValueError, match="rotation is a reflection"):
        kin.inverse(bad)
    bad = T.copy()
    bad[3] = (0, 0, 1, 1)
    with pytest.raises(ValueError, match=r"last row must be \[0, 0, 0, 1\]"):
        kin.inverse(bad)
    with pytest.raises(ValueError, match="T_flange_tool rotation is not orthonormal"):
        kin.inverse(T, T_flange_tool=np.diag([2.0, 1, 1, 1]))


def test_batch_validation_names_the_bad_index():
    T = kin.forward_batch(np.random.default_rng(3).uniform(-PI, PI, (5, 6)))
    T[3, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"T_base_flange\[3\] must be finite"):
        kin.inverse_batch(T)
    T[3, 2, 1] = 0.0
    with pytest.raises(ValueError, match=r"T_base_flange\[3\] rotation is not orthonormal"):
        kin.inverse_batch(T)
    with pytest.raises(ValueError, match=r"T_base_flange must be \(n, 4, 4\), got \(4, 4\)"):
        kin.inverse_batch(T[0])
