"""Tests for sim/camera_bump.py: the knock's size and axes, and its schedule."""

import numpy as np
import pytest

from tmsbot.schemas.geometry import rotation_angle_rad
from tmsbot.sim.camera_bump import SHIFT_AXIS, TURN_AXIS, CameraBumpSchedule, camera_knock


def test_knock_shifts_and_turns_by_the_given_amounts_along_oblique_axes():
    T = camera_knock(2.0, 0.2)
    np.testing.assert_allclose(np.linalg.norm(T[:3, 3]), 0.002, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3] / 0.002, SHIFT_AXIS, atol=1e-12)
    np.testing.assert_allclose(np.degrees(rotation_angle_rad(T[:3, :3])), 0.2, atol=1e-9)
    np.testing.assert_allclose(T[:3, :3] @ TURN_AXIS, TURN_AXIS, atol=1e-12)  # its axis
    np.testing.assert_allclose(camera_knock(0.0, 0.0), np.eye(4), atol=1e-15)
    with pytest.raises(ValueError, match="must be finite"):
        camera_knock(float("nan"), 0.2)


def test_schedule_knocks_once_after_the_first_motion_starts():
    s = CameraBumpSchedule(3.0, 2.0, 0.2)
    assert s.due(100.0) is None  # no motion yet
    s.motion_started(10.0)
    s.motion_started(11.0)  # a second profile does not move the knock
    assert s.due(12.99) is None
    T = s.due(13.0)
    np.testing.assert_allclose(T, camera_knock(2.0, 0.2))
    assert s.due(13.1) is None and s.done
    s.motion_started(20.0)
    assert s.due(30.0) is None  # once only


def test_a_negative_time_never_knocks():
    s = CameraBumpSchedule(-1.0)
    s.motion_started(0.0)
    assert s.due(1e6) is None and not s.done
