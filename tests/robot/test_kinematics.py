"""Tests for tmsbot.robot: DH tables, forward, closed-form inverse, nearest."""

import math
import pathlib

import numpy as np
import pytest

from tmsbot import robot as kin
from tmsbot.schemas.geometry import check_transform

PI = math.pi
UR5 = dict(d1=0.089159, a2=-0.425, a3=-0.39225, d4=0.10915, d5=0.09465, d6=0.0823)
POS_TOL_M = 1e-9
ROT_TOL = 1e-9  # max |R_a - R_b| element-wise, ~ the rotation angle (rad) between them


def dh_product(q, model):
    """Independent forward: the textbook product of standard DH matrices."""
    m = kin.MODELS[model]
    T = np.eye(4)
    for th, d, a, al in zip(q, m.d, m.a, m.alpha, strict=True):
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        A = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ A
    return T


def pose_errors(Ta, Tb):
    """(position error m, rotation error) of stacked transforms, worst case."""
    pos = np.abs(Ta[..., :3, 3] - Tb[..., :3, 3]).max()
    rot = np.abs(Ta[..., :3, :3] - Tb[..., :3, :3]).max()
    return pos, rot


def assert_maps_back(Q, T, model="ur5", T_flange_tool=None):
    assert Q.ndim == 2 and Q.shape[1] == 6
    for q in Q:
        pos, rot = pose_errors(kin.forward(q, model, T_flange_tool), T)
        assert pos < POS_TOL_M and rot < ROT_TOL, (q, pos, rot)
        assert np.all(q > -PI) and np.all(q <= PI)


# --------------------------------------------------------------------------- models


def test_ur5_dh_table_is_the_published_one():
    m = kin.MODELS["ur5"]
    np.testing.assert_array_equal(m.d, [UR5["d1"], 0, 0, UR5["d4"], UR5["d5"], UR5["d6"]])
    np.testing.assert_array_equal(m.a, [0, UR5["a2"], UR5["a3"], 0, 0, 0])
    np.testing.assert_allclose(m.alpha, [PI / 2, 0, 0, PI / 2, -PI / 2, 0], atol=0)
    assert m.joint_limits_rad.shape == (6, 2)
    np.testing.assert_array_equal(kin.MODELS["ur3"].a[1:3], [-0.24365, -0.21325])
    np.testing.assert_array_equal(
        kin.MODELS["ur10"].d[[0, 3, 4, 5]], [0.1273, 0.163941, 0.1157, 0.0922]
    )


def test_unknown_model_lists_known_ones():
    with pytest.raises(ValueError, match=r"unknown robot model 'ur7'; known: ur10, ur3, ur5"):
        kin.forward(np.zeros(6), "ur7")
    assert kin.get_model("UR5") is kin.MODELS["ur5"]


def test_model_must_have_ur_structure():
    m = kin.MODELS["ur5"]
    with pytest.raises(ValueError, match="not of the UR structure"):
        kin.RobotModel("bad", m.d, m.a, [0, 0, 0, 0, 0, 0], m.joint_limits_rad)
    with pytest.raises(ValueError, match=r"joint_limits_rad must be \(6, 2\), got \(6,\)"):
        kin.RobotModel("bad", m.d, m.a, m.alpha, np.zeros(6))


# --------------------------------------------------------------------------- forward


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10"])
def test_forward_at_zero_is_the_dh_table_by_hand(model):
    m = kin.MODELS[model]
    d1, a2, a3, d4, d5, d6 = m.d[0], m.a[1], m.a[2], m.d[3], m.d[4], m.d[5]
    T = kin.forward(np.zeros(6), model)
    # Arm stretched along base -x, flange pointing along base -y.
    np.testing.assert_allclose(T[:3, 3], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-15)
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)


