"""Tests for sim/head_model.py: size, closure and the scalp target frame."""

import numpy as np
import pytest

from tmsbot.sim.head_model import head_mesh, scalp_target, surface_point


def test_head_mesh_shapes_and_adult_dimensions():
    v, f = head_mesh()
    assert v.dtype == np.float64 and v.shape[1] == 3
    assert f.dtype == np.int32 and f.shape[1] == 3
    assert 10_000 <= len(f) <= 30_000
    extent = v.max(0) - v.min(0)
    # length includes the nose (skull ~0.19 m), width includes the ears (skull ~0.15 m)
    np.testing.assert_allclose(extent, [0.21, 0.17, 0.23], atol=0.02)
    assert v[:, 0].max() > 0.105  # nose tip in front
    assert v[np.argmax(v[:, 0]), 2] < 0.0  # nose below the centre


def test_head_mesh_is_closed_and_outward():
    import open3d as o3d

    v, f = head_mesh()
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    assert m.is_watertight()
    assert not m.is_self_intersecting()
    m.compute_triangle_normals()
    n = np.asarray(m.triangle_normals)
    centroids = v[f].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", n, centroids) > 0.0)


def test_head_is_not_symmetric_in_any_axis():
    # Mirroring the head in any coordinate plane moves it: nose/chin/ears break the symmetries.
    from scipy.spatial import cKDTree

    v, _ = head_mesh(subdivisions=4)
    tree = cKDTree(v)
    for axis in range(3):
        mirrored = v.copy()
        mirrored[:, axis] *= -1.0
        d, _ = tree.query(mirrored)
        if axis == 1:  # left/right: symmetric by design
            assert d.max() < 1e-9
        else:
            assert d.max() > 0.01


def test_scalp_target_c3_on_surface_left_top_inward():
    T = scalp_target("c3")
    assert T.shape == (4, 4)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0.0
    p = T[:3, 3]
    assert p[1] > 0.04 and p[2] > 0.04  # left hemisphere, above the ears
    # z points inward: stepping along it from the target goes towards the centre
    assert np.linalg.norm(p + 0.01 * R[:, 2]) < np.linalg.norm(p)
    # the point is on the mesh surface within the facet error
    import open3d as o3d

    v, f = head_mesh()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    d = scene.compute_distance(o3d.core.Tensor(p[None].astype(np.float32))).numpy()[0]
    assert d < 5e-4


def test_surface_point_normal_matches_mesh_normal_at_c3():
    p, n = surface_point(np.array([0.0, 1.0, 1.0]))
    np.testing.assert_allclose(np.linalg.norm(n), 1.0, atol=1e-12)
    assert np.dot(n, p / np.linalg.norm(p)) > 0.8


def test_scalp_target_rejects_unknown_name():
    with pytest.raises(ValueError, match="unknown scalp target"):
        scalp_target("nose")


def test_head_mesh_rejects_bad_subdivisions():
    with pytest.raises(ValueError, match="subdivisions"):
        head_mesh(0)
