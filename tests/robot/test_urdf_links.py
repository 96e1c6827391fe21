"""Tests for robot/urdf_links.py: the URDF's link frames from the DH model, against PyBullet's
own reading of the same URDF (an independent forward kinematics)."""

import numpy as np
import pytest

from tmsbot.robot import forward
from tmsbot.robot.urdf_links import URDF_LINK_FRAME, urdf_link_frames


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10"])
def test_link_frames_match_pybullets_urdf(model):
    """Every link PyBullet loads from the URDF, at 50 random joint vectors: position within
    1e-6 m, rotation within 1e-5 (PyBullet's poses are float32-accurate)."""
    from tmsbot.sim.robot import SimRobot

    rng = np.random.default_rng(11)
    with SimRobot(model) as r:
        for q in rng.uniform(r.joint_limits[:, 0], r.joint_limits[:, 1], size=(50, 6)):
            r.reset(q)
            truth = r.link_poses()
            ours = urdf_link_frames(q, model)
            shared = set(truth) & set(ours)
            assert {"base_link", "shoulder_link", "wrist_3_link", "tool0"} <= shared
            for link in shared:
                np.testing.assert_allclose(ours[link][:3, 3], truth[link][:3, 3], atol=1e-6)
                np.testing.assert_allclose(ours[link][:3, :3], truth[link][:3, :3], atol=1e-5)


def test_tool0_is_the_flange_and_every_link_is_listed():
    rng = np.random.default_rng(12)
    for q in rng.uniform(-2 * np.pi, 2 * np.pi, size=(20, 6)):
        frames = urdf_link_frames(q, "ur5")
        assert set(frames) == set(URDF_LINK_FRAME)
        np.testing.assert_allclose(frames["tool0"], forward(q, "ur5"), atol=1e-12)
        np.testing.assert_array_equal(frames["base"], np.eye(4))


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match=r"q must be \(6,\), got \(5,\)"):
        urdf_link_frames(np.zeros(5))
    with pytest.raises(ValueError, match="unknown robot model 'ur7'"):
        urdf_link_frames(np.zeros(6), "ur7")
