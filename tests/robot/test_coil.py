"""Tests for robot/coil.py: the coil's mesh and contact points lie where its frame says."""

import numpy as np
import pytest

from tmsbot.robot.coil import (
    THICKNESS_M,
    WING_DIAMETER_M,
    WING_SPACING_M,
    coil_face_points,
    coil_mesh,
)


def test_the_wings_lie_under_the_contact_face():
    vertices, triangles = coil_mesh(32)
    assert triangles.min() == 0 and triangles.max() == len(vertices) - 1
    wings = vertices[vertices[:, 0] > -0.02]  # the handle leaves toward -x
    assert wings[:, 2].max() == pytest.approx(0.0, abs=1e-12)
    assert wings[:, 2].min() == pytest.approx(-THICKNESS_M, abs=1e-12)
    half_span_m = 0.5 * WING_SPACING_M + 0.5 * WING_DIAMETER_M
    assert np.abs(vertices[:, 1]).max() == pytest.approx(half_span_m, abs=1e-9)


def test_face_points_are_on_the_wings():
    points = coil_face_points(0.004)
    r = 0.5 * WING_DIAMETER_M
    to_wing = np.minimum(
        np.hypot(points[:, 0], points[:, 1] - 0.5 * WING_SPACING_M),
        np.hypot(points[:, 0], points[:, 1] + 0.5 * WING_SPACING_M),
    )
    assert to_wing.max() <= r + 1e-12
    assert set(np.round(points[:, 2], 6)) == {0.0, round(-0.5 * THICKNESS_M, 6), -THICKNESS_M}


def test_too_few_segments_are_refused():
    with pytest.raises(ValueError, match="segments must be >= 8, got 4"):
        coil_mesh(4)
