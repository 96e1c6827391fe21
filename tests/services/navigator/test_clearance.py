"""The coil's clearance over its face and rims (services/navigator/clearance.py), and the import
check and the planners that use it."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from tmsbot.robot.coil import WING_DIAMETER_M, WING_SPACING_M
from tmsbot.schemas.geometry import invert
from tmsbot.services.navigator.checks import TargetRefusedError, check_target
from tmsbot.services.navigator.clearance import coil_clearance_mm, offset_for_clearance
from tmsbot.services.navigator.head_model import ScalpSurface
from tmsbot.services.navigator.targets import R_SIMNIBS_C

#: The coil's reach from its centre along the wings' line (mm): the rim farthest out.
REACH_MM = 1e3 * (0.5 * WING_SPACING_M + 0.5 * WING_DIAMETER_M)


def flat_scalp(step_mm: float = 10.0, half_mm: float = 150.0) -> ScalpSurface:
    """A flat 'scalp' in z = 0 (RAS mm), outward +z, coarse on purpose (10 mm triangles)."""
    g = np.arange(-half_mm, half_mm + 1e-9, step_mm)
    x, y = np.meshgrid(g, g)
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    n = len(g)
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            f += [(a, b, d), (a, d, c)]  # counter-clockwise seen from +z
    return ScalpSurface(v, np.array(f), "flat")


def coil_above(height_mm: float, tilt_deg: float = 0.0) -> np.ndarray:
    """``matsimnibs`` of the coil ``height_mm`` above (0, 0, 0), z down into the scalp, tilted
    by ``tilt_deg`` about the handle (SimNIBS y: the project's coil frame's -x), so one wing
    dips toward the scalp."""
    t = np.radians(tilt_deg)
    R_tilt = np.array([[np.cos(t), 0.0, np.sin(t)], [0.0, 1.0, 0.0], [-np.sin(t), 0.0, np.cos(t)]])
    M = np.eye(4)
    M[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ R_tilt  # z into the scalp (-z), right-handed
    M[:3, 3] = (0.0, 0.0, height_mm)
    return M


def test_a_coil_parallel_to_a_flat_scalp_clears_it_by_its_height():
    clearance, where = coil_clearance_mm(coil_above(5.0), flat_scalp())
    assert_allclose(clearance, 5.0, atol=1e-4)
    assert_allclose(where[2], 5.0, atol=1e-4)


def test_a_tilted_coil_comes_nearer_at_a_wing_rim():
    """Tilted 2 deg, the rim farthest along the wings dips by REACH_MM * sin(2 deg) = 2.5 mm:
    the centre's 5 mm alone would hide it."""
    scalp = flat_scalp()
    # Which way the wings lie in the MRI frame: the project's coil frame's y (SimNIBS's -x).
    wings = (coil_above(5.0)[:3, :3] @ R_SIMNIBS_C)[:, 1]
    assert_allclose(np.abs(wings), [1.0, 0.0, 0.0], atol=1e-12)
    clearance, where = coil_clearance_mm(coil_above(5.0, tilt_deg=2.0), scalp)
    assert_allclose(clearance, 5.0 - REACH_MM * np.sin(np.radians(2.0)), atol=1e-3)
    assert_allclose(abs(where[0]), REACH_MM * np.cos(np.radians(2.0)), atol=0.5)
    inside, _ = coil_clearance_mm(coil_above(1.0, tilt_deg=2.0), scalp)
    assert inside < 0.0  # a rim inside the scalp is negative


def test_moving_out_along_z_reaches_the_clearance_wanted():
    scalp = flat_scalp()
    M = coil_above(5.0, tilt_deg=2.0)
    moved, reached = offset_for_clearance(M, scalp, 4.0)
    assert_allclose(reached, 4.0, atol=0.01)
    step = moved[:3, 3] - M[:3, 3]
    assert_allclose(np.cross(step, M[:3, 2]), 0.0, atol=1e-9)  # along z only
    assert step @ M[:3, 2] < 0.0  # out of the head
    assert_allclose(moved[:3, :3], M[:3, :3])
    same, at = offset_for_clearance(coil_above(6.0), scalp, 4.0)
    assert_allclose(same, coil_above(6.0)) and at == pytest.approx(6.0, abs=1e-4)


def test_the_import_check_refuses_a_rim_near_the_scalp_and_says_how_far_out():
    scalp = flat_scalp()
    _, report = check_target(coil_above(5.0), scalp, "Cz")
    assert report["coil_clearance_mm"] == pytest.approx(5.0, abs=1e-3)
    with pytest.raises(TargetRefusedError, match=r"Cz: the coil's face comes 1\.1 mm .* 1\.9 mm"):
        check_target(coil_above(3.6, tilt_deg=2.0), scalp, "Cz")
    # A lower minimum is the caller's to give.
    _, report = check_target(coil_above(3.6, tilt_deg=2.0), scalp, "Cz", min_clearance_mm=1.0)
    assert report["coil_clearance_mm"] == pytest.approx(1.09, abs=0.01)


def test_every_library_heads_example_plan_clears_its_scalp():
    """The example plans (sim/mri_example.py) keep the coil 5 mm out, further where a rim would
    come nearer than 4 mm: the long_narrow head's C3 (a rim 1.6 mm off at 5 mm: it touched)."""
    from tmsbot.sim.head_library import head_shape
    from tmsbot.sim.mri_example import MIN_CLEARANCE_MM, OFFSET_MM, coil_offset_mm, example_target
    from tmsbot.sim.mri_phantom import default_T_mri_head, head_in_mri_mm

    T_head_mri = invert(default_T_mri_head())
    offsets = {}
    for name in ("average", "small_round", "long_narrow", "flat_face", "large_broad"):
        head = head_shape(name)
        scalp = ScalpSurface(head_in_mri_mm(head, T_head_mri), head.triangles, name)
        M = example_target(head, T_head_mri)
        assert coil_clearance_mm(M, scalp)[0] >= MIN_CLEARANCE_MM - 0.01, name
        offsets[name] = coil_offset_mm(head, T_head_mri, M)
    assert offsets["average"] == pytest.approx(OFFSET_MM, abs=1e-6)
    assert offsets["long_narrow"] > OFFSET_MM + 2.0, offsets
