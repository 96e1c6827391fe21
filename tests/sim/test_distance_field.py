"""Tests for sim/distance_field.py: the gridded head distance against the dense samples."""

import numpy as np

from tmsbot.sim.distance_field import head_distance
from tmsbot.sim.head_model import head_mesh


def test_grid_matches_the_dense_samples_near_the_scalp():
    d = head_distance()
    vertices, _ = head_mesh()
    rng = np.random.default_rng(0)
    p = vertices[rng.integers(0, len(vertices), 20_000)] + rng.normal(0, 0.005, (20_000, 3))
    grid, exact = d(p), d.exact(p)
    near = np.abs(exact) < 0.005
    err_mm = 1e3 * np.abs(grid - exact)[near]
    # Measured: p99.9 0.22 mm; max 0.6 mm, at the nose's ridge (the scalp is smooth).
    assert np.percentile(err_mm, 99.9) < 0.3 and err_mm.max() < 1.0
    assert np.all(np.sign(grid[np.abs(exact) > 0.001]) == np.sign(exact[np.abs(exact) > 0.001]))


def test_inside_is_negative_and_far_points_use_the_samples():
    d = head_distance()
    vertices, _ = head_mesh()
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    assert d(centre[None])[0] < -0.05  # deep inside
    far = centre + np.array([[0.0, 0.0, 0.5], [0.4, 0.0, 0.0]])  # beyond the grid
    np.testing.assert_allclose(d(far), d.exact(far))
    assert np.all(d(far) > 0.2)  # 0.25-0.4 m away (point-to-plane: approximate that far)
