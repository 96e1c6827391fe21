"""Markerless registration MRI face -> camera cloud on synthetic cases with a known transform:
accuracy at a cortical target 20 mm deep, the predicted TRE, and every refusal."""

from __future__ import annotations

import numpy as np
import pytest
from navigator_scene import make_case
from scipy.spatial.transform import Rotation

from tmsbot.services.navigator.registration import check_registration, register_face
from tmsbot.services.navigator.registration_types import RegistrationRefusedError
from tmsbot.sim.mri_phantom import R_RAS_HEAD


@pytest.fixture(scope="module")
def case():
    return make_case("average", seed=1)


def _R_cam_ras(case) -> np.ndarray:
    return case.T_cam_mri[:3, :3]


@pytest.mark.slow
def test_markerless_registration_hits_the_cortical_target(case):
    reg = register_face(case.scalp, case.cloud_m)
    tre = case.tre_mm(reg.T_frame_mri)
    assert reg.coarse == "view_grid"
    assert tre < 2.0, tre  # the bound at a target 20 mm deep
    predicted = check_registration(reg, case.target_mri_mm, 2.0, None, _R_cam_ras(case))
    assert predicted[0] < 2.0
    assert reg.surface_rms_mm < 1.0 and reg.inlier_fraction > 0.8


@pytest.mark.slow
def test_predicted_tre_tracks_the_measured_one():
    # Over five views of three heads the RMS of the predicted TRE is within 1.5x of the
    # measured one's (the bound); a single view varies more (0.5-2x).
    measured, predicted = [], []
    views = (("average", 2), ("average", 3), ("flat_face", 4), ("average", 8), ("long_narrow", 9))
    for name, seed in views:
        c = make_case(name, seed=seed)
        reg = register_face(c.scalp, c.cloud_m)
        measured.append(c.tre_mm(reg.T_frame_mri))
        predicted.append(reg.predicted_tre_mm(c.target_mri_mm)[0])
    m, p = np.sqrt(np.mean(np.square(measured))), np.sqrt(np.mean(np.square(predicted)))
    assert m < 2.0
    assert 1 / 1.5 < p / m < 1.5, (measured, predicted)


@pytest.mark.slow
def test_from_fiducials_and_a_defaced_mri():
    c = make_case("average", seed=5, deface=True)
    with pytest.raises(RegistrationRefusedError, match="no markerless registration.*fiducials"):
        register_face(c.scalp, c.cloud_m)
    # Nasion, LPA, RPA touched with 3 mm of error: Kabsch, then ICP on what is left of the
    # face. The forehead alone is weak about the head's long axis: the fit must be refused
    # or be right, never a wrong fit accepted.
    rng = np.random.default_rng(5)
    v = c.phantom.surface_mm()[0]
    guesses = np.array([[4.0, 130.0, 55.0], [-75.0, 30.0, 45.0], [85.0, 30.0, 45.0]])
    fid_mri_mm = v[[int(np.argmin(np.linalg.norm(v - g, axis=1))) for g in guesses]]
    fid_cam = (fid_mri_mm * 1e-3) @ c.T_cam_mri[:3, :3].T + c.T_cam_mri[:3, 3]
    fid_cam += rng.normal(0.0, 0.003 / np.sqrt(3), fid_cam.shape)
    reg = register_face(c.scalp, c.cloud_m, fiducials_mri_mm=fid_mri_mm, fiducials_frame_m=fid_cam)
    assert reg.coarse == "fiducials"
    try:
        check_registration(reg, c.target_mri_mm)
    except RegistrationRefusedError as exc:
        assert "poor registration" in str(exc) or "too uncertain" in str(exc)
    else:
        assert c.tre_mm(reg.T_frame_mri) < 2.0


@pytest.mark.slow
def test_another_subjects_mri_is_refused():
    c = make_case("average", seed=6, mri_name="long_narrow")
    reg = register_face(c.scalp, c.cloud_m)
    with pytest.raises(RegistrationRefusedError, match="poor registration"):
        check_registration(reg, c.target_mri_mm)


@pytest.mark.slow
def test_hair_over_the_forehead_is_flagged_or_still_accurate():
    c = make_case("average", seed=7, forehead_hair=True)
    reg = register_face(c.scalp, c.cloud_m)
    try:
        check_registration(reg, c.target_mri_mm, 2.0, None, _R_cam_ras(c))
    except RegistrationRefusedError as exc:
        assert "poor registration" in str(exc) or "uncertain" in str(exc)
    else:  # accepted: then it must be right (Tukey's kernel dropped the fringe)
        assert c.tre_mm(reg.T_frame_mri) < 2.0


def test_turned_and_too_uncertain_fits_are_refused(case):
    reg = register_face(case.scalp, case.cloud_m)
    upside_down = Rotation.from_euler("z", 180.0, degrees=True).as_matrix() @ _R_cam_ras(case)
    with pytest.raises(RegistrationRefusedError, match="mirrored or turned"):
        check_registration(reg, case.target_mri_mm, 2.0, None, upside_down)
    with pytest.raises(RegistrationRefusedError, match="too uncertain"):
        check_registration(reg, case.target_mri_mm, max_tre_mm=0.05)


def test_too_small_a_cloud_is_refused(case):
    with pytest.raises(RegistrationRefusedError, match="at least 500"):
        register_face(case.scalp, case.cloud_m[:100])
    with pytest.raises(ValueError, match=r"cloud_m must be a finite \(n, 3\)"):
        register_face(case.scalp, np.zeros((600, 2)))


def test_ras_axes_of_the_phantom():
    # The phantom's MRI world is RAS: x right (-H y), y anterior (H x), z up.
    np.testing.assert_allclose(R_RAS_HEAD @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])


def test_a_fit_stops_when_its_caller_cancels(scalp):
    from tmsbot.services.navigator.registration_types import RegistrationCancelledError

    cloud = np.random.default_rng(3).normal([0.0, 0.0, 1.1], 0.05, (2000, 3))
    asked = []

    def cancel():
        asked.append(1)
        return len(asked) > 2  # a new head reference after the search began

    with pytest.raises(RegistrationCancelledError, match="cancelled"):
        register_face(scalp, cloud, cancel=cancel)
    assert len(asked) == 3
