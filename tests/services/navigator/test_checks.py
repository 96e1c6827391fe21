"""Refusals of the target checks: sheared, mirrored, wrong unit, off the head, z out of the
head, the other hemisphere; and names that declare a side."""

from __future__ import annotations

import numpy as np
import pytest

from tmsbot.services.navigator.checks import (
    TargetRefusedError,
    check_rigid,
    check_target,
    side_from_name,
)


def test_the_planned_target_passes_and_rounding_is_repaired(c3, scalp):
    M, report = check_target(c3, scalp, "C3")
    np.testing.assert_allclose(M, c3, atol=1e-6)
    assert report["side"] == report["expected_side"] == "left"
    rounded = np.round(c3, 4)  # a 4-decimal file: |R^T R - I| ~ 1e-4
    M, _ = check_target(rounded, scalp, "C3")
    np.testing.assert_allclose(M[:3, :3].T @ M[:3, :3], np.eye(3), atol=1e-12)


def test_sheared_is_refused(c3, scalp):
    S = np.eye(4)
    S[0, 1] = 0.05  # a 5 % shear
    with pytest.raises(TargetRefusedError, match="not orthonormal.*shear or scale"):
        check_target(c3 @ S, scalp, "C3")
    scaled = c3.copy()
    scaled[:3, :3] *= 1.01
    with pytest.raises(TargetRefusedError, match="not orthonormal"):
        check_rigid(scaled)


def test_mirrored_is_refused(c3, scalp):
    mirrored = c3 @ np.diag([-1.0, 1.0, 1.0, 1.0])
    with pytest.raises(TargetRefusedError, match="mirrored.*reflection"):
        check_target(mirrored, scalp, "C3")


@pytest.mark.parametrize(("factor", "unit"), [(1e-3, "metres"), (0.1, "centimetres")])
def test_wrong_unit_is_refused(c3, scalp, factor, unit):
    M = c3.copy()
    M[:3, 3] *= factor
    with pytest.raises(TargetRefusedError, match=f"in {unit}, and millimetres are wanted"):
        check_target(M, scalp, "C3")


def test_another_heads_target_is_refused(c3, scalp):
    M = c3.copy()
    M[:3, 3] += [0.0, 0.0, 90.0]  # 90 mm above this head
    with pytest.raises(TargetRefusedError, match="from this head's scalp.*another subject"):
        check_target(M, scalp, "C3")


def test_coil_z_out_of_the_head_is_refused(c3, scalp):
    flipped = c3 @ np.diag([-1.0, 1.0, -1.0, 1.0])  # Brainsight's axes, not converted
    with pytest.raises(TargetRefusedError, match="z must point into the head"):
        check_target(flipped, scalp, "C3")


def test_other_hemisphere_is_refused(c3, scalp):
    # The left-right mirror of C3 through the head's midline, with a proper rotation: C4's
    # place, named C3 (an LPS file read as RAS does this to x).
    F = np.diag([-1.0, 1.0, 1.0, 1.0])
    M = F @ c3 @ F
    M[0, 3] += 2.0 * scalp.centre_mm[0]
    assert np.linalg.det(M[:3, :3]) > 0.0
    with pytest.raises(TargetRefusedError, match="declared on the left hemisphere.*to the right"):
        check_target(M, scalp, "C3")
    _, report = check_target(M, scalp, "C4")  # the same pose named for the right side is fine
    assert report["side"] == "right"
    with pytest.raises(TargetRefusedError, match="declared on the left"):
        check_target(M, scalp, "target 1", expected_side="left")


@pytest.mark.parametrize(
    ("name", "side"),
    [
        ("C3", "left"), ("c4", "right"), ("Cz", "midline"), ("FC5", "left"), ("CP6", "right"),
        ("left M1", "left"), ("M1_R", "right"), ("lDLPFC", "left"), ("rM1", "right"),
        ("hand knob lh", "left"), ("target 1", None), ("M1", None),
    ],
)  # fmt: skip
def test_side_from_name(name, side):
    assert side_from_name(name) == side


def test_check_rigid_shapes():
    with pytest.raises(TargetRefusedError, match=r"must be \(4, 4\), got \(3, 4\)"):
        check_rigid(np.zeros((3, 4)))
    with pytest.raises(TargetRefusedError, match="NaN or inf"):
        check_rigid(np.full((4, 4), np.nan))
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(TargetRefusedError, match="last row"):
        check_rigid(bad)
