"""Scalp from a T1 volume (marching cubes in world mm) and the face/defacing check."""

from __future__ import annotations

import numpy as np
import pytest

from tmsbot.schemas.geometry import invert
from tmsbot.services.navigator.head_model import (
    NOSE_MIN_PROTRUSION_MM,
    ScalpSurface,
    face_check,
    face_region_mask,
    scalp_from_volume,
    signed_volume_mm3,
)
from tmsbot.sim.head_library import HEAD_NAMES, head_shape
from tmsbot.sim.mri_phantom import default_T_mri_head, head_in_mri_mm, t1_phantom


def _distance_to_truth_mm(surface: ScalpSurface, vertices: np.ndarray, triangles) -> np.ndarray:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32))
    )
    pts = o3d.core.Tensor(surface.vertices_mm.astype(np.float32))
    return scene.compute_signed_distance(pts).numpy().astype(np.float64)


@pytest.fixture(scope="module")
def phantom():
    return t1_phantom("average", voxel_mm=3.0)


def test_scalp_from_an_oblique_radiological_t1_lies_on_the_true_skin(phantom):
    # The affine is oblique and left-handed: ignoring it would put the surface ~100 mm away.
    assert np.linalg.det(phantom.affine[:3, :3]) < 0.0
    surface = scalp_from_volume(phantom.data, phantom.affine)
    v, f = phantom.surface_mm()
    d = _distance_to_truth_mm(surface, v, f)
    # 3 mm voxels: the partial-volume level recovers the skin to a tenth of a voxel.
    assert np.abs(d).mean() < 0.3
    assert np.percentile(np.abs(d), 95) < 0.6
    assert signed_volume_mm3(surface.vertices_mm, surface.triangles) > 0.0  # outward winding


def test_the_largest_bright_part_is_not_taken_for_the_head(phantom):
    # The dark skull separates the bright scalp from the brain; the brain must not be chosen.
    surface = scalp_from_volume(phantom.data, phantom.affine)
    v, _ = phantom.surface_mm()
    np.testing.assert_allclose(surface.extent_mm, np.ptp(v, axis=0), atol=3.0)


def test_volume_refusals():
    with pytest.raises(ValueError, match="3-D volume"):
        scalp_from_volume(np.zeros((4, 4)), np.eye(4))
    with pytest.raises(ValueError, match="invertible"):
        scalp_from_volume(np.zeros((5, 5, 5)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="no head"):
        scalp_from_volume(np.zeros((5, 5, 5)), np.eye(4), threshold=1.0)


@pytest.mark.parametrize("name", HEAD_NAMES)
def test_every_library_head_has_a_nose(name):
    h = head_shape(name)
    surface = ScalpSurface(head_in_mri_mm(h, invert(default_T_mri_head())), h.triangles)
    check = face_check(surface)
    assert check.has_nose and not check.defaced, check
    assert check.nose_protrusion_mm > NOSE_MIN_PROTRUSION_MM + 1.0
    # The tip is in front (RAS +y) of the head's centre.
    assert check.nose_tip_mm[1] > surface.centre_mm[1] + 0.4 * surface.extent_mm[1]


def test_a_defaced_t1_is_detected_and_says_what_is_left(phantom):
    defaced = t1_phantom("average", voxel_mm=3.0, deface=True)
    check = face_check(scalp_from_volume(defaced.data, defaced.affine))
    assert check.defaced and not check.has_nose
    assert check.nose_protrusion_mm < NOSE_MIN_PROTRUSION_MM
    assert check.has_forehead
    assert "fiducials" in check.usable and "forehead" in check.usable
    intact = face_check(scalp_from_volume(phantom.data, phantom.affine))
    assert intact.has_nose and "markerless" in intact.usable


def test_face_region_is_the_front_of_the_face(scalp):
    mask = face_region_mask(scalp)
    v = scalp.vertices_mm[mask]
    assert 200 < mask.sum() < 0.5 * len(mask)
    assert np.all(v[:, 1] > scalp.centre_mm[1])  # in front of the head's centre
    check = face_check(scalp)
    assert np.min(np.linalg.norm(v - check.nose_tip_mm, axis=1)) < 1.0  # holds the nose


def test_surface_refuses_bad_arrays():
    with pytest.raises(ValueError, match="vertices_mm must be"):
        ScalpSurface(np.zeros((3, 3)), np.zeros((4, 3), int))
    with pytest.raises(ValueError, match="index vertices"):
        ScalpSurface(np.zeros((5, 3)), np.full((4, 3), 7))
