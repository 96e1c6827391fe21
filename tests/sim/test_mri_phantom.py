"""The synthetic T1: its affine, its truth T_head_mri, the NIfTI it writes, the defaced face."""

from __future__ import annotations

import numpy as np
import pytest

from tmsbot.schemas.geometry import check_transform, invert
from tmsbot.sim.mri_phantom import R_RAS_HEAD, default_T_mri_head, head_in_mri_mm, t1_phantom


@pytest.fixture(scope="module")
def phantom():
    return t1_phantom("average", voxel_mm=4.0)


def test_truth_and_affine(phantom):
    check_transform(phantom.T_head_mri)
    np.testing.assert_allclose(phantom.T_head_mri, invert(default_T_mri_head()), atol=1e-12)
    R = phantom.affine[:3, :3] / 4.0
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)  # 4 mm isotropic voxels
    assert np.linalg.det(R) < 0.0  # radiological, as scanners write
    assert not np.allclose(np.abs(R), np.eye(3), atol=0.01)  # oblique
    # The nose (H +x) points anterior (RAS +y), within the 6 deg tilt and 3 deg turn.
    assert (default_T_mri_head()[:3, :3] @ [1.0, 0.0, 0.0])[1] > np.cos(np.radians(8.0))
    np.testing.assert_allclose(np.linalg.det(R_RAS_HEAD), 1.0)


def test_skin_is_at_the_mid_intensity(phantom):
    # Voxel centres just inside / outside the true skin are bright / dark.
    v_mm = head_in_mri_mm(phantom.head, phantom.T_head_mri)
    n = phantom.head._vertex_normals() @ invert(phantom.T_head_mri)[:3, :3].T
    inv = np.linalg.inv(phantom.affine)
    for offset_mm, bright in ((-2.5, True), (6.0, False)):  # the scalp is the outer 5 mm
        p = v_mm[::50] + offset_mm * n[::50]
        ijk = np.rint(p @ inv[:3, :3].T + inv[:3, 3]).astype(int)
        values = phantom.data[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
        assert (np.median(values) > 500) == bright


def test_nifti_round_trip_and_defacing(tmp_path, phantom):
    import nibabel as nib

    img = nib.load(str(phantom.save(tmp_path / "t1.nii.gz")))
    np.testing.assert_allclose(img.affine, phantom.affine, atol=1e-5)
    np.testing.assert_array_equal(np.asanyarray(img.dataobj), phantom.data)
    defaced = t1_phantom("average", voxel_mm=4.0, deface=True)
    assert defaced.defaced
    removed = (phantom.data > 500) & (defaced.data < 200)
    assert 500 < removed.sum() < 0.1 * (phantom.data > 500).sum()
