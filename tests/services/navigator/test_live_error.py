"""Tests of services/navigator/live_error.py: NaviNIBS's errors of a coil against the plan and
the on-target flag's hysteresis."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import make_transform
from tmsbot.services.navigator.live_error import (
    CoilErrors,
    OnTarget,
    OnTargetLimits,
    coil_errors,
)

#: A planned coil on the crown of a head frame: C's z down into the head, handle along -x.
PLAN = make_transform(np.diag([1.0, -1.0, -1.0]), np.array([0.01, -0.02, 0.125]))


def moved(dx_mm=(0.0, 0.0, 0.0), rotvec_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The planned coil moved in its own frame by ``dx_mm`` and turned by ``rotvec_deg``."""
    R = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    return PLAN @ make_transform(R, 1e-3 * np.asarray(dx_mm, float))


def test_a_coil_on_the_plan_has_no_error():
    e = coil_errors(PLAN, PLAN, 20.0)
    assert e == pytest.approx(CoilErrors(0.0, 0.0, 0.0, 0.0, 0.0), abs=1e-9)


def test_a_sideways_shift_is_the_same_error_at_every_depth():
    e = coil_errors(PLAN, moved((1.2, -0.5, 0.0)), 20.0)
    assert e.target_error_mm == pytest.approx(1.3, abs=1e-9)
    assert e.coil_error_mm == pytest.approx(1.3, abs=1e-9)
    assert e.depth_offset_mm == pytest.approx(0.0, abs=1e-9)


def test_a_coil_farther_out_is_a_positive_depth_offset_and_no_lateral_error():
    e = coil_errors(PLAN, moved((0.0, 0.0, -2.0)), 20.0)  # C's z points into the head
    assert e.depth_offset_mm == pytest.approx(2.0, abs=1e-9)
    assert e.target_error_mm == pytest.approx(0.0, abs=1e-9)


def test_a_tilt_about_the_centre_misses_the_target_by_depth_times_its_tangent():
    e = coil_errors(PLAN, moved(rotvec_deg=(0.0, 3.0, 0.0)), 20.0)
    assert e.angle_from_normal_deg == pytest.approx(3.0, abs=1e-9)
    assert e.coil_error_mm == pytest.approx(0.0, abs=1e-9)
    assert e.target_error_mm == pytest.approx(20.0 * np.tan(np.radians(3.0)), rel=1e-9)
    assert e.handle_angle_deg == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("deg", [5.0, -30.0, 170.0])
def test_a_turn_about_the_axis_is_the_handle_angle(deg):
    e = coil_errors(PLAN, moved(rotvec_deg=(0.0, 0.0, deg)), 20.0)
    assert e.handle_angle_deg == pytest.approx(abs(deg), abs=1e-9)
    assert e.angle_from_normal_deg == pytest.approx(0.0, abs=1e-6)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="depth_mm"):
        coil_errors(PLAN, PLAN, -1.0)
    with pytest.raises(ValueError, match="T_head_coil_measured"):
        coil_errors(PLAN, np.eye(3), 20.0)
    with pytest.raises(ValueError, match="on_mm <= off_mm"):
        OnTargetLimits(on_mm=2.0, off_mm=1.5)


def test_on_target_turns_on_below_the_on_limits_and_off_only_past_the_off_limits():
    flag = OnTarget()
    seq = [
        (1.2, 0.5, 1.0, False),  # over 1 mm: not on yet
        (0.9, 0.5, 1.0, True),  # under every on limit
        (1.4, 2.8, 5.5, True),  # between on and off: stays on
        (1.6, 0.5, 1.0, False),  # past 1.5 mm: off
        (1.2, 0.5, 1.0, False),  # between: stays off
        (0.5, 1.9, 3.9, True),
        (0.5, 3.1, 1.0, False),  # past 3 deg
        (0.5, 0.5, 3.0, True),
        (0.5, 0.5, 6.1, False),  # handle past 6 deg
        (float("nan"), 0.0, 0.0, False),
    ]
    for mm, deg, handle, expected in seq:
        assert flag.update(CoilErrors(mm, mm, 0.0, deg, handle)) is expected, (mm, deg, handle)
