"""Tests for services/recorder/urdf.py: which mesh hangs on which URDF link, and where it is."""

import math
from pathlib import Path

import numpy as np
import pytest

from tmsbot.services.recorder.urdf import read_meshes, ur_meshes

# Written for this test after the URDF format (ROS urdf/XML: link, collision, visual, geometry,
# mesh filename and scale, origin xyz and rpy).
URDF = """<?xml version="1.0"?>
<robot name="two">
  <link name="a">
    <collision>
      <origin xyz="0.1 0 0" rpy="0 0 1.5707963267948966"/>
      <geometry><mesh filename="package://pkg/meshes/a.stl" scale="0.001 0.001 0.001"/></geometry>
    </collision>
    <visual><geometry><mesh filename="file:///abs/a.dae"/></geometry></visual>
  </link>
  <link name="b"><collision><geometry><box size="1 1 1"/></geometry></collision></link>
  <joint name="j" type="revolute"><parent link="a"/><child link="b"/></joint>
</robot>
"""


def test_meshes_are_resolved_with_their_pose_and_scale():
    (mesh,) = read_meshes(URDF, mesh_root=Path("/root/share"))
    assert mesh.link == "a" and mesh.path == Path("/root/share/meshes/a.stl")
    assert mesh.scale == (0.001, 0.001, 0.001)
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    want = np.array([[c, -s, 0, 0.1], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.testing.assert_allclose(mesh.T_link_mesh, want, atol=1e-12)
    (visual,) = read_meshes(URDF, geometry="visual")
    assert visual.path == Path("/abs/a.dae") and visual.scale == (1.0, 1.0, 1.0)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="geometry must be 'collision' or 'visual'"):
        read_meshes(URDF, geometry="inertial")
    with pytest.raises(ValueError, match="URDF is not XML"):
        read_meshes("<robot>")
    with pytest.raises(ValueError, match="model must be one of"):
        ur_meshes("ur7")


def test_the_ur5s_seven_link_meshes_exist():
    meshes = ur_meshes("ur5")
    assert [m.link for m in meshes] == [
        "base_link", "shoulder_link", "upper_arm_link", "forearm_link",
        "wrist_1_link", "wrist_2_link", "wrist_3_link",
    ]  # fmt: skip
    assert all(m.path.is_file() for m in meshes)
