"""Tests for robot/model.py: the DH tables, the UR structure, angle wrapping, the URDF constants."""

import pathlib

import numpy as np
import pytest
from kinematics_support import PI, UR5

from tmsbot import robot as kin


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


def test_wrap_angle_range():
    w = kin.wrap_angle(np.array([PI, -PI, 3 * PI, -3 * PI, 0.0, -1e-20, 7.0, -7.0]))
    np.testing.assert_allclose(w, [PI, PI, PI, PI, 0.0, -1e-20, 7.0 - 2 * PI, 2 * PI - 7.0])
    assert np.all(w > -PI) and np.all(w <= PI)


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