def test_forward_known_ur5_configurations():
    u = UR5
    # Upright: q2 = -pi/2, q4 = -pi/2; the flange is d1 - a2 - a3 + d5 high, facing -y.
    T = kin.forward([0, -PI / 2, 0, -PI / 2, 0, 0])
    np.testing.assert_allclose(
        T[:3, 3], [0, -(u["d4"] + u["d6"]), u["d1"] - u["a2"] - u["a3"] + u["d5"]], atol=1e-15
    )
    assert T[2, 3] == pytest.approx(1.001059, abs=1e-12)
    np.testing.assert_allclose(T[:3, :3], [[-1, 0, 0], [0, 0, -1], [0, -1, 0]], atol=1e-15)
    # Base turned by +90 deg: the zero pose rotated about z.
    T = kin.forward([PI / 2, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(
        T[:3, 3], [u["d4"] + u["d6"], u["a2"] + u["a3"], u["d1"] - u["d5"]], atol=1e-15
    )
    # Wrist 2 at +90 deg: the flange turns to face -x, d6 further out along -x.
    T = kin.forward([0, 0, 0, 0, PI / 2, 0])
    np.testing.assert_allclose(
        T[:3, 3], [u["a2"] + u["a3"] - u["d6"], -u["d4"], u["d1"] - u["d5"]], atol=1e-15
    )
    np.testing.assert_allclose(T[:3, 2], [-1, 0, 0], atol=1e-15)


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10"])
def test_forward_matches_textbook_dh_product(model):
    Q = np.random.default_rng(1).uniform(-2 * PI, 2 * PI, (200, 6))
    Tb = kin.forward_batch(Q, model)
    for q, T in zip(Q, Tb, strict=True):
        np.testing.assert_allclose(T, dh_product(q, model), atol=1e-14)
        np.testing.assert_allclose(kin.forward(q, model), T, atol=1e-15)


def test_forward_with_tool_offset():
    T_flange_tool = np.eye(4)
    T_flange_tool[:3, 3] = (0.01, -0.02, 0.15)
    T_flange_tool[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    q = np.array([0.3, -1.1, 1.4, -0.7, 1.2, 0.4])
    T = kin.forward(q, "ur5", T_flange_tool)
    np.testing.assert_allclose(T, kin.forward(q) @ T_flange_tool, atol=1e-15)
    Tb = kin.forward_batch(q[None], "ur5", T_flange_tool)
    np.testing.assert_allclose(Tb[0], T, atol=1e-15)


def test_forward_rejects_bad_joints():
    with pytest.raises(ValueError, match=r"q must be \(6,\), got \(5,\)"):
        kin.forward(np.zeros(5))
    with pytest.raises(ValueError, match="q must be finite"):
        kin.forward([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match=r"Q must be \(n, 6\), got \(6,\)"):
        kin.forward_batch(np.zeros(6))


# --------------------------------------------------------------------------- inverse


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


GENERIC_Q = np.array([0.9, -1.68, -1.53, 1.65, -1.4, -0.6])  # flange down, in front of the base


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


# --------------------------------------------------------------------------- validation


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


def test_wrap_angle_range():
    w = kin.wrap_angle(np.array([PI, -PI, 3 * PI, -3 * PI, 0.0, -1e-20, 7.0, -7.0]))
    np.testing.assert_allclose(w, [PI, PI, PI, PI, 0.0, -1e-20, 7.0 - 2 * PI, 2 * PI - 7.0])
    assert np.all(w > -PI) and np.all(w <= PI)


# --------------------------------------------------------------------------- nearest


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


# --------------------------------------------------------------------------- URDF frames


def _ur5_urdf() -> pathlib.Path:
    """The UR5 URDF of example-robot-data, found as the simulator finds it (a hard dependency:
    a missing file is a failure, not a skip)."""
    from tmsbot.robot.description import ur_description_dir

    path = ur_description_dir() / "urdf" / "ur5_robot.urdf"
    assert path.exists(), f"example-robot-data UR5 URDF not found at {path}"
    return path


def test_urdf_frames_match_the_documented_constants():
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        flags = pb.URDF_IGNORE_VISUAL_SHAPES | pb.URDF_IGNORE_COLLISION_SHAPES
        body = pb.loadURDF(str(_ur5_urdf()), useFixedBase=True, flags=flags, physicsClientId=cid)
        links = {}
        movable = []
        for j in range(pb.getNumJoints(body, physicsClientId=cid)):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            links[info[12].decode()] = j
            if info[2] != pb.JOINT_FIXED:
                movable.append(j)
        assert len(movable) == 6
        for q in np.random.default_rng(7).uniform(-PI, PI, (20, 6)):
            for j, v in zip(movable, q, strict=True):
                pb.resetJointState(body, j, v, physicsClientId=cid)
            st = pb.getLinkState(
                body, links["tool0"], computeForwardKinematics=True, physicsClientId=cid
            )
            T_urdfbase_tool0 = np.eye(4)
            T_urdfbase_tool0[:3, :3] = np.reshape(pb.getMatrixFromQuaternion(st[5]), (3, 3))
            T_urdfbase_tool0[:3, 3] = st[4]
            expected = kin.T_urdfbase_dhbase @ kin.forward(q) @ kin.T_dhflange_tool0
            # PyBullet's link states carry ~1e-7 of single-precision noise.
            np.testing.assert_allclose(T_urdfbase_tool0, expected, atol=1e-6)
    finally:
        pb.disconnect(cid)


def test_joint_frames_end_at_the_flange():
    rng = np.random.default_rng(7)
    for model in ("ur3", "ur5", "ur10"):
        for q in rng.uniform(-np.pi, np.pi, (20, 6)):
            F = kin.joint_frames(q, model)
            assert F.shape == (7, 4, 4)
            np.testing.assert_allclose(F[0], np.eye(4))
            np.testing.assert_allclose(F[6], kin.forward(q, model), atol=1e-12)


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


def test_joint_frames_and_link_segments_are_the_textbook_chain():
    """The batched joint_frames against each partial textbook DH product, and link_segments
    against its definition from those frames."""
    rng = np.random.default_rng(12)
    for model in ("ur3", "ur5", "ur10"):
        shoulder, elbow = kin.LINK_OFFSETS_M[model]
        for q in rng.uniform(-2 * np.pi, 2 * np.pi, (20, 6)):
            F = kin.joint_frames(q, model)
            for i in range(7):
                np.testing.assert_allclose(F[i], dh_product_upto(q, model, i), atol=1e-15)
            o, z2, z3 = F[:, :3, 3], F[2, :3, 2], F[3, :3, 2]
            forearm = shoulder - elbow
            expected = [
                [o[1] + shoulder * z2, o[2] + shoulder * z2],
                [o[2] + shoulder * z2, o[2] + forearm * z2],
                [o[2] + forearm * z2, o[3] + forearm * z3],
                [o[3] + forearm * z3, o[4]],
                [o[4], o[5]],
                [o[5], o[6]],
            ]
            np.testing.assert_array_equal(kin.link_segments(q, model), expected)


def dh_product_upto(q, model, n):
    """The textbook product of the first ``n`` standard DH matrices (the base frame for 0)."""
    m = kin.MODELS[model]
    T = np.eye(4)
    for th, d, a, al in list(zip(q, m.d, m.a, m.alpha, strict=True))[:n]:
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        T = T @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return T
