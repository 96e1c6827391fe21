"""Tests for robot/forward.py: forward kinematics, every DH frame, the links' centre lines."""

import numpy as np
import pytest
from kinematics_support import PI, UR5, dh_product

from tmsbot import robot as kin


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


def test_joint_frames_end_at_the_flange():
    rng = np.random.default_rng(7)
    for model in ("ur3", "ur5", "ur10"):
        for q in rng.uniform(-np.pi, np.pi, (20, 6)):
            F = kin.joint_frames(q, model)
            assert F.shape == (7, 4, 4)
            np.testing.assert_allclose(F[0], np.eye(4))
            np.testing.assert_allclose(F[6], kin.forward(q, model), atol=1e-12)


def test_joint_frames_and_link_segments_are_the_textbook_chain():
    """The batched joint_frames against each partial textbook DH product, and link_segments
    against its definition from those frames."""
    rng = np.random.default_rng(12)
    for model in ("ur3", "ur5", "ur10"):
        shoulder, elbow = kin.LINK_OFFSETS_M[model]
        for q in rng.uniform(-2 * np.pi, 2 * np.pi, (20, 6)):
            F = kin.joint_frames(q, model)
            for i in range(7):
                np.testing.assert_allclose(F[i], dh_product(q, model, i), atol=1e-15)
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
