"""InVesalius .mkss: world columns against its internal ones, fiducials, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.services.navigator.target_formats import invesalius

FIXTURES = Path(__file__).parents[1] / "fixtures"


def test_internal_columns_map_to_the_world_ones_as_invesalius_converts_them(tmp_path, c3):
    image = json.loads((FIXTURES / "invesalius_image.json").read_text())
    A, shape = np.array(image["affine"]), image["shape"]
    path = invesalius.write(tmp_path / "m.mkss", [("C3", c3)], A, shape)
    _, (row,) = invesalius._rows(path)
    # imagedata_utils.convert_invesalius_to_world: y reversed to voxel axes (mm), the pose
    # built 'sxyz', mapped by the affine without its scale (control.py: decompose_matrix).
    spacing = np.linalg.norm(A[:3, :3], axis=0)
    R = A[:3, :3] / spacing
    A0 = np.eye(4)
    A0[:3, :3], A0[:3, 3] = (-R if np.linalg.det(R) < 0 else R), A[:3, 3]
    pos = [row["x"], spacing[1] * (shape[1] - 1) - row["y"], row["z"]]
    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler(
        "xyz", [row["alpha"], row["beta"], row["gamma"]], True
    ).as_matrix()
    M[:3, 3] = pos
    np.testing.assert_allclose(A0 @ M, invesalius.world_pose(row), atol=1e-9)


def test_fiducials_and_marker_types():
    fid = invesalius.read_fiducials(FIXTURES / "invesalius_markers.mkss")
    np.testing.assert_allclose(fid["NAI"], [1.5, 120.0, 30.0])
    assert [n for n, _ in invesalius.read(FIXTURES / "invesalius_markers.mkss")] == ["C3"]


def test_refusals(tmp_path):
    (tmp_path / "a.mkss").write_text("hello\n")
    with pytest.raises(ValueError, match="not an InVesalius file"):
        invesalius.read(tmp_path / "a.mkss")
    lines = (FIXTURES / "invesalius_markers.mkss").read_text().splitlines()
    (tmp_path / "v9.mkss").write_text("\n".join(["##INVESALIUS3_MARKER_FILE_9"] + lines[1:]))
    with pytest.raises(ValueError, match="version 9"):
        invesalius.read(tmp_path / "v9.mkss")
    names = [n.strip('"') for n in lines[1].split("\t")]
    cells = lines[2].split("\t")
    cells[names.index("x_world")] = "N/A"
    (tmp_path / "noworld.mkss").write_text("\n".join(lines[:2] + ["\t".join(cells)]) + "\n")
    with pytest.raises(ValueError, match="no world coordinates"):
        invesalius.read(tmp_path / "noworld.mkss")
